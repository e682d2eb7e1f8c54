"""imutrack: real-time 3D orientation of phones and IMUs, served over HTTP.

One package, four rooms; imports flow one way, service -> simulator -> drivers -> orientation:

* ``imutrack.orientation``: quaternion algebra, gyro integration, fusion filters, the Sample
  type. Pure computation, no I/O.
* ``imutrack.drivers``: bytes and files -> Samples: serial ports, wire protocols, phone apps,
  log readers and writers, replay; ``open_source(url)``.
* ``imutrack.simulator``: motion profiles -> ground truth and synthetic samples, onto a pty, a
  log, a source or an emulated phone app.
* ``imutrack.service``: the running tracker, the HTTP app and its page, the ``imutrack`` command.

``imutrack.errors`` holds the one error tree (``ImutrackError`` at its root).

Conventions everywhere: quaternions (w, x, y, z), scalar first, Hamilton product, sensor-to-earth
(v_earth = q v_sensor q*); earth frame ENU; time s, angular rate rad/s, specific force m/s^2,
magnetic field uT.
"""

__version__ = "0.2.0"
