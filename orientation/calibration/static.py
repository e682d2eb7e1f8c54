"""What a device at rest tells: rest periods, the gyro bias, and the accelerometer from static poses.

Rest (``rest_mask``): a sample is at rest when, over the window of ``window_s`` centred on it,
every gyro axis and every accelerometer axis varies less than its bound (standard deviation)
and the mean rate is below ``max_rate_rad_s`` (a still gyro reads its bias only). Runs of rest
shorter than ``min_rest_s`` are dropped and ``margin_s`` is cut off both ends of each (the
start and end of a motion). All vectorised (cumulative sums).

Gyro bias (``gyro_bias``): the mean gyro reading over the rest samples; its standard error
per axis is the readings' standard deviation over sqrt(n) (white noise).

Accelerometer (``fit_accelerometer``): each rest run's mean reading is a pose; poses whose
directions are within ``pose_merge_deg`` are one pose. The model a_cal = k (a - o) (per axis:
offset o, scale k) is fitted by Gauss-Newton to |a_cal| = g over the poses (six-position or
free poses). At least six poses are needed, and every axis must have been seen pointing up
and down (a direction component beyond +-0.5), else the fit is refused: the accelerometer is
then simply not calibrated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from imutrack.errors import CalibrationError

from .model import AccCalibration, GyroCalibration, vec3

__all__ = ["RestLimits", "rest_mask", "rest_runs", "gyro_bias", "fit_accelerometer", "GRAVITY"]

#: m/s^2, standard gravity: the norm a calibrated accelerometer at rest reads unless told otherwise.
GRAVITY = 9.80665


@dataclass(frozen=True)
class RestLimits:
    """What counts as rest (standard deviations over a window, and the mean rate)."""

    window_s: float = 0.5
    max_gyr_std_rad_s: float = 0.01
    max_acc_std_m_s2: float = 0.15
    max_rate_rad_s: float = 0.1
    min_rest_s: float = 1.0
    margin_s: float = 0.25
    pose_merge_deg: float = 5.0


def _period(t: np.ndarray) -> float:
    dt = np.diff(t)
    dt = dt[np.isfinite(dt) & (dt > 0.0)]
    return float(np.median(dt)) if dt.size else math.nan


def _moving(x: np.ndarray, half: int):
    """Mean and standard deviation (N, 3) over the centred windows of 2 half + 1 rows (NaN at the ends)."""
    n = len(x)
    out_mean = np.full_like(x, np.nan)
    out_std = np.full_like(x, np.nan)
    w = 2 * half + 1
    if n < w:
        return out_mean, out_std
    c1 = np.vstack([np.zeros((1, 3)), np.cumsum(x, axis=0)])
    c2 = np.vstack([np.zeros((1, 3)), np.cumsum(x * x, axis=0)])
    s1 = c1[w:] - c1[:-w]
    s2 = c2[w:] - c2[:-w]
    mean = s1 / w
    out_mean[half:n - half] = mean
    out_std[half:n - half] = np.sqrt(np.maximum(s2 / w - mean * mean, 0.0))
    return out_mean, out_std


def rest_runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[(start, stop), ...] of the runs of True in ``mask`` (stop exclusive)."""
    m = np.concatenate([[False], np.asarray(mask, dtype=bool), [False]])
    edges = np.flatnonzero(np.diff(m.astype(np.int8)))
    return list(zip(edges[::2].tolist(), edges[1::2].tolist()))


def rest_mask(t: np.ndarray, gyr: np.ndarray, acc: np.ndarray | None, limits: RestLimits = RestLimits()) -> np.ndarray:
    """(N,) bool: the samples at rest (see the module docstring). t s, gyr rad/s, acc m/s^2 (or None)."""
    t = np.asarray(t, dtype=np.float64)
    n = len(t)
    period = _period(t)
    if n == 0 or not math.isfinite(period):
        return np.zeros(n, dtype=bool)
    half = max(1, round(0.5 * limits.window_s / period))
    gyr = np.nan_to_num(np.asarray(gyr, dtype=np.float64), nan=1e3)
    g_mean, g_std = _moving(gyr, half)
    still = np.all(g_std < limits.max_gyr_std_rad_s, axis=1) & (np.linalg.norm(g_mean, axis=1) < limits.max_rate_rad_s)
    if acc is not None:
        _, a_std = _moving(np.nan_to_num(np.asarray(acc, dtype=np.float64), nan=1e3), half)
        still &= np.all(a_std < limits.max_acc_std_m_s2, axis=1)
    margin = round(limits.margin_s / period)
    shortest = round(limits.min_rest_s / period)
    out = np.zeros(n, dtype=bool)
    for start, stop in rest_runs(still):
        start, stop = start + margin, stop - margin
        if stop - start >= shortest:
            out[start:stop] = True
    return out


def gyro_bias(gyr: np.ndarray, rest: np.ndarray, period_s: float,
              temperature_degC: float | None = None) -> GyroCalibration:
    """The bias (rad/s) as the mean rate over the rest samples; CalibrationError without rest."""
    at_rest = np.asarray(gyr, dtype=np.float64)[np.asarray(rest, dtype=bool)]
    at_rest = at_rest[np.all(np.isfinite(at_rest), axis=1)]
    if len(at_rest) < 2:
        raise CalibrationError("no rest period found: put the device down for a few seconds")
    sigma = at_rest.std(axis=0, ddof=1) / math.sqrt(len(at_rest))
    return GyroCalibration(vec3(at_rest.mean(axis=0)), vec3(sigma), len(at_rest) * period_s, temperature_degC)


def poses(acc: np.ndarray, rest: np.ndarray, merge_deg: float = RestLimits.pose_merge_deg) -> np.ndarray:
    """(P, 3) mean accelerometer readings of the distinct static poses (m/s^2)."""
    acc = np.asarray(acc, dtype=np.float64)
    means: list[np.ndarray] = []
    weights: list[int] = []
    for start, stop in rest_runs(rest):
        block = acc[start:stop]
        block = block[np.all(np.isfinite(block), axis=1)]
        if len(block) == 0:
            continue
        mean = block.mean(axis=0)
        for j, other in enumerate(means):
            cos = float(mean @ other) / (np.linalg.norm(mean) * np.linalg.norm(other))
            if cos > math.cos(math.radians(merge_deg)):
                total = weights[j] + len(block)
                means[j] = (other * weights[j] + mean * len(block)) / total
                weights[j] = total
                break
        else:
            means.append(mean)
            weights.append(len(block))
    return np.array(means).reshape(-1, 3)


def fit_accelerometer(acc: np.ndarray, rest: np.ndarray, gravity: float = GRAVITY,
                      limits: RestLimits = RestLimits()) -> AccCalibration:
    """Offset and scale per axis from the static poses in ``acc`` (N, 3) m/s^2 at the ``rest``
    samples; CalibrationError (the reason) when the poses cannot determine them."""
    pose = poses(acc, rest, limits.pose_merge_deg)
    if len(pose) < 6:
        raise CalibrationError(f"{len(pose)} distinct static poses; at least 6 are needed "
                               "(rest the device on each face, or in six different orientations)")
    unit = pose / np.linalg.norm(pose, axis=1, keepdims=True)
    unseen = [axis for k, axis in enumerate("xyz") if not (unit[:, k].max() > 0.5 and unit[:, k].min() < -0.5)]
    if unseen:
        raise CalibrationError(f"the poses never had axis {', '.join(unseen)} pointing both up and down")
    offset = np.zeros(3)
    scale = np.ones(3)
    for _ in range(50):
        d = pose - offset
        a = d * scale
        n = np.linalg.norm(a, axis=1)
        r = n - gravity
        e = a / n[:, None]
        jac = np.hstack([-e * scale, e * d])  # d r / d offset, d r / d scale
        step, *_ = np.linalg.lstsq(jac, -r, rcond=None)
        offset += step[:3]
        scale += step[3:]
        if np.max(np.abs(step)) < 1e-12:
            break
    singular = np.linalg.svd(jac / np.linalg.norm(jac, axis=0), compute_uv=False)
    if not singular[-1] > 1e-6 * singular[0] or not np.all(scale > 0.0):
        raise CalibrationError("the static poses do not determine the accelerometer's offset and scale")
    r = np.linalg.norm((pose - offset) * scale, axis=1) - gravity
    return AccCalibration(vec3(offset), vec3(scale), gravity, float(np.sqrt(np.mean(r * r))), len(pose))
