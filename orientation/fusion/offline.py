"""Offline (acausal) fusion of a whole log: forward-backward passes and their fusion.

1. Bias smoothing. A forward pass and a backward pass (time reversed: t -> -t, gyro
   negated and shifted by one row, so the reversed bias is -b) each estimate the bias and
   its standard deviation; per sample and axis the two are fused by inverse variance,
       b_s = (b_f / s_f^2 + b_b / s_b^2) / (1 / s_f^2 + 1 / s_b^2),  1/s_s^2 = 1/s_f^2 + 1/s_b^2,
   the fixed-interval smoothing of a random-walk state from its two filtered estimates.
2. Final passes. Forward and backward passes are repeated with the smoothed bias given
   (not re-estimated). Knowing the bias, the gyro can carry the heading longer: the
   heading time constant is offline_heading_budget / max(s_s) (the heading a one-sigma
   bias error turns in one time constant), within [tau_mag, tau_mag_offline]. Both passes
   know the undisturbed field from the start (norm and dip: medians over the whole log),
   so a log that starts in a disturbed field does not take it for the reference.
3. Merge. Each pass lags in its own direction of time, so the two err in opposite
   directions and their mean cancels the lag. With the earth-frame difference
   e = q_b q_f* and its rotation vector r = 2 log e split into the vertical part r_z
   (heading) and the horizontal part r_h (inclination), applied through the exponential:
       q = exp((r_h / 2 + w_z r_z) / 2) q_f,        w_z = v_f / (v_f + v_b),
   v = 1 + (heading_age / offline_heading_time)^2 the relative heading variance of a pass
   that has gone heading_age seconds without a magnetometer correction: the heading leans
   on the pass that saw the field most recently.
In imu mode the backward pass starts from the forward pass's last orientation and the
heading is the forward pass's (it is relative to the start); gyro mode returns the
forward pass with the smoothed bias.
"""

from __future__ import annotations

import numpy as np

from .. import quaternion as quat
from .kernel import run_online

__all__ = ["run_offline", "smoothed_bias", "heading_time_constant", "reference_field", "combine"]


def _reverse(t, gyr, acc, mag) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The log in reversed time. Gyro row k holds the rate over (t[k-1], t[k]], so reversed
    row j (time -t[N-1-j]) must carry -gyr[N-j], the rate over the interval it closes."""
    gyr_r = -np.concatenate((gyr[-1:], gyr[:0:-1]))
    return (-t[::-1].copy(), gyr_r, acc[::-1].copy(), mag[::-1].copy())


def reference_field(q, mag, min_norm):
    """(norm uT, dip rad) of the undisturbed field: medians over the log of the readings'
    norm and dip (angle below the horizon, with the orientations q (N, 4)), robust while
    disturbances last less than half of it. None without usable readings."""
    norm = np.linalg.norm(mag, axis=1)
    keep = np.isfinite(norm) & (norm >= min_norm)
    if not np.any(keep):
        return None
    m_e = quat.rotate(q[keep], mag[keep])
    dip = np.arctan2(-m_e[:, 2], np.hypot(m_e[:, 0], m_e[:, 1]))
    return float(np.median(norm[keep])), float(np.median(dip))


def _backward(t, gyr, acc, mag, params, mode, q0=None, given=None, field=None):
    """A causal pass over the reversed log; outputs flipped back to forward order."""
    rev = None
    if given is not None:
        rev = given[::-1].copy()
        rev[:, :3] *= -1.0
    q, b, sigma, flags, s = run_online(*_reverse(t, gyr, acc, mag), params, mode, q0, rev, field)
    return q[::-1], -b[::-1], sigma[::-1], flags[::-1], s


def smoothed_bias(b_f, s_f, b_b, s_b) -> tuple[np.ndarray, np.ndarray]:
    """Inverse-variance fusion of two bias estimates (N, 3) with deviations (N, 3):
    (smoothed bias, its deviation)."""
    w_f = 1.0 / np.maximum(s_f, 1e-12) ** 2
    w_b = 1.0 / np.maximum(s_b, 1e-12) ** 2
    return (w_f * b_f + w_b * b_b) / (w_f + w_b), 1.0 / np.sqrt(w_f + w_b)


def heading_time_constant(sigma, params) -> np.ndarray:
    """Per-sample heading time constant (s) of the final passes, from the smoothed bias
    deviation sigma (N, 3) rad/s: tau = offline_heading_budget / max(sigma), so that a
    one-sigma bias error turns the heading by at most the budget, within
    [tau_mag, tau_mag_offline]."""
    budget = np.radians(params.offline_heading_budget_deg)
    tau = budget / np.maximum(np.max(sigma, axis=1), 1e-12)
    return np.clip(tau, params.tau_mag, max(params.tau_mag, params.tau_mag_offline))


def combine(q_f, q_b, w_heading) -> np.ndarray:
    """exp((r_h / 2 + w_heading r_z) / 2) q_f with r = 2 log(q_b q_f*) (see module doc)."""
    r = quat.to_rotvec(quat.multiply(q_b, quat.conjugate(q_f)))
    step = np.empty_like(r)
    step[:, :2] = 0.5 * r[:, :2]
    step[:, 2] = w_heading * r[:, 2]
    return quat.multiply(quat.from_rotvec(step), q_f)


def run_offline(t, gyr, acc, mag, params, mode, q0=None):
    """Acausal estimate over arrays; returns (q, bias, bias_sigma, flags, final state)."""
    q_1, b_f, s_f, _, _ = run_online(t, gyr, acc, mag, params, mode, q0)
    _, b_b, s_b, _, _ = _backward(t, gyr, acc, mag, params, mode)
    bias, sigma = smoothed_bias(b_f, s_f, b_b, s_b)
    given = np.column_stack((bias, heading_time_constant(sigma, params)))
    field = reference_field(q_1, mag, params.mag_min_norm) if mode == "marg" else None
    q_f, _, _, flags_f, state = run_online(t, gyr, acc, mag, params, mode, q0, given, field)
    if mode == "gyro" or len(t) == 0:
        return q_f, bias, sigma, flags_f, state
    q_b, _, _, flags_b, _ = _backward(t, gyr, acc, mag, params, mode, q_f[-1], given, field)
    if mode == "imu":
        w_heading = np.zeros(len(t))
    else:
        v_f = 1.0 + (flags_f[:, 3] / params.offline_heading_time) ** 2
        v_b = 1.0 + (flags_b[:, 3] / params.offline_heading_time) ** 2
        w_heading = v_f / (v_f + v_b)
    flags = flags_f.copy()
    flags[:, 1] = np.minimum(flags_f[:, 1], flags_b[:, 1])  # disturbed as seen from both sides
    return combine(q_f, q_b, w_heading), bias, sigma, flags, state
