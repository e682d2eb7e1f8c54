"""Live sources for phone apps: SensorServer (WebSocket), Sensor Logger (HTTP push), phyphox (REST).

Each turns the app's per-sensor events into gyro-driven Samples (merge.SensorMerger) in
imutrack units and frames (rad/s, m/s^2 with gravity, uT; the phone's device frame:
x right, y up the screen, z out of the screen), with times in seconds.
``open_phone_source(url)`` builds one from ``sensorserver://``, ``phyphox://`` or
``sensorlogger:`` URLs (see url.py).
"""

from .merge import SensorMerger
from .phyphox import PhyphoxSource
from .sensorlogger import SensorLoggerPushSource
from .sensorserver import SensorServerSource
from .url import PHONE_SCHEMES, open_phone_source

__all__ = ["PHONE_SCHEMES", "PhyphoxSource", "SensorLoggerPushSource", "SensorMerger", "SensorServerSource",
           "open_phone_source"]
