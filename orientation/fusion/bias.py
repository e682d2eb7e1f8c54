"""Gyro bias: a Kalman filter on b (rad/s, sensor frame), covariance P (3x3).

    predict       P <- P + q I per correction (q = sigma_drift^2 / T_forget * T), each
                  variance capped at sigma_init^2;
    rest          y = LP(w) (rest.py), C = I, R = sigma_rest^2 rest_tau / T;
    motion        a bias error db = b_true - b turns the estimate in E6 at the rate R6 db
                  (R6 the matrix of q_a q_g), which the inclination correction undoes at
                  the rate w_c = r / T (r its rotation vector, horizontal). Passing R6 and
                  R6 b through the accelerometer's low-pass (so their lag matches w_c's):
                      y = -w_c + LP(R6 b)_xy,   C = LP(R6)_xy,
                      R = (sigma_motion^2 + (s_g^2 LP|w|^2)) tau_acc / T,
                  s_g the gyro scale-factor uncertainty: a scale error turns the estimate
                  at s_g |w|, which the correction also undoes and which is not bias;
    update        S = C P C' + R, K = P C' S^-1, b <- b + K (y - C b), P <- P - K C P,
                  then b clipped to +-bias_clip.

Measurement noises are noise levels over a correlation time (rest_tau, tau_acc), so the
information gained per second does not depend on the rate. P is stored as its upper
triangle (xx, xy, xz, yy, yz, zz) at ``S.p``.
"""

from __future__ import annotations

import math

from .._jit import jitable
from .layout import C, S

__all__ = ["predict", "update_direct", "update_rows", "clip", "store_sigma", "save_prior"]


@jitable
def predict(s, c):
    """P <- P + q I, each variance capped at sigma_init^2 (q = c[bias_q], per correction)."""
    q = c[C.bias_q]
    cap = c[C.bias_sigma_init] * c[C.bias_sigma_init]
    s[S.p] = min(s[S.p] + q, cap)
    s[S.p + 3] = min(s[S.p + 3] + q, cap)
    s[S.p + 5] = min(s[S.p + 5] + q, cap)


@jitable
def save_prior(s):
    """Remember P before this correction's updates (the smoother's prior)."""
    for k in range(6):
        s[S.p_prior + k] = s[S.p + k]


@jitable
def update_direct(s, yx, yy, yz, r):
    """Update with C = I: S = P + r I, K = P S^-1, b += K (y - b), P -= K P."""
    p = S.p
    pxx, pxy, pxz, pyy, pyz, pzz = s[p], s[p + 1], s[p + 2], s[p + 3], s[p + 4], s[p + 5]
    a, b_, c_, d, e, f = pxx + r, pxy, pxz, pyy + r, pyz, pzz + r
    # inverse of the symmetric [[a b c] [b d e] [c e f]] by cofactors
    m00 = d * f - e * e
    m01 = c_ * e - b_ * f
    m02 = b_ * e - c_ * d
    m11 = a * f - c_ * c_
    m12 = b_ * c_ - a * e
    m22 = a * d - b_ * b_
    det = a * m00 + b_ * m01 + c_ * m02
    m00 /= det
    m01 /= det
    m02 /= det
    m11 /= det
    m12 /= det
    m22 /= det
    k00 = pxx * m00 + pxy * m01 + pxz * m02
    k01 = pxx * m01 + pxy * m11 + pxz * m12
    k02 = pxx * m02 + pxy * m12 + pxz * m22
    k10 = pxy * m00 + pyy * m01 + pyz * m02
    k11 = pxy * m01 + pyy * m11 + pyz * m12
    k12 = pxy * m02 + pyy * m12 + pyz * m22
    k20 = pxz * m00 + pyz * m01 + pzz * m02
    k21 = pxz * m01 + pyz * m11 + pzz * m12
    k22 = pxz * m02 + pyz * m12 + pzz * m22
    ex, ey, ez = yx - s[S.b], yy - s[S.b + 1], yz - s[S.b + 2]
    s[S.b] += k00 * ex + k01 * ey + k02 * ez
    s[S.b + 1] += k10 * ex + k11 * ey + k12 * ez
    s[S.b + 2] += k20 * ex + k21 * ey + k22 * ez
    s[p] = pxx - (k00 * pxx + k01 * pxy + k02 * pxz)
    s[p + 1] = pxy - (k00 * pxy + k01 * pyy + k02 * pyz)
    s[p + 2] = pxz - (k00 * pxz + k01 * pyz + k02 * pzz)
    s[p + 3] = pyy - (k10 * pxy + k11 * pyy + k12 * pyz)
    s[p + 4] = pyz - (k10 * pxz + k11 * pyz + k12 * pzz)
    s[p + 5] = pzz - (k20 * pxz + k21 * pyz + k22 * pzz)


@jitable
def update_rows(s, c00, c01, c02, c10, c11, c12, e0, e1, r):
    """Update with a 2x3 measurement matrix C (rows c0, c1), innovation e = y - C b, noise r I."""
    p = S.p
    pxx, pxy, pxz, pyy, pyz, pzz = s[p], s[p + 1], s[p + 2], s[p + 3], s[p + 4], s[p + 5]
    # u0 = P c0, u1 = P c1 (P symmetric, so C P = [u0'; u1'])
    u0x = pxx * c00 + pxy * c01 + pxz * c02
    u0y = pxy * c00 + pyy * c01 + pyz * c02
    u0z = pxz * c00 + pyz * c01 + pzz * c02
    u1x = pxx * c10 + pxy * c11 + pxz * c12
    u1y = pxy * c10 + pyy * c11 + pyz * c12
    u1z = pxz * c10 + pyz * c11 + pzz * c12
    s00 = c00 * u0x + c01 * u0y + c02 * u0z + r
    s01 = c00 * u1x + c01 * u1y + c02 * u1z
    s11 = c10 * u1x + c11 * u1y + c12 * u1z + r
    det = s00 * s11 - s01 * s01
    i00 = s11 / det
    i01 = -s01 / det
    i11 = s00 / det
    # K = [u0 u1] S^-1
    k0x = u0x * i00 + u1x * i01
    k1x = u0x * i01 + u1x * i11
    k0y = u0y * i00 + u1y * i01
    k1y = u0y * i01 + u1y * i11
    k0z = u0z * i00 + u1z * i01
    k1z = u0z * i01 + u1z * i11
    s[S.b] += k0x * e0 + k1x * e1
    s[S.b + 1] += k0y * e0 + k1y * e1
    s[S.b + 2] += k0z * e0 + k1z * e1
    # P <- P - K C P = P - (K_0 u0' + K_1 u1')
    s[p] = pxx - (k0x * u0x + k1x * u1x)
    s[p + 1] = pxy - (k0x * u0y + k1x * u1y)
    s[p + 2] = pxz - (k0x * u0z + k1x * u1z)
    s[p + 3] = pyy - (k0y * u0y + k1y * u1y)
    s[p + 4] = pyz - (k0y * u0z + k1y * u1z)
    s[p + 5] = pzz - (k0z * u0z + k1z * u1z)


@jitable
def clip(s, c):
    """b clipped to +-bias_clip per axis."""
    lim = c[C.bias_clip]
    for k in range(3):
        s[S.b + k] = min(max(s[S.b + k], -lim), lim)


@jitable
def store_sigma(s):
    """sigma = sqrt of the diagonal of P (the per-sample output)."""
    s[S.sigma] = math.sqrt(max(s[S.p], 0.0))
    s[S.sigma + 1] = math.sqrt(max(s[S.p + 3], 0.0))
    s[S.sigma + 2] = math.sqrt(max(s[S.p + 5], 0.0))
