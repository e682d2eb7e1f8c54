"""Quaternion algebra, vectorised over arrays of shape (..., 4).

Conventions (used everywhere in imutrack):

* Components are scalar first: ``q = (w, x, y, z) = w + x i + y j + z k``.
* The product is Hamilton's: ``i^2 = j^2 = k^2 = ijk = -1``, so ``ij = k = -ji``.
* An orientation is the unit quaternion that rotates sensor-frame vectors into the
  earth frame (ENU unless a caller says otherwise) by the sandwich
  ``v_earth = q v_sensor q*``.
* Angles are radians. A rotation vector ``r`` (axis times angle) maps to the
  quaternion ``exp(r / 2)``.

Every function accepts any leading shape and broadcasts like numpy. Inputs are
converted to float64; nothing here mutates its arguments.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "identity",
    "multiply",
    "conjugate",
    "inverse",
    "norm",
    "normalize",
    "exp",
    "log",
    "from_rotvec",
    "to_rotvec",
    "from_axis_angle",
    "to_axis_angle",
    "rotate",
    "to_matrix",
    "from_matrix",
    "to_euler_zyx",
    "from_euler_zyx",
    "slerp",
    "angle_between",
    "continuous",
    "canonical",
]

def _as_float(a) -> np.ndarray:
    return np.asarray(a, dtype=np.float64)


def identity(shape: tuple[int, ...] | int = ()) -> np.ndarray:
    """Identity quaternions (1, 0, 0, 0) of shape ``shape + (4,)``."""
    shape = (shape,) if isinstance(shape, int) else tuple(shape)
    q = np.zeros(shape + (4,))
    q[..., 0] = 1.0
    return q


def multiply(p, q) -> np.ndarray:
    """Hamilton product ``p q`` of quaternions (..., 4) (not commutative).

    (p_w + p_v)(q_w + q_v) = p_w q_w - p_v . q_v + p_w q_v + q_w p_v + p_v x q_v
    """
    p = _as_float(p)
    q = _as_float(q)
    pw, px, py, pz = p[..., 0], p[..., 1], p[..., 2], p[..., 3]
    qw, qx, qy, qz = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        (
            pw * qw - px * qx - py * qy - pz * qz,
            pw * qx + px * qw + py * qz - pz * qy,
            pw * qy - px * qz + py * qw + pz * qx,
            pw * qz + px * qy - py * qx + pz * qw,
        ),
        axis=-1,
    )


def conjugate(q) -> np.ndarray:
    """Conjugate ``q* = (w, -x, -y, -z)``; the inverse of a unit quaternion."""
    q = _as_float(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def norm(q) -> np.ndarray:
    """Euclidean norm |q| of shape (...)."""
    return np.linalg.norm(_as_float(q), axis=-1)


def inverse(q) -> np.ndarray:
    """Multiplicative inverse ``q^-1 = q* / |q|^2`` (q non-zero)."""
    q = _as_float(q)
    return conjugate(q) / np.sum(q * q, axis=-1, keepdims=True)


def normalize(q) -> np.ndarray:
    """``q / |q|``. Raises ValueError for a zero or non-finite quaternion."""
    q = _as_float(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if not np.all(np.isfinite(n) & (n > 0.0)):
        raise ValueError("cannot normalise a zero or non-finite quaternion")
    return q / n


def _sin_over_x(x: np.ndarray) -> np.ndarray:
    """sin(x)/x for x >= 0, with the limit 1 at x = 0.

    No series is needed near zero: sin(x) is correctly rounded for tiny x, so the
    quotient keeps full precision; only x = 0 itself (0/0) is special.
    """
    safe = np.where(x > 0.0, x, 1.0)
    return np.where(x > 0.0, np.sin(safe) / safe, 1.0)


def exp(v) -> np.ndarray:
    """Exponential of the pure quaternion (0, v), v of shape (..., 3).

    For v = theta n with |n| = 1, n is a pure unit quaternion and n^2 = -1, so the
    power series splits into even and odd terms exactly as Euler's formula does:
    exp(theta n) = cos(theta) + n sin(theta). The result is a unit quaternion that
    rotates by the angle 2 theta about n.
    """
    v = _as_float(v)
    theta = np.linalg.norm(v, axis=-1)
    out = np.empty(v.shape[:-1] + (4,))
    out[..., 0] = np.cos(theta)
    out[..., 1:] = v * _sin_over_x(theta)[..., None]
    return out


def log(q) -> np.ndarray:
    """Logarithm of a unit quaternion: the v (..., 3) with exp(v) = q.

    The principal branch is returned: |v| <= pi, with q and -q giving branches that
    differ by pi (both describe the same rotation). ``to_rotvec`` picks the shorter.
    """
    q = _as_float(q)
    vec = q[..., 1:]
    s = np.linalg.norm(vec, axis=-1)
    theta = np.arctan2(s, q[..., 0])  # in [0, pi]
    # v = n theta with n = vec / s. theta / s keeps full precision for tiny s
    # (atan2(s, w) is then s / w); where s is 0 (or |vec|^2 underflowed) use that
    # limit, 1 / w, directly.
    w = q[..., 0]
    ratio = np.where(s > 0.0, theta / np.where(s > 0.0, s, 1.0), 1.0 / np.where(w != 0.0, w, 1.0))
    out = vec * ratio[..., None]
    # q = -1: exp(pi n) = -1 for every unit n; the axis is arbitrary, take x.
    minus_one = (s == 0.0) & (w < 0.0)
    return np.where(minus_one[..., None], np.array([np.pi, 0.0, 0.0]), out)


def canonical(q) -> np.ndarray:
    """The representative of q or -q with w >= 0 (the shorter rotation, angle <= pi)."""
    q = _as_float(q)
    return np.where(q[..., :1] < 0.0, -q, q)


def from_rotvec(r) -> np.ndarray:
    """Unit quaternion of the rotation vector r (..., 3) (axis * angle, rad): exp(r / 2)."""
    return exp(0.5 * _as_float(r))


def to_rotvec(q) -> np.ndarray:
    """Rotation vector (..., 3) of unit quaternion q, angle in [0, pi]: 2 log(q), w >= 0."""
    return 2.0 * log(canonical(q))


def from_axis_angle(axis, angle) -> np.ndarray:
    """Unit quaternion rotating by ``angle`` (rad, (...)) about ``axis`` (..., 3).

    The axis need not be unit length; it must be non-zero.
    """
    axis = _as_float(axis)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    if not np.all(n > 0.0):
        raise ValueError("rotation axis must be non-zero")
    half = 0.5 * _as_float(angle)[..., None]
    return np.concatenate((np.cos(half), np.sin(half) * axis / n), axis=-1)


def to_axis_angle(q) -> tuple[np.ndarray, np.ndarray]:
    """(unit axis (..., 3), angle (...) in [0, pi]) of unit quaternion q.

    For the identity rotation the axis is undefined; (1, 0, 0) is returned.
    """
    r = to_rotvec(q)
    angle = np.linalg.norm(r, axis=-1)
    safe = np.where(angle > 0.0, angle, 1.0)[..., None]
    axis = np.where(angle[..., None] > 0.0, r / safe, np.array([1.0, 0.0, 0.0]))
    return axis, angle


def rotate(q, v) -> np.ndarray:
    """Rotate vectors v (..., 3) by unit quaternions q (..., 4): the sandwich q (0, v) q*.

    Expanded with u = (x, y, z): q v q* = v + 2 w (u x v) + 2 u x (u x v).
    """
    q = _as_float(q)
    v = _as_float(v)
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def to_matrix(q) -> np.ndarray:
    """Rotation matrix R (..., 3, 3) of unit quaternion q, with R v = q v q*."""
    q = _as_float(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        (
            np.stack((1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)), axis=-1),
            np.stack((2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)), axis=-1),
            np.stack((2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)), axis=-1),
        ),
        axis=-2,
    )


def from_matrix(m) -> np.ndarray:
    """Unit quaternion (w >= 0) of a rotation matrix (..., 3, 3).

    Shepperd's method: take the largest of 4w^2 = 1 + tr, 4x^2 = 1 + 2 R00 - tr, ...
    as the pivot so the division is always by a number >= 1/2.
    """
    m = _as_float(m)
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    tr = m00 + m11 + m22
    # Candidate 4 * component^2 for w, x, y, z.
    d = np.stack((1 + tr, 1 + 2 * m00 - tr, 1 + 2 * m11 - tr, 1 + 2 * m22 - tr), axis=-1)
    pivot = np.argmax(d, axis=-1)
    s = np.sqrt(np.maximum(np.take_along_axis(d, pivot[..., None], axis=-1)[..., 0], 0.0))
    # Off-diagonal combinations: 4wx, 4wy, 4wz, 4xy, 4xz, 4yz.
    wx = m[..., 2, 1] - m[..., 1, 2]
    wy = m[..., 0, 2] - m[..., 2, 0]
    wz = m[..., 1, 0] - m[..., 0, 1]
    xy = m[..., 0, 1] + m[..., 1, 0]
    xz = m[..., 0, 2] + m[..., 2, 0]
    yz = m[..., 1, 2] + m[..., 2, 1]
    rows = np.stack(
        (
            np.stack((s * s, wx, wy, wz), axis=-1),
            np.stack((wx, s * s, xy, xz), axis=-1),
            np.stack((wy, xy, s * s, yz), axis=-1),
            np.stack((wz, xz, yz, s * s), axis=-1),
        ),
        axis=-2,
    )  # rows[..., i, :] = 4 * q_i * q
    q = np.take_along_axis(rows, pivot[..., None, None], axis=-2)[..., 0, :] / (2.0 * s[..., None])
    return canonical(normalize(q))


def to_euler_zyx(q) -> np.ndarray:
    """Euler angles (..., 3) = (yaw, pitch, roll), rad, of the intrinsic Z-Y'-X'' sequence.

    q = Rz(yaw) Ry(pitch) Rx(roll): yaw in (-pi, pi], pitch in [-pi/2, pi/2],
    roll in (-pi, pi]. At pitch = +-pi/2 (gimbal lock) roll is set to 0.
    """
    q = _as_float(q)
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    sin_pitch = np.clip(2.0 * (w * y - x * z), -1.0, 1.0)
    # atan2 of the exact components keeps full precision near +-pi/2, where asin does not.
    cos_pitch = np.hypot(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    pitch = np.arctan2(sin_pitch, cos_pitch)
    locked = cos_pitch < 1e-12
    # In gimbal lock only yaw - roll (pitch > 0) or yaw + roll (pitch < 0) is defined;
    # with roll = 0, q = Rz(yaw) Ry(+-pi/2) has z / w = tan(yaw / 2).
    locked_yaw = 2.0 * np.arctan2(z, w)
    yaw = np.where(
        locked,
        np.arctan2(np.sin(locked_yaw), np.cos(locked_yaw)),  # wrapped into (-pi, pi]
        np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z)),
    )
    roll = np.where(locked, 0.0, np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y)))
    return np.stack((yaw, pitch, roll), axis=-1)


def from_euler_zyx(ypr) -> np.ndarray:
    """Unit quaternion of intrinsic Z-Y'-X'' Euler angles ``(yaw, pitch, roll)`` (..., 3), rad."""
    ypr = _as_float(ypr)
    hy, hp, hr = 0.5 * ypr[..., 0], 0.5 * ypr[..., 1], 0.5 * ypr[..., 2]
    cy, sy = np.cos(hy), np.sin(hy)
    cp, sp = np.cos(hp), np.sin(hp)
    cr, sr = np.cos(hr), np.sin(hr)
    return np.stack(
        (
            cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr,
        ),
        axis=-1,
    )


def slerp(p, q, t) -> np.ndarray:
    """Spherical linear interpolation p (p* q)^t along the shorter arc; t in [0, 1] (...)."""
    p = _as_float(p)
    q = _as_float(q)
    t = _as_float(t)[..., None]
    # Go the short way: q and -q are the same rotation.
    q = np.where(np.sum(p * q, axis=-1, keepdims=True) < 0.0, -q, q)
    delta = multiply(conjugate(p), q)
    return multiply(p, exp(t * log(delta)))


def angle_between(p, q) -> np.ndarray:
    """Angle (...) in [0, pi] of the rotation taking p to q: 2 atan2(|vec(p* q)|, |w(p* q)|)."""
    e = multiply(conjugate(p), q)
    return 2.0 * np.arctan2(np.linalg.norm(e[..., 1:], axis=-1), np.abs(e[..., 0]))


def continuous(q) -> np.ndarray:
    """Sequence q (N, 4) with signs flipped so consecutive rows lie on one hemisphere.

    Row k is negated when needed so that q_k . q_{k-1} >= 0; row 0 is kept.
    """
    q = _as_float(q)
    if q.shape[0] < 2:
        return q.copy()
    dots = np.sum(q[1:] * q[:-1], axis=-1)
    signs = np.concatenate(([1.0], np.cumprod(np.where(dots < 0.0, -1.0, 1.0))))
    return q * signs[:, None]
