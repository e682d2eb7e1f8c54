"""Batch execution of step.py: compiled with numba, or a plain-Python loop without it."""

from __future__ import annotations

import numpy as np

from .. import _jit
from . import step as _step
from .coefficients import coefficients

__all__ = ["run_batch", "run_online", "COMPILED"]

_run_compiled = _jit.njit(_step.run)
COMPILED = _run_compiled is not None


def _run_python(s, c, t, gyr, acc, mag, given, q_out, bias_out, sigma_out, flags_out):
    """Fallback: the same step() on lists of floats, row by row."""
    s_list = s.tolist()
    c_list = c.tolist()
    t_list = t.tolist()
    external = c_list[_step.C_BIAS_EXTERNAL] > 0.0
    for k, (g, a, m) in enumerate(zip(gyr.tolist(), acc.tolist(), mag.tolist())):
        dt = t_list[k] - t_list[k - 1] if k > 0 else 0.0
        if external:
            s_list[_step.B:_step.B + 3] = given[k, :3].tolist()
            c_list[_step.C_TAU_MAG] = float(given[k, 3])
        _step.step(s_list, c_list, g[0], g[1], g[2], a[0], a[1], a[2], m[0], m[1], m[2], dt)
        q_out[k] = _step.output(s_list)
        bias_out[k] = s_list[_step.B:_step.B + 3]
        sigma_out[k] = [s_list[_step.P], s_list[_step.P + 3], s_list[_step.P + 5]]
        flags_out[k] = (s_list[_step.REST], s_list[_step.MAG_DIST], s_list[_step.ACC_REJ],
                        s_list[_step.HEADING_AGE])
    np.sqrt(np.maximum(sigma_out, 0.0), out=sigma_out)
    s[:] = s_list


def run_batch(s: np.ndarray, c: np.ndarray, t, gyr, acc, mag, given=None):
    """Run rows of (t (N,), gyr, acc, mag (N, 3), NaN = missing) from state s (updated in
    place) with coefficients c; given (N, 4) = (bias rad/s, tau_mag s) per row is used when
    c sets bias_external.
    Returns q (N, 4), bias (N, 3), bias_sigma (N, 3), flags (N, 4) (see step.run)."""
    n = len(t)
    if given is None:
        if c[_step.C_BIAS_EXTERNAL] > 0.0:
            raise ValueError("bias_external needs the given (N, 4) rows")
        given = np.zeros((1, 4))
    q = np.empty((n, 4))
    bias = np.empty((n, 3))
    sigma = np.empty((n, 3))
    flags = np.empty((n, 4))
    runner = _run_compiled if COMPILED else _run_python
    runner(s, c, t, gyr, acc, mag, given, q, bias, sigma, flags)
    return q, bias, sigma, flags


def run_online(t, gyr, acc, mag, params, mode: str, q0=None, given=None,
               field=None):
    """One causal pass over arrays (acc/mag (N, 3) with NaN rows, never None).

    given (N, 4): per row, the gyro bias (rad/s) to use instead of estimating it, and the
    heading time constant tau_mag (s); field: (norm uT, dip rad) of the undisturbed field,
    known from the start (both for the offline passes).
    Returns (q, bias, bias_sigma, flags, final state array)."""
    c = np.array(coefficients(params, mode))
    if given is not None:
        c[_step.C_BIAS_EXTERNAL] = 1.0
    s = np.zeros(_step.N_STATE)
    w, x, y, z = (1.0, 0.0, 0.0, 0.0) if q0 is None else (float(v) for v in q0)
    _step.init_state(s, c, w, x, y, z)
    if field is not None:
        _step.set_reference_field(s, *field)
    q, bias, sigma, flags = run_batch(s, c, t, gyr, acc, mag, given)
    return q, bias, sigma, flags, s
