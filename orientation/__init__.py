"""imutrack's core: quaternion algebra, gyro integration, fusion filters, the Sample type.

Pure computation, no I/O. Conventions: quaternions are (w, x, y, z), Hamilton,
sensor-to-earth (v_earth = q v_sensor q*); earth frame ENU; SI units (s, rad/s,
m/s^2) and uT for the magnetic field.
"""

from . import quaternion
from .integrate import GyroIntegrator, integrate_gyro
from .sample import Sample, SampleBatch, Vec3

__all__ = ["quaternion", "GyroIntegrator", "integrate_gyro", "Sample", "SampleBatch", "Vec3"]
