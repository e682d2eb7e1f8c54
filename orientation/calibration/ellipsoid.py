"""Magnetometer hard- and soft-iron calibration: an ellipsoid fit, refined geometrically.

Raw readings of a turning magnetometer lie on an ellipsoid, m = W^-1 u + o with |u| = B:
o the hard-iron offset (uT), W the soft-iron matrix (symmetric positive definite), B the
local field strength. Two steps:

1. Algebraic, ellipsoid-specific (Q. Li, J. G. Griffiths, "Least squares ellipsoid specific
   fitting", Geometric Modeling and Processing 2004, doi:10.1109/GMAP.2004.1290055). The
   quadric a x^2 + b y^2 + c z^2 + 2f yz + 2g xz + 2h xy + 2p x + 2q y + 2r z + d = 0 is fitted
   to the readings (centred and scaled to unit size first, for conditioning) by minimising
   |D' v|^2 subject to 4J - I^2 = 1 (I = a + b + c, J = ab + bc + ca - f^2 - g^2 - h^2), a
   constraint that only ellipsoids satisfy: with S = D D' split after the six quadratic terms,
   the quadratic part v1 is the eigenvector of C1^-1 (S11 - S12 S22^-1 S21) that satisfies the
   constraint (v1' C1 v1 > 0; its eigenvalue, the cost, is the one positive one, or zero for
   exact data) and the linear part v2 = -S22^-1 S21 v1. (4J - I^2 > 0 holds for
   every ellipsoid whose shortest semi-axis is more than half its longest: soft iron far
   beyond a ratio of 1.3.) No positive eigenvalue, or a quadric that is not a real
   ellipsoid, is refused.
2. Geometric (Gauss-Newton with Levenberg damping, exact Jacobian) over o (3) and the
   symmetric P (6), started from step 1, on the distance of each reading from the ellipsoid
   |P (m - o)| = 1 to first order, r_i = (|P d_i| - 1) / |P e_i| (uT; d_i = m_i - o, e_i the
   direction of P d_i, P e_i the gradient of |P d| with respect to m): the maximum-likelihood
   fit for isotropic noise on the raw readings, to first order. (The plain radial residual
   |P d_i| - 1, a distance on the calibrated sphere, weights each reading by |P e_i|, which the
   minimiser then trades against the offset: biased by 0.5-0.8 uT at 0.4 uT of noise when a
   third of the sphere is seen.) Readings farther than 5 times the RMS (and 0.1% of the
   field) are dropped once and the fit repeated (a spike, a magnet passing by).

Then W = B P with B the given field strength, or B = det(P)^(-1/3) (det W = 1) when none is
given. The reports: residual RMS (uT), field strength, coverage of the sphere by the
calibrated readings (coverage.py), the condition number of the refined fit's Jacobian with
its columns scaled to unit norm, and the offset's standard deviation from the residuals.
A fit from too little coverage, too few readings or an ill-conditioned Jacobian raises
CalibrationError with the reason.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from imutrack.errors import CalibrationError

from .coverage import DEFAULT_BINS, SphereBins
from .model import MagCalibration, mat3, vec3

__all__ = ["MagFitLimits", "fit_magnetometer", "li_griffiths", "sym_sqrt"]

#: The 6 x 6 constraint matrix of Li & Griffiths for k = 4: v1' C1 v1 = 4J - I^2.
_C1 = np.zeros((6, 6))
_C1[:3, :3] = np.array([[-1.0, 1.0, 1.0], [1.0, -1.0, 1.0], [1.0, 1.0, -1.0]])
_C1[3:, 3:] = -4.0 * np.eye(3)


@dataclass(frozen=True)
class MagFitLimits:
    """When a magnetometer fit is refused.

    min_samples: readings (after dropping non-finite ones).
    min_coverage: fraction of the equal-area direction bins (coverage.DEFAULT_BINS) the
        calibrated readings must visit; below it the ellipsoid's unseen part is a guess.
    max_condition: largest condition number of the scaled Jacobian of the refined fit.
    max_axis_ratio: largest ratio of the soft-iron matrix's largest to smallest eigenvalue.
        Mountings distort by tens of percent; a fit far beyond that has found a degenerate
        surface through too narrow a band of directions (a cone, a circle), on which its own
        coverage figure would mislead.
    """

    min_samples: int = 100
    min_coverage: float = 0.25
    max_condition: float = 1.0e6
    max_axis_ratio: float = 2.0


def sym_sqrt(a: np.ndarray) -> np.ndarray:
    """The symmetric positive definite square root of a symmetric positive definite matrix."""
    values, vectors = np.linalg.eigh(0.5 * (a + a.T))
    return (vectors * np.sqrt(values)) @ vectors.T


def li_griffiths(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Step 1: (offset (3,), Q (3, 3)) with (m - offset)' Q (m - offset) = 1 the ellipsoid that
    Li & Griffiths' fit gives for ``points`` (N, 3). CalibrationError if it finds none."""
    pts = np.asarray(points, dtype=np.float64)
    centre = pts.mean(axis=0)
    scale = float(np.sqrt(np.mean(np.sum((pts - centre) ** 2, axis=1))))
    if not scale > 0.0:
        raise CalibrationError("the magnetometer readings do not change: turn the device")
    x, y, z = ((pts - centre) / scale).T
    d = np.stack([x * x, y * y, z * z, 2 * y * z, 2 * x * z, 2 * x * y, 2 * x, 2 * y, 2 * z, np.ones_like(x)])
    s = d @ d.T
    s11, s12, s22 = s[:6, :6], s[:6, 6:], s[6:, 6:]
    try:
        t = np.linalg.solve(s22, s12.T)  # S22^-1 S21
        m = np.linalg.solve(_C1, s11 - s12 @ t)
    except np.linalg.LinAlgError:
        raise CalibrationError("the readings do not determine an ellipsoid (singular scatter matrix)") from None
    values, vectors = np.linalg.eig(m)
    real = np.abs(values.imag) <= 1e-9 * np.max(np.abs(values))
    # The solution satisfies the constraint, v1' C1 v1 > 0; its eigenvalue is the fit's cost
    # (>= 0; zero, to rounding, for points exactly on an ellipsoid).
    constraint = np.einsum("ik,ij,jk->k", vectors.real, _C1, vectors.real)
    candidates = np.flatnonzero(real & (constraint > 0.0))
    if candidates.size == 0:
        raise CalibrationError("the readings do not lie on an ellipsoid (no ellipsoid-specific solution)")
    v1 = vectors[:, candidates[np.argmin(values.real[candidates])]].real
    v2 = -t @ v1
    a, b, c, f, g, h = v1
    quad = np.array([[a, h, g], [h, b, f], [g, f, c]])
    lin = v2[:3]
    const = v2[3]
    try:
        x0 = -np.linalg.solve(quad, lin)
    except np.linalg.LinAlgError:
        raise CalibrationError("the fitted quadric has no centre") from None
    kappa = float(x0 @ quad @ x0 - const)
    q = quad / kappa if kappa != 0.0 else quad
    if kappa == 0.0 or np.any(np.linalg.eigvalsh(q) <= 0.0):
        raise CalibrationError("the fitted quadric is not an ellipsoid")
    return centre + scale * x0, q / (scale * scale)


_IU = np.triu_indices(3)  # the 6 free entries of the symmetric P: xx, xy, xz, yy, yz, zz


def _jacobian(pts: np.ndarray, offset: np.ndarray, p: np.ndarray):
    """Residuals r (N,) uT and their Jacobian (N, 9) over (o, P[_IU]).

    r = (|P d| - 1) / |P e|, d = m - o, e = P d / |P d|: the distance of m from the ellipsoid
    |P d| = 1 to first order (|P e| is the gradient of |P d| with respect to m), in uT."""
    d = pts - offset
    u = d @ p  # P symmetric: rows of (P d)'
    n = np.linalg.norm(u, axis=1)
    e = u / n[:, None]
    v = e @ p  # the gradient of |P d| with respect to m
    h = np.linalg.norm(v, axis=1)
    g = n - 1.0
    w = v @ p
    we = np.sum(w * e, axis=1)
    jac = np.empty((len(pts), 9))
    # offset: dg = -e'P, dh = -(w'P - (w'e) e'P) / (h |u|)
    ep = v
    dh = -(w @ p - we[:, None] * ep) / (h * n)[:, None]
    jac[:, :3] = -ep / h[:, None] - (g / (h * h))[:, None] * dh
    for col, (j, k) in enumerate(zip(*_IU)):
        ed = np.zeros_like(d)  # E d for the symmetric basis matrix E of entry (j, k)
        ee = np.zeros_like(d)  # E e
        ed[:, j] = d[:, k]
        ee[:, j] = e[:, k]
        if j != k:
            ed[:, k] = d[:, j]
            ee[:, k] = e[:, j]
        dg = np.sum(e * ed, axis=1)
        dh = (np.sum(v * ee, axis=1) + (np.sum(w * ed, axis=1) - we * dg) / n) / h
        jac[:, 3 + col] = dg / h - g / (h * h) * dh
    return g / h, jac


def _refine(pts: np.ndarray, offset: np.ndarray, p: np.ndarray, iterations: int = 30):
    """Step 2: Gauss-Newton with Levenberg damping. Returns (offset, P, residuals, Jacobian)."""
    r, jac = _jacobian(pts, offset, p)
    cost = float(r @ r)
    damping = 1e-6
    for _ in range(iterations):
        jtj = jac.T @ jac
        step = np.linalg.solve(jtj + damping * np.diag(np.diag(jtj)), -jac.T @ r)
        new_offset = offset + step[:3]
        new_p = p.copy()
        new_p[_IU] += step[3:]
        new_p[(_IU[1], _IU[0])] = new_p[_IU]
        new_r, new_jac = _jacobian(pts, new_offset, new_p)
        new_cost = float(new_r @ new_r)
        if new_cost <= cost:
            converged = cost - new_cost <= 1e-14 * max(cost, 1e-300) or np.max(np.abs(step)) < 1e-12
            offset, p, r, jac, cost = new_offset, new_p, new_r, new_jac, new_cost
            damping = max(damping / 10.0, 1e-12)
            if converged:
                break
        else:
            damping *= 10.0
            if damping > 1e8:
                break
    return offset, p, r, jac


def fit_magnetometer(mag: np.ndarray, field_uT: float | None = None, limits: MagFitLimits = MagFitLimits(),
                     bins: SphereBins = DEFAULT_BINS) -> MagCalibration:
    """Hard and soft iron from raw readings ``mag`` (N, 3) uT, sensor frame (NaN rows ignored).

    field_uT: the local field strength, if known (a geomagnetic model's value); the calibrated
    readings then lie on a sphere of that radius. Without it det W = 1. Raises
    CalibrationError when the data cannot give a trustworthy fit (``limits``), with the reason.
    """
    pts = np.asarray(mag, dtype=np.float64).reshape(-1, 3)
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    if len(pts) < limits.min_samples:
        raise CalibrationError(f"{len(pts)} magnetometer readings; at least {limits.min_samples} are needed")
    offset, q = li_griffiths(pts)
    p = sym_sqrt(q)
    offset, p, r, jac = _refine(pts, offset, p)
    rms = float(np.sqrt(np.mean(r * r)))
    keep = np.abs(r) <= max(5.0 * rms, 1e-3 * float(np.median(np.linalg.norm(pts - offset, axis=1))))
    if not keep.all() and keep.sum() >= limits.min_samples:
        pts = pts[keep]
        offset, p, r, jac = _refine(pts, offset, p)
    if np.any(np.linalg.eigvalsh(p) <= 0.0):
        raise CalibrationError("the refined fit is not an ellipsoid")
    det_root = float(np.linalg.det(p)) ** (1.0 / 3.0)
    big_b = float(field_uT) if field_uT is not None else 1.0 / det_root
    if not (math.isfinite(big_b) and big_b > 0.0):
        raise CalibrationError(f"the field strength must be > 0 uT, got {field_uT!r}")
    w = big_b * p
    calibrated = (pts - offset) @ w.T
    coverage = bins.coverage(calibrated)
    scaled = jac / np.linalg.norm(jac, axis=0)
    singular = np.linalg.svd(scaled, compute_uv=False)
    condition = float(singular[0] / singular[-1]) if singular[-1] > 0.0 else math.inf
    rms = float(np.sqrt(np.mean((np.linalg.norm(calibrated, axis=1) - big_b) ** 2)))
    dof = max(len(pts) - 9, 1)
    try:
        cov = np.linalg.inv(jac.T @ jac) * float(r @ r) / dof
        sigma = np.sqrt(np.maximum(np.diag(cov)[:3], 0.0))
    except np.linalg.LinAlgError:
        sigma = np.full(3, math.inf)
    fit = MagCalibration(
        offset_uT=vec3(offset), soft_iron=mat3(0.5 * (w + w.T)), field_uT=big_b,
        residual_rms_uT=rms, coverage=coverage, condition=condition,
        offset_sigma_uT=vec3(sigma), samples=len(pts),
    )
    eigen = np.linalg.eigvalsh(w)
    if eigen[-1] > limits.max_axis_ratio * eigen[0]:
        raise CalibrationError(
            f"the fitted ellipsoid's axes differ by a factor {eigen[-1] / eigen[0]:.2g} (at most "
            f"{limits.max_axis_ratio:g} is plausible): the readings span too narrow a band of directions; "
            "turn the device through every orientation, each face up and down", fit)
    if coverage < limits.min_coverage:
        raise CalibrationError(
            f"the readings cover {coverage:.0%} of the directions (at least {limits.min_coverage:.0%} needed): "
            "turn the device through every orientation, each face up and down", fit)
    if not condition <= limits.max_condition:
        raise CalibrationError(f"the fit is ill-conditioned (condition {condition:.3g} > {limits.max_condition:.3g}): "
                               "turn the device about more axes", fit)
    return fit
