"""drivers: bytes and files -> Samples (serial ports, wire protocols, phone apps, logs, replay).

``open_source(url)`` opens any source by URL (see ``registry``); ``register_scheme`` adds a
scheme from another room. Importing this package loads no driver.
"""

from .registry import known_schemes, open_source, register_scheme

__all__ = ["known_schemes", "open_source", "register_scheme"]
