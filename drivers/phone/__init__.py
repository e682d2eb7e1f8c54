"""Live sources for phone apps: SensorServer (WebSocket), Sensor Logger (HTTP push), phyphox (REST).

Each turns the app's per-sensor events into gyro-driven Samples (merge.SensorMerger) in
imutrack units and frames (rad/s, m/s^2 with gravity, uT; the phone's device frame:
x right, y up the screen, z out of the screen), with times in seconds.
``imutrack.drivers.open_source`` opens them from ``sensorserver://``, ``phyphox://`` and
``sensorlogger:`` URLs (each module's ``open_url``).
"""

from .merge import SensorMerger
from .phyphox import PhyphoxSource
from .sensorlogger import SensorLoggerPushSource
from .sensorserver import SensorServerSource

__all__ = ["PhyphoxSource", "SensorLoggerPushSource", "SensorMerger", "SensorServerSource"]
