"""BROAD benchmark: imutrack's fusion against peers on the recorded trials.

Usage (from the repository root):
    python bench/broad.py [--data DIR] [--quick] [--set name=value ...] [--only imutrack]

For each trial in DIR/*.hdf5 (default: ../shared/broad next to the repository):
rate = attribute sampling_rate, t = k / rate, reference opt_quat (NaN where missing),
scored on the ``movement`` samples with orientation.metrics (RMS of the total error,
deg; inclination RMS for 6D estimators). One parameter set for all trials.

Methods: imutrack marg online / offline, imutrack imu online (inclination), vqf 9D
online (VQF(Ts).updateBatch), vqf offline (offlineVQF), vqf 6D (inclination),
Madgwick (ahrs, gain 0.12, MARG; its earth frame is North-West-Up, turned to ENU by
+90 deg about z), gyro only (integration from the first valid reference).

Data: BROAD (D. Laidig, M. Caruso, A. Cereatti, T. Seel, Data 6(7), 2021), CC BY 4.0.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
import time
from pathlib import Path

import numpy as np

from imutrack.drivers.logs import open_log
from imutrack.orientation import integrate_gyro
from imutrack.orientation import quaternion as quat
from imutrack.orientation.fusion import FusionParams, fuse
from imutrack.orientation.metrics import error_angles, rmse_deg
from imutrack.orientation.sample import SampleBatch

REPO = Path(__file__).resolve().parent.parent

NWU_TO_ENU = quat.from_axis_angle([0.0, 0.0, 1.0], np.pi / 2)


@dataclasses.dataclass
class Trial:
    name: str
    rate: float
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    ref: np.ndarray
    movement: np.ndarray

    @property
    def t(self) -> np.ndarray:
        return np.arange(len(self.gyr)) / self.rate


def load_trials(data: Path) -> list[Trial]:
    """Every BROAD trial in ``data``, read by imutrack's own BROAD reader."""
    trials = []
    for path in sorted(data.glob("*.hdf5")):
        recording = open_log(path)
        batch = recording.batch
        trials.append(Trial(path.stem, float(recording.metadata["rate_hz"]), batch.gyr, batch.acc, batch.mag,
                            recording.reference, recording.reference_valid))
    return trials


def imutrack(params, mode, offline):
    def run(tr: Trial):
        batch = SampleBatch(tr.t, tr.gyr, tr.acc, tr.mag if mode == "marg" else None)
        return fuse(batch, params, mode=mode, offline=offline).q
    return run


def vqf_online(key):
    def run(tr: Trial):
        from vqf import VQF
        out = VQF(1.0 / tr.rate).updateBatch(tr.gyr, tr.acc, tr.mag if key == "quat9D" else None)
        return out[key]
    return run


def vqf_offline(tr: Trial):
    from vqf import offlineVQF
    return offlineVQF(tr.gyr, tr.acc, tr.mag, 1.0 / tr.rate)["quat9D"]


def madgwick(tr: Trial):
    from ahrs.filters import Madgwick
    q = Madgwick(gyr=tr.gyr, acc=tr.acc, mag=tr.mag, frequency=tr.rate, gain=0.12).Q
    return quat.multiply(NWU_TO_ENU, q)


def gyro_only(tr: Trial):
    first = int(np.flatnonzero(np.all(np.isfinite(tr.ref), axis=1))[0])
    q = np.full((len(tr.gyr), 4), np.nan)
    # integrate_gyro row k is the orientation after sample k; the reference is taken at
    # sample `first`, so the rate of sample `first` must not be applied again.
    q[first] = tr.ref[first]
    q[first + 1:] = integrate_gyro(tr.gyr[first + 1:], 1.0 / tr.rate, tr.ref[first])
    return q


def score(q, tr: Trial, metric: str) -> float:
    angles = error_angles(q, tr.ref)
    return rmse_deg(angles.inclination if metric == "inclination" else angles.total, tr.movement)


def parse_overrides(items) -> FusionParams:
    base = FusionParams()
    kwargs = {}
    for item in items:
        name, _, value = item.partition("=")
        current = getattr(base, name)
        kwargs[name] = (value.lower() in ("1", "true", "yes")) if isinstance(current, bool) else float(value)
    return dataclasses.replace(base, **kwargs)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--data", type=Path, default=REPO.parent / "shared" / "broad")
    ap.add_argument("--quick", action="store_true", help="skip the slow peers (Madgwick)")
    ap.add_argument("--only", choices=("imutrack", "all"), default="all")
    ap.add_argument("--set", nargs="*", default=[], metavar="NAME=VALUE", help="FusionParams overrides")
    args = ap.parse_args(argv)
    trials = load_trials(args.data)
    if not trials:
        print(f"no trials in {args.data}", file=sys.stderr)
        return 1
    params = parse_overrides(args.set)
    methods = [
        ("imutrack marg", imutrack(params, "marg", False), "total"),
        ("imutrack marg offline", imutrack(params, "marg", True), "total"),
        ("imutrack imu (incl)", imutrack(params, "imu", False), "inclination"),
    ]
    if args.only == "all":
        methods += [
            ("vqf 9D", vqf_online("quat9D"), "total"),
            ("vqf offline", vqf_offline, "total"),
            ("vqf 6D (incl)", vqf_online("quat6D"), "inclination"),
            ("gyro only", gyro_only, "total"),
        ]
        if not args.quick:
            methods.append(("madgwick 0.12", madgwick, "total"))
    if params != FusionParams():
        print("params:", {k: v for k, v in dataclasses.asdict(params).items()
                          if v != getattr(FusionParams(), k)})
    fuse(SampleBatch(trials[0].t[:10], trials[0].gyr[:10], trials[0].acc[:10], trials[0].mag[:10]))  # compile
    names = [tr.name[:24] for tr in trials]
    print(f"{'method':24s} " + " ".join(f"{n[:6]:>6s}" for n in names) + "   mean   Msamples/s")
    for label, run, metric in methods:
        scores, elapsed, n = [], 0.0, 0
        for tr in trials:
            t0 = time.perf_counter()
            q = run(tr)
            elapsed += time.perf_counter() - t0
            n += len(tr.gyr)
            scores.append(score(q, tr, metric))
        print(f"{label:24s} " + " ".join(f"{s:6.2f}" for s in scores)
              + f" {np.mean(scores):6.3f}   {n / elapsed / 1e6:7.3f}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
