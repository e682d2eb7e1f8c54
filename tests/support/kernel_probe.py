"""Run as a script (by test_kernel_cache.py): compute with the compiled kernels of a package copy, print JSON.

    python kernel_probe.py PACKAGE [--integrate-only]

PACKAGE: the module name of the orientation package to import (``imutrack.orientation``, or
``orientation`` for a copy imported under another name). Prints one JSON object: the file
the package was imported from, the results of integrate_gyro (fixed and variable step), of a
plain-Python GyroIntegrator over the same rates (the oracle of the source as it is now), of
fuse() unless --integrate-only, and the numba cache statistics of every kernel called
(hits: loaded from disk, misses: compiled; empty under IMUTRACK_NO_NUMBA=1).
"""

from __future__ import annotations

import importlib
import json
import sys

import numpy as np


def main(package: str, integrate_only: bool) -> None:
    orientation = importlib.import_module(package)
    integrate = importlib.import_module(package + ".integrate")
    rng = np.random.default_rng(8)
    n, dt = 300, 0.01
    gyr = rng.normal(0.0, 2.0, (n, 3))
    steps = np.full(n, dt)
    streamed = orientation.GyroIntegrator()
    q_streamed = []
    for g in gyr:
        streamed.update(g, dt)
        q_streamed.append(streamed.q)
    out = {
        "package_file": orientation.__file__,
        "integrate_fixed": integrate.integrate_gyro(gyr, dt).tolist(),
        "integrate_steps": integrate.integrate_gyro(gyr, steps).tolist(),
        "streamed": q_streamed,
    }
    kernels = [integrate._integrate_fixed_rate_compiled, integrate._integrate_compiled]
    if not integrate_only:
        fusion = importlib.import_module(package + ".fusion")
        kernel = importlib.import_module(package + ".fusion.kernel")
        sample = importlib.import_module(package + ".sample")
        acc = np.tile([0.0, 0.0, 9.81], (n, 1)) + rng.normal(0.0, 0.2, (n, 3))
        mag = np.tile([0.0, 20.0, -40.0], (n, 1)) + rng.normal(0.0, 0.5, (n, 3))
        result = fusion.fuse(sample.SampleBatch(t=np.arange(n) * dt, gyr=gyr, acc=acc, mag=mag))
        out["fuse"] = result.q.tolist()
        kernels.append(kernel._run_compiled)
    stats = [k.stats for k in kernels if k is not None]
    out["hits"] = sum(sum(s.cache_hits.values()) for s in stats)
    out["misses"] = sum(sum(s.cache_misses.values()) for s in stats)
    out["cache_paths"] = [s.cache_path for s in stats]
    json.dump(out, sys.stdout)


if __name__ == "__main__":
    main(sys.argv[1], "--integrate-only" in sys.argv[2:])
