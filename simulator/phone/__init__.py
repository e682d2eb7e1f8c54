"""Emulators of the phone apps people stream from, driven by the simulated phone (``PhoneSensors``).

Each emulator reproduces its app's own behaviour, as read in the app's source code or,
for a closed app, its published documentation; each module names the files and the
behaviours it follows:

* ``SensorServerEmulator`` (``sensorserver.py``): SensorServer 6.4.0's WebSocket server
  (close codes 4001-4009, the two-type minimum of ``/sensors/connect``, the 5 Hz default
  sampling rate, Java float values, the web page's ``/sensors`` and ``/wsport``);
* ``PhyphoxEmulator`` (``phyphox.py``): phyphox's remote access on Android (JLHTTP, strict
  URIs, ``full`` only, 8-digit numbers, the forced full update after a clear) and on iOS;
* ``SensorLoggerPusher`` (``sensorlogger.py``): Sensor Logger's HTTP push (messageId,
  out-of-order arrival, no total acceleration on iOS, the 499 notice).

All bind 127.0.0.1 (port 0: any free port; ``port`` gives the bound one), start with
``start()`` and stop with ``stop()``; a stopped server can be started again on the same port
(the phone left the network and came back; its sensor clock kept running).
"""

from .phyphox import PhyphoxEmulator
from .sensorlogger import SensorLoggerPusher
from .sensors import JITTER_PERIODS, SENSOR_SEED_OFFSET, PhoneSensors
from .sensorserver import SensorServerEmulator

__all__ = ["PhoneSensors", "SensorServerEmulator", "PhyphoxEmulator", "SensorLoggerPusher",
           "SENSOR_SEED_OFFSET", "JITTER_PERIODS"]
