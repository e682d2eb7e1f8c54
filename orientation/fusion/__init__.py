"""Drift-free orientation estimation: gyro strapdown integration by quaternion
exponentials, corrected by the accelerometer (inclination) and the magnetometer
(heading), with gyro bias estimation, rest and magnetic-disturbance detection.

* ``FusionFilter``: streaming, plain Python, one Sample per ``step`` (live service).
* ``fuse``: a whole SampleBatch, compiled with numba; online (the same numbers as the
  streaming filter) or offline (acausal: forward-backward passes, offline.py).
* ``FusionParams`` (tuning, physical units, rate independent), ``FusionState``
  (resumable, JSON-safe), ``FRAMES`` (what each mode's output means).

    f = FusionFilter()                      # mode "auto": gyro -> imu -> marg as sensors appear
    f.step(sample, dt)                      # dt: seconds since the previous sample (0 first)
    f.q, f.mode, f.frame, f.diagnostics()   # (w, x, y, z) sensor-to-ENU in marg mode
    r = fuse(batch, offline=True)           # r.q (N, 4), r.bias (N, 3), r.rest, ...

The equations are in step.py (one step, shared by both paths) and offline.py.
On the ten BROAD trials (bench/broad.py, one parameter set) the defaults give a mean
total RMSE of 1.96 deg online and 1.99 deg offline (marg), 0.59 deg inclination (imu).
"""

from .batch import FusionResult, fuse
from .filter import FusionFilter
from .modes import FRAMES, MODES
from .params import FusionParams
from .state import FusionState

__all__ = ["FusionFilter", "FusionParams", "FusionState", "FusionResult", "fuse", "FRAMES", "MODES"]
