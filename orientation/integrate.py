"""Gyroscope integration by quaternion exponentials.

For body-frame angular rate w (rad/s) held constant over a step of dt seconds, the
orientation (sensor-to-earth, scalar first) obeys dq/dt = q (0, w) / 2, whose exact
solution over the step is

    q_{k+1} = q_k * exp(w_k dt_k / 2),     exp(v) = cos|v| + v/|v| sin|v|,

the increment right-multiplied because w is measured in the body frame. Sample k
carries the rate over the interval that ends at its timestamp, so row k of a batch
result is the orientation after sample k.

Two entry points give the same numbers (to rounding):

* ``GyroIntegrator``: streaming, one sample at a time, plain Python floats (no
  numpy calls, no allocation per sample);
* ``integrate_gyro``: a whole array at once, compiled with numba when available and
  otherwise a vectorised work-efficient prefix scan (the product is associative).

Both renormalise after every step, so |q| = 1 to machine precision over any length.
"""

from __future__ import annotations

import math

import numpy as np

from . import quaternion as quat
from ._jit import njit

__all__ = ["GyroIntegrator", "integrate_gyro"]


class GyroIntegrator:
    """Streaming q <- q * exp(w dt / 2); holds the orientation (w, x, y, z)."""

    __slots__ = ("w", "x", "y", "z")
    mode = "gyro"  # relative orientation: nothing absolute, the start is the identity

    def __init__(self, q0=(1.0, 0.0, 0.0, 0.0)) -> None:
        self.reset(q0)

    def reset(self, q0=(1.0, 0.0, 0.0, 0.0)) -> None:
        """Set the orientation to the unit quaternion q0 = (w, x, y, z) (normalised here)."""
        w, x, y, z = (float(c) for c in q0)
        n = math.sqrt(w * w + x * x + y * y + z * z)
        if not (n > 0.0 and math.isfinite(n)):
            raise ValueError(f"initial orientation {q0!r} is not a non-zero finite quaternion")
        self.w, self.x, self.y, self.z = w / n, x / n, y / n, z / n

    @property
    def q(self) -> tuple[float, float, float, float]:
        """The current orientation (w, x, y, z), sensor-to-earth."""
        return (self.w, self.x, self.y, self.z)

    def step(self, sample, dt: float) -> None:
        """Estimator interface: integrate ``sample.gyr`` over dt seconds."""
        self.update(sample.gyr, dt)

    def update(self, gyr, dt: float) -> None:
        """Integrate one sample: rate gyr = (x, y, z) rad/s (sensor frame) held for dt seconds."""
        hx = 0.5 * dt * gyr[0]
        hy = 0.5 * dt * gyr[1]
        hz = 0.5 * dt * gyr[2]
        theta = math.sqrt(hx * hx + hy * hy + hz * hz)
        # e = exp(h) = (cos theta, h sin(theta)/theta); sin(theta)/theta -> 1 at 0.
        s = math.sin(theta) / theta if theta > 0.0 else 1.0
        ew, ex, ey, ez = math.cos(theta), hx * s, hy * s, hz * s
        w, x, y, z = self.w, self.x, self.y, self.z
        w, x, y, z = (
            w * ew - x * ex - y * ey - z * ez,
            w * ex + x * ew + y * ez - z * ey,
            w * ey - x * ez + y * ew + z * ex,
            w * ez + x * ey - y * ex + z * ew,
        )
        n = math.sqrt(w * w + x * x + y * y + z * z)
        self.w, self.x, self.y, self.z = w / n, x / n, y / n, z / n


def _integrate_loop(gyr, dt, q0, out):
    """Compiled kernel: the exact operations of GyroIntegrator.update, in order."""
    w, x, y, z = q0[0], q0[1], q0[2], q0[3]
    for k in range(gyr.shape[0]):
        half = 0.5 * dt[k]
        hx = half * gyr[k, 0]
        hy = half * gyr[k, 1]
        hz = half * gyr[k, 2]
        theta = math.sqrt(hx * hx + hy * hy + hz * hz)
        s = math.sin(theta) / theta if theta > 0.0 else 1.0
        ew = math.cos(theta)
        ex = hx * s
        ey = hy * s
        ez = hz * s
        w, x, y, z = (
            w * ew - x * ex - y * ey - z * ez,
            w * ex + x * ew + y * ez - z * ey,
            w * ey - x * ez + y * ew + z * ex,
            w * ez + x * ey - y * ex + z * ew,
        )
        n = math.sqrt(w * w + x * x + y * y + z * z)
        w /= n
        x /= n
        y /= n
        z /= n
        out[k, 0] = w
        out[k, 1] = x
        out[k, 2] = y
        out[k, 3] = z
    return out


_integrate_compiled = njit(_integrate_loop)


def _prefix_products(e: np.ndarray) -> np.ndarray:
    """Inclusive prefix products P_k = e_0 e_1 ... e_k of quaternions e (N, 4).

    Work-efficient recursive scan: multiply neighbouring pairs, scan the N/2 pair
    products, then fill in the even positions. 2N products in log2(N) vectorised
    rounds, and every P_k is a product tree of depth O(log N), so rounding error
    grows with log N rather than N.
    """
    n = len(e)
    if n <= 1:
        return e.copy()
    pair_prefix = _prefix_products(quat.multiply(e[0 : n - 1 : 2], e[1:n:2]))  # = P_1, P_3, ...
    out = np.empty_like(e)
    out[0] = e[0]
    out[1::2] = pair_prefix
    out[2::2] = quat.multiply(pair_prefix[: (n - 1) // 2], e[2::2])  # P_2i = P_(2i-1) e_2i
    return out


def _integrate_scan(gyr: np.ndarray, dt: np.ndarray, q0: np.ndarray) -> np.ndarray:
    increments = quat.exp(gyr * (0.5 * dt)[:, None])
    q = quat.multiply(q0, _prefix_products(increments))
    return q / np.linalg.norm(q, axis=-1, keepdims=True)


def integrate_gyro(gyr, dt, q0=None, *, backend: str = "auto") -> np.ndarray:
    """Integrate a whole gyroscope record by quaternion exponentials.

    gyr: (N, 3) angular rate, rad/s, sensor frame.
    dt: step in seconds, a float (fixed rate) or an (N,) array; dt[k] is the
        interval that ends at sample k. Must be finite and >= 0.
    q0: initial orientation (w, x, y, z), sensor-to-earth; identity by default.
    backend: "auto" (compiled if numba is available), "numba" or "numpy".
    Returns (N, 4) unit quaternions (w, x, y, z); row k is the orientation after sample k.
    """
    gyr = np.ascontiguousarray(gyr, dtype=np.float64)
    if gyr.ndim != 2 or gyr.shape[1] != 3:
        raise ValueError(f"gyr must have shape (N, 3), got {gyr.shape}")
    n = gyr.shape[0]
    dt = np.broadcast_to(np.asarray(dt, dtype=np.float64), (n,))
    if not np.all(np.isfinite(dt) & (dt >= 0.0)):
        raise ValueError("dt must be finite and >= 0")
    if not np.all(np.isfinite(gyr)):
        raise ValueError("gyr contains NaN or infinite values")
    q0 = quat.identity() if q0 is None else quat.normalize(q0)
    if backend not in ("auto", "numba", "numpy"):
        raise ValueError(f"unknown backend {backend!r}")
    if backend == "numba" and _integrate_compiled is None:
        raise RuntimeError("the numba backend is not available (numba not importable or IMUTRACK_NO_NUMBA set)")
    if n == 0:
        return np.empty((0, 4))
    if backend != "numpy" and _integrate_compiled is not None:
        return _integrate_compiled(gyr, dt, q0, np.empty((n, 4)))
    return _integrate_scan(gyr, dt, q0)
