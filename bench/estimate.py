"""Throughput of `imutrack estimate` on a 10^6-sample log, file reading included.

    python bench/estimate.py [--n 1000000] [--keep DIR]

Writes a simulated marg log of --n samples (imutrack CSV, 200 Hz, with ground
truth), then runs the command `imutrack estimate LOG -o OUT.csv` in this process
and reports samples/s for the whole command and for its phases (reading the log,
the fusion filter, writing the result). Best of 3 runs.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

from imutrack.drivers.logs import CsvLogWriter, open_log
from imutrack.orientation.fusion import fuse
from imutrack.service.cli import main as imutrack
from imutrack.simulator.imu import SimulatedImu
from imutrack.simulator.profiles import make_profile


def timed(run, repeat=3):
    best, result = float("inf"), None
    for _ in range(repeat):
        start = time.perf_counter()
        result = run()
        best = min(best, time.perf_counter() - start)
    return best, result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=10**6)
    parser.add_argument("--keep", metavar="DIR", help="write the files here (default: a temporary folder)")
    args = parser.parse_args()

    folder = Path(args.keep or tempfile.mkdtemp(prefix="imutrack-bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    log, out = folder / f"sim-{args.n}.csv", folder / "estimate.csv"
    if not log.exists():
        batch, truth = SimulatedImu(make_profile("random"), rate_hz=200.0).next_batch(args.n)
        metadata = {"device": "imutrack simulator", "rate_hz": 200}
        with CsvLogWriter(log, ("gyr", "acc", "mag"), metadata, reference=True) as writer:
            writer.write_batch(batch, truth.q)
    size_mb = log.stat().st_size / 1e6

    fuse(open_log(log).batch.slice(0, 1000))  # numba kernels compiled or loaded before timing
    total, _ = timed(lambda: imutrack(["estimate", str(log), "-o", str(out)]))
    read, recording = timed(lambda: open_log(log))
    estimate, _ = timed(lambda: fuse(recording.batch))
    n = len(recording)
    print(f"imutrack estimate, {n} samples ({size_mb:.0f} MB imutrack CSV, marg), best of 3")
    print(f"{'phase':28s} {'seconds':>8s} {'samples/s':>12s}")
    for name, seconds in (("whole command", total), ("  read the log", read), ("  fusion filter (online)", estimate)):
        print(f"{name:28s} {seconds:8.3f} {n / seconds:12,.0f}")
    print(f"{'  write the CSV (the rest)':28s} {total - read - estimate:8.3f} {n / (total - read - estimate):12,.0f}")


if __name__ == "__main__":
    main()
