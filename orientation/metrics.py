"""Orientation error metrics, as the BROAD benchmark defines them.

For an estimate q and a reference r (both unit, sensor-to-earth, same earth frame),
the error quaternion expressed in the earth frame is e = q r*. Then

    total       = 2 acos(|e_w|)
    heading     = 2 atan(|e_z / e_w|)            (rotation about the earth's vertical)
    inclination = 2 acos(sqrt(e_w^2 + e_z^2))    (what remains: tilt error)

all in [0, pi] rad. A trial's score is the RMS over its valid samples, in degrees
(D. Laidig, M. Caruso, A. Cereatti, T. Seel, "BROAD - A Benchmark for Robust
Inertial Orientation Estimation", Data 6(7), 2021).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import quaternion as quat

__all__ = ["ErrorAngles", "error_angles", "rmse_deg"]


@dataclass(frozen=True)
class ErrorAngles:
    """Per-sample error angles (N,), rad: total, heading and inclination."""

    total: np.ndarray
    heading: np.ndarray
    inclination: np.ndarray


def error_angles(q, r) -> ErrorAngles:
    """Error of estimates q against references r, both (N, 4) (w, x, y, z)."""
    e = quat.multiply(q, quat.conjugate(r))
    ew = np.abs(e[..., 0])
    total = 2.0 * np.arccos(np.clip(ew, 0.0, 1.0))
    heading = 2.0 * np.arctan2(np.abs(e[..., 3]), ew)
    inclination = 2.0 * np.arccos(np.clip(np.sqrt(e[..., 0] ** 2 + e[..., 3] ** 2), 0.0, 1.0))
    return ErrorAngles(total, heading, inclination)


def rmse_deg(angles: np.ndarray, valid=None) -> float:
    """RMS in degrees of error angles (rad) over the samples where ``valid`` is true.

    Samples whose angle is NaN (reference not available) are left out as well.
    """
    angles = np.asarray(angles, dtype=np.float64)
    keep = np.isfinite(angles)
    if valid is not None:
        keep &= np.asarray(valid, dtype=bool)
    if not np.any(keep):
        raise ValueError("no valid samples to compute an error over")
    return float(np.degrees(np.sqrt(np.mean(angles[keep] ** 2))))
