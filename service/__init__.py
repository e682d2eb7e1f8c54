"""service: the running tracker, the HTTP app and its page, the ``imutrack`` command.

Sources are opened by URL with ``imutrack.drivers.open_source``; importing the service imports
the simulator, which registers the ``sim`` scheme (the default source of ``imutrack serve``).
"""

import imutrack.simulator  # noqa: F401  (registers the "sim" source scheme)
