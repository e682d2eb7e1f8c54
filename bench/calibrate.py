"""Magnetometer calibration bench: imutrack's ellipsoid fit beside peer methods, on the same data, in one run.

Usage (from the repository root):
    python bench/calibrate.py [--cases 12] [--seed 0]

Data: simulated 60 s logs at 200 Hz with the simulator's realistic noise (0.4 uT per axis),
motion profiles ``random`` and ``bursts`` in turn, swept over hard-iron offsets up to twice
the earth field (50 uT) in random directions and symmetric soft-iron matrices of axis
ratio 1 to 1.3 in random frames. Error figures: |offset - truth| (uT), and the soft iron's
relative Frobenius error after both it and the truth S^-1 are normalised to det = 1 (the
scale is the field strength, which no fit can know without a reference).

Methods, each on the very same readings:
* imutrack: fit_magnetometer (Li & Griffiths algebraic fit, then the geometric refinement);
* Li & Griffiths alone (the published algebraic fit, imutrack's first step);
* radial LS (scipy): least_squares on |P (m - o)| - 1 from the centroid, the common
  "map onto a sphere" formulation (scipy's trust-region solver, its own Jacobian);
* magcal (PyPI ``magcal`` 1.0.1, MagnetometerCalibrator.ellipsoid_fit), when installed: its
  centre is the mean of the readings and its quadric has no linear terms.
Time per fit is printed too (12,000 readings).
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import time

import numpy as np
from scipy.optimize import least_squares

from imutrack.orientation import quaternion as quat
from imutrack.orientation.calibration import fit_magnetometer, li_griffiths
from imutrack.orientation.calibration.ellipsoid import sym_sqrt
from imutrack.simulator.imu import ImuSpec, SimulatedImu
from imutrack.simulator.profiles import make_profile


def case(k: int, n: int, rng) -> tuple[np.ndarray, np.ndarray, np.ndarray, str]:
    """(readings (N, 3), true offset, true soft iron S) of case k."""
    offset = 100.0 * (k + 1) / n
    ratio = 1.0 + 0.3 * (k + 1) / n
    d = rng.standard_normal(3)
    hard = offset * d / np.linalg.norm(d)
    r = quat.to_matrix(quat.normalize(rng.standard_normal(4)))
    soft = r @ np.diag([ratio, 1.0, 1.0 / math.sqrt(ratio)]) @ r.T
    profile = ("random", "bursts")[k % 2]
    spec = dataclasses.replace(ImuSpec(), mag_hard_iron_uT=tuple(hard), mag_soft_iron=tuple(soft.ravel()))
    batch, _ = SimulatedImu(make_profile(profile, seed=k), 200.0, spec, seed=k).generate(60.0)
    return batch.mag, hard, soft, profile


def ours(m):
    fit = fit_magnetometer(m)
    return np.array(fit.offset_uT), fit.matrix


def lg_only(m):
    offset, q = li_griffiths(m)
    return offset, sym_sqrt(q)


def radial_scipy(m):
    def residual(x):
        p = np.array([[x[3], x[4], x[5]], [x[4], x[6], x[7]], [x[5], x[7], x[8]]])
        return np.linalg.norm((m - x[:3]) @ p, axis=1) - 1.0

    scale = 1.0 / np.mean(np.linalg.norm(m - m.mean(axis=0), axis=1))
    x = least_squares(residual, np.r_[m.mean(axis=0), scale, 0, 0, scale, 0, scale]).x
    return x[:3], np.array([[x[3], x[4], x[5]], [x[4], x[6], x[7]], [x[5], x[7], x[8]]])


def magcal_peer(m):
    from magcal.core import MagnetometerCalibrator

    out = MagnetometerCalibrator(port=None).ellipsoid_fit(m)
    return np.asarray(out["center"]), np.asarray(out["transform_matrix"])


def errors(offset, w, hard, soft):
    target = np.linalg.inv(soft)
    target /= np.cbrt(np.linalg.det(target))
    w = 0.5 * (w + w.T)
    det = np.linalg.det(w)
    shape = w / np.cbrt(det) if det > 0 else np.full((3, 3), np.nan)
    return float(np.linalg.norm(offset - hard)), float(np.linalg.norm(shape - target) / np.linalg.norm(target))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--cases", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    methods = [("imutrack", ours), ("Li & Griffiths alone", lg_only), ("radial LS (scipy)", radial_scipy)]
    try:
        import magcal  # noqa: F401

        methods.append(("magcal 1.0.1 ellipsoid_fit", magcal_peer))
    except ImportError:
        print("(magcal not installed: pip install magcal to add it)")
    rng = np.random.default_rng(args.seed)
    results = {name: [] for name, _ in methods}
    times = {name: 0.0 for name, _ in methods}
    print(f"{'case':>4} {'profile':8} {'|o| uT':>7} {'axes':>5}  " + "  ".join(f"{n[:22]:>22}" for n, _ in methods))
    for k in range(args.cases):
        m, hard, soft, profile = case(k, args.cases, rng)
        cells = []
        for name, method in methods:
            t0 = time.perf_counter()
            try:
                offset, w = method(m)
                e = errors(offset, w, hard, soft)
            except Exception as exc:  # a peer that fails on a case is reported, not fatal
                e = (math.nan, math.nan)
                print(f"  {name}: {type(exc).__name__}: {exc}", file=sys.stderr)
            times[name] += time.perf_counter() - t0
            results[name].append(e)
            cells.append(f"{e[0]:8.3f} uT {100 * e[1]:7.3f}%")
        ratio = np.linalg.eigvalsh(soft)
        print(f"{k:>4} {profile:8} {np.linalg.norm(hard):7.1f} {ratio[-1] / ratio[0]:5.2f}  " + "  ".join(cells))
    print("\nworst over the sweep (hard iron uT, soft iron %), mean ms per fit:")
    for name, _ in methods:
        arr = np.array(results[name])
        print(f"  {name:28s} {np.nanmax(arr[:, 0]):9.3f} uT {100 * np.nanmax(arr[:, 1]):8.3f}%   "
              f"{1e3 * times[name] / args.cases:7.1f} ms")
    print("targets: hard iron within 0.5 uT, soft iron within 1%")
    return 0


if __name__ == "__main__":
    sys.exit(main())
