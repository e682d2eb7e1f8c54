"""Put sensors recorded on their own instants onto the gyroscope's timeline.

The gyroscope drives the timeline (every output row is a gyro sample). Another stream
(accelerometer, magnetometer: linear interpolation; reference quaternions: slerp) gets a
value at gyro instant t only when t falls between two of its samples that are at most
``max_gap`` apart (default: ``gap_periods`` of that stream's median period), or exactly on
one of its samples; elsewhere (before its first sample, after its last, inside a dropout)
the row is NaN, which SampleBatch reads as "no reading". Vectorised with searchsorted.
"""

from __future__ import annotations

import numpy as np

from imutrack.orientation import quaternion as quat

__all__ = ["median_period", "measured_rate", "bracket", "interpolate_linear", "interpolate_slerp"]


def median_period(t: np.ndarray) -> float:
    """Median of the positive time steps of ``t`` (s); NaN with fewer than two distinct times."""
    dt = np.diff(np.asarray(t, dtype=np.float64))
    dt = dt[dt > 0]
    return float(np.median(dt)) if dt.size else float("nan")


def measured_rate(t: np.ndarray) -> float | None:
    """1 / median period (Hz), or None when it cannot be measured."""
    period = median_period(t)
    return 1.0 / period if period == period else None


def bracket(t_out: np.ndarray, t_in: np.ndarray, max_gap: float | None, gap_periods: float):
    """Indices and weights for sampling stream ``t_in`` (sorted, s) at instants ``t_out``.

    Returns (i0, frac, inside, exact): for rows with ``inside``, the value is between samples
    i0 and i0 + 1 at fraction frac; rows with ``exact`` fall on sample i0 itself.
    """
    t_out = np.asarray(t_out, dtype=np.float64)
    t_in = np.asarray(t_in, dtype=np.float64)
    n = len(t_in)
    if n == 0:
        none = np.zeros(len(t_out), dtype=bool)
        return np.zeros(len(t_out), dtype=np.intp), np.zeros(len(t_out)), none, none
    if max_gap is None:
        max_gap = gap_periods * median_period(t_in)
    i = np.searchsorted(t_in, t_out, side="right") - 1
    at = np.clip(i, 0, n - 1)
    exact = (i >= 0) & (t_in[at] == t_out)
    i0 = np.clip(i, 0, max(n - 2, 0))
    if n >= 2:
        step = t_in[i0 + 1] - t_in[i0]
        inside = (i >= 0) & (i < n - 1) & (step > 0) & (step <= max_gap) & ~exact
        frac = np.where(inside, (t_out - t_in[i0]) / np.where(step > 0, step, 1.0), 0.0)
    else:
        inside = np.zeros(len(t_out), dtype=bool)
        frac = np.zeros(len(t_out))
    return np.where(exact, at, i0), frac, inside, exact


def interpolate_linear(t_out, t_in, values, *, max_gap: float | None = None, gap_periods: float = 2.0) -> np.ndarray:
    """Stream (t_in (M,), values (M, k)) linearly interpolated at t_out (N,): (N, k), NaN where no data."""
    values = np.asarray(values, dtype=np.float64)
    i0, frac, inside, exact = bracket(t_out, t_in, max_gap, gap_periods)
    out = np.full((len(i0), values.shape[1]), np.nan)
    if inside.any():
        a = values[i0[inside]]
        b = values[i0[inside] + 1]
        out[inside] = a + frac[inside, None] * (b - a)
    out[exact] = values[i0[exact]]
    return out


def interpolate_slerp(t_out, t_in, q, *, max_gap: float | None = None, gap_periods: float = 2.0) -> np.ndarray:
    """Unit quaternions (t_in (M,), q (M, 4) w,x,y,z) slerped at t_out (N,): (N, 4), NaN where unknown.

    A row between a known and an unknown (NaN) quaternion is NaN.
    """
    q = np.asarray(q, dtype=np.float64)
    i0, frac, inside, exact = bracket(t_out, t_in, max_gap, gap_periods)
    out = np.full((len(i0), 4), np.nan)
    if inside.any():
        a = q[i0[inside]]
        b = q[i0[inside] + 1]
        known = np.isfinite(a).all(axis=1) & np.isfinite(b).all(axis=1)
        rows = np.flatnonzero(inside)[known]
        out[rows] = quat.slerp(a[known], b[known], frac[rows])
    out[exact] = q[i0[exact]]
    return out
