"""Batch execution of step.py: compiled with numba, or a plain-Python loop without it."""

from __future__ import annotations

import threading

import numpy as np

from .. import _jit
from . import step as _step
from .coefficients import coefficients
from .layout import CHUNK, COEF, GIVEN, RECORD, STATE, C

__all__ = ["run_batch", "run_chunk", "run_online", "chunk_ready", "COMPILED"]

_run_compiled = _jit.njit(_step.run)
_run_chunk_compiled = _jit.njit(_step.run_chunk)
COMPILED = _run_compiled is not None


_chunk_loaded = threading.Event()
_chunk_loading = threading.Lock()


def _load_chunk_kernel() -> None:
    try:  # the signature of every live call: C-contiguous float64 state, coefficients and rows
        _run_chunk_compiled(np.zeros(STATE.size), np.zeros(COEF.size), np.zeros((0, CHUNK.size)))
    finally:
        _chunk_loaded.set()


def chunk_ready(wait: bool = False) -> bool:
    """Whether the compiled chunk loop runs without waiting. The first call starts loading it (from
    the on-disk kernel cache: well under a second; compiling it afresh: 10 to 20 s) in a thread of
    its own, so a live service is never held up by the compiler: until it is ready,
    FusionFilter.step_chunk steps in plain Python (the same numbers). ``wait``: block until ready.
    Without numba: True (the plain-Python loop is all there is)."""
    if not COMPILED:
        return True
    if _chunk_loading.acquire(blocking=False):
        threading.Thread(target=_load_chunk_kernel, name="imutrack-compile-chunk", daemon=True).start()
    if wait:
        _chunk_loaded.wait()
    return _chunk_loaded.is_set()


def run_chunk(s: list[float], c: list[float], rows: np.ndarray) -> tuple[list[float], list[float]]:
    """Step the state ``s`` (a list, as FusionFilter keeps it) with coefficients ``c`` through
    ``rows`` (N, len(layout.CHUNK)) in the compiled loop (step.run_chunk); the new (s, c) as lists.
    Without numba, step.run_chunk runs on the lists themselves (rows as a list of lists). The
    compiled loop is loaded on the first call if ``chunk_ready`` has not loaded it yet."""
    if not COMPILED:
        _step.run_chunk(s, c, _Rows(rows))
        return s, c
    s_array = np.array(s)
    c_array = np.array(c)  # a correction may refresh the coefficients (step.correct)
    _run_chunk_compiled(s_array, c_array, rows)
    return s_array.tolist(), c_array.tolist()


def _run_python(s, c, t, gyr, acc, mag, given, q_out, bias_out, sigma_out, flags_out, record):
    """Fallback: step.run itself on plain Python floats (lists; much faster than numpy
    scalars), the arrays seen through _Rows; the outputs copied back."""
    s_list = s.tolist()
    c_list = c.tolist()
    arrays = (gyr, acc, mag, given, q_out, bias_out, sigma_out, flags_out, record)
    rows = [_Rows(a) for a in arrays]
    _step.run(s_list, c_list, _Rows(t[:, None]).column(0), *rows)
    for a, r in zip(arrays[4:], rows[4:]):
        if len(a):
            a[:] = r.rows
    s[:] = s_list
    c[:] = c_list


class _Rows:
    """A 2-D array as a list of lists with numpy-style [k, j] indexing and ``shape``."""

    def __init__(self, array):
        self.shape = np.shape(array)
        self.rows = array.tolist()

    def __getitem__(self, index):
        k, j = index
        return self.rows[k][j]

    def __setitem__(self, index, value):
        k, j = index
        self.rows[k][j] = value

    def column(self, j):
        return _Column([row[j] for row in self.rows])


class _Column(list):
    """A 1-D list with ``shape`` (what run reads of t)."""

    @property
    def shape(self):
        return (len(self),)


def run_batch(s: np.ndarray, c: np.ndarray, t, gyr, acc, mag, given=None, record: bool = False):
    """Run rows of (t (N,), gyr, acc, mag (N, 3), NaN = missing) from state s (updated in
    place) with coefficients c; given (N, len(GIVEN)): per row the bias and q_a, used where
    c sets given_bias / given_inclination. Returns q (N, 4), bias (N, 3), bias_sigma (N, 3),
    flags (3, N) bool (see step.run) and the record (N, len(RECORD)) (empty unless record)."""
    n = len(t)
    if given is None:
        if c[C.given_bias] > 0.0 or c[C.given_inclination] > 0.0:
            raise ValueError("given_bias / given_inclination need the given rows (layout.GIVEN)")
        given = np.zeros((1, len(GIVEN)))
    q = np.empty((n, 4))
    bias = np.empty((n, 3))
    sigma = np.empty((n, 3))
    flags = np.empty((3, n), dtype=np.bool_)
    rec = np.empty((n if record else 0, len(RECORD)))
    if COMPILED:
        _run_compiled(s, c, t, gyr, acc, mag, given, q, bias, sigma, flags, rec)
    else:
        _run_python(s, c, t, gyr, acc, mag, given, q, bias, sigma, flags, rec)
    return q, bias, sigma, flags, rec


def run_online(t, gyr, acc, mag, params, mode: str, q0=None, given=None, given_inclination=False,
               record=False):
    """One causal pass over arrays (acc/mag (N, 3) with NaN rows, never None).

    given (N, len(GIVEN)): per row the gyro bias (rad/s) to use instead of estimating it
    and, with given_inclination, q_a (for the smoother's passes).
    Returns (q, bias, bias_sigma, flags, record, final state array)."""
    c = np.array(coefficients(params, mode))
    if given is not None:
        c[C.given_bias] = 1.0
        c[C.given_inclination] = 1.0 if given_inclination else 0.0
    s = np.zeros(STATE.size)
    w, x, y, z = (1.0, 0.0, 0.0, 0.0) if q0 is None else (float(v) for v in q0)
    _step.init_state(s, c, w, x, y, z)
    q, bias, sigma, flags, rec = run_batch(s, c, t, gyr, acc, mag, given, record)
    return q, bias, sigma, flags, rec, s

