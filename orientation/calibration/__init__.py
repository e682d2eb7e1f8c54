"""Sensor calibration: magnetometer hard and soft iron, gyro bias, accelerometer offset and scale.

Pure computation, no I/O (the calibration file is read and written by
``imutrack.drivers.calibration_file``; it is applied to a source's samples by
``drivers.calibrated``). Conventions in ``model.py``: every correction maps a raw reading,
sensor frame, imutrack units, to a calibrated one.

    coverage.py    equal-area direction bins and the fraction of the sphere visited
    ellipsoid.py   the magnetometer fit: Li & Griffiths (2004), then a geometric refinement
    static.py      rest periods, gyro bias at rest, accelerometer from static poses
    model.py       Calibration (and its Mag/Gyro/Acc parts), applied to batches or per sample
    session.py     calibrate(batch): every fit the data supports; Collector for a live session
"""

from .coverage import DEFAULT_BINS, SphereBins
from .ellipsoid import MagFitLimits, fit_magnetometer, li_griffiths
from .model import AccCalibration, Calibration, GyroCalibration, MagCalibration
from .session import CalibrationReport, Collector, calibrate, utc_now
from .static import GRAVITY, RestLimits, fit_accelerometer, gyro_bias, rest_mask

__all__ = [
    "AccCalibration", "Calibration", "CalibrationReport", "Collector", "DEFAULT_BINS", "GRAVITY", "GyroCalibration",
    "MagCalibration", "MagFitLimits", "RestLimits", "SphereBins", "calibrate", "fit_accelerometer",
    "fit_magnetometer", "gyro_bias", "li_griffiths", "rest_mask", "utc_now",
]
