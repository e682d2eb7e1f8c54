"""Drift-free orientation estimation: gyro strapdown integration by quaternion
exponentials, corrected by the accelerometer (inclination) and the magnetometer
(heading), with gyro bias estimation, rest and magnetic-disturbance detection.

* ``FusionFilter``: streaming, plain Python, one Sample per ``step``.
* ``fuse``: a whole SampleBatch, compiled with numba; online (same numbers as the
  streaming filter) or offline (acausal, forward-backward).
* ``FusionParams`` (tuning, physical units), ``FusionState`` (resumable, JSON-safe).
"""

from .batch import FusionResult, fuse
from .filter import FusionFilter
from .modes import FRAMES, MODES
from .params import FusionParams
from .state import FusionState

__all__ = ["FusionFilter", "FusionParams", "FusionState", "FusionResult", "fuse", "FRAMES", "MODES"]
