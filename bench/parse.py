"""Parse rate of every protocol, samples/s: encode N samples, feed them in ~4 KB chunks.

Rates are samples per second of this process's CPU time (best of 5), so that other
load on a shared machine does not distort them.

    python bench/parse.py [N]      (with the package installed: pip install -e ".[bench]")

Samples carry gyro, acc and mag, and a quaternion is given to the encoders (so
WitMotion sends its usual 0x51..0x54 frames plus 0x59, VectorNav sends $VNYMR).
"""

from __future__ import annotations

import math
import sys
import time

from imutrack.drivers.protocols import PROTOCOLS, encoder, make_parser
from imutrack.orientation.sample import Sample, Vec3

CHUNK = 4096
OPTIONS = {
    "witmotion": {"mag_scale": 0.1},
    "xsens": {"mag_scale": 50.0},
    "ximu3": {"mag_scale": 1.0},
    "text": {"columns": "t,ax,ay,az,gx,gy,gz,mx,my,mz"},
}


def samples(n: int):
    """n samples at 100 Hz of a smooth motion, and their orientations (w, x, y, z)."""
    for k in range(n):
        t = 0.01 * k
        s = Sample(t, Vec3(0.3 * math.sin(t), -0.2 * math.cos(1.3 * t), 0.1),
                   Vec3(0.5 * math.sin(t), 0.2, 9.7), Vec3(20.0 + math.cos(t), -5.0, -40.0))
        yield s, (math.cos(0.05 * t), math.sin(0.05 * t), 0.0, 0.0)


def rate(name: str, n: int, repeats: int = 5) -> tuple[float, int, int]:
    """(samples/s best of ``repeats``, samples decoded, bytes) for protocol ``name``."""
    enc = encoder(name)
    enc_options = {k: v for k, v in OPTIONS.get(name, {}).items() if k != "columns" or name == "text"}
    data = b"".join(enc(s, q, **enc_options) for s, q in samples(n))
    chunks = [data[i:i + CHUNK] for i in range(0, len(data), CHUNK)]
    best = 0.0
    decoded = 0
    for _ in range(repeats):
        parser = make_parser(name, **OPTIONS.get(name, {}))
        start = time.process_time()
        decoded = 0
        for chunk in chunks:
            decoded += len(parser.feed(chunk, 0.0))
        elapsed = time.process_time() - start
        best = max(best, decoded / elapsed)
    return best, decoded, len(data)


def main() -> None:
    n = int(sys.argv[1]) if len(sys.argv) > 1 else 50000
    print(f"{'protocol':<10} {'samples/s':>12} {'MB/s':>7} {'decoded':>8}")
    for name in PROTOCOLS:
        if name == "auto":
            continue
        r, decoded, size = rate(name, n)
        print(f"{name:<10} {r:>12,.0f} {r * size / decoded / 1e6:>7.1f} {decoded:>8}")


if __name__ == "__main__":
    main()
