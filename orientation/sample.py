"""The Sample type: one IMU measurement, and SampleBatch: many, as arrays.

Units and frames, fixed at the boundary (drivers convert; nothing downstream does):

* ``t``: seconds on the source's own clock (monotonic within one stream; the
  origin is arbitrary, only differences are used).
* ``gyr``: angular rate of the sensor in the sensor frame, rad/s.
* ``acc``: specific force in the sensor frame, m/s^2: gravity reads *up*, so a
  sensor lying flat and still reads about (0, 0, +9.81).
* ``mag``: magnetic flux density in the sensor frame, uT.

A missing accelerometer or magnetometer reading is ``None`` in a Sample and a row
of NaN in a SampleBatch.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

__all__ = ["Vec3", "Sample", "SampleBatch"]


class Vec3(NamedTuple):
    """A 3-vector in the sensor frame (x, y, z)."""

    x: float
    y: float
    z: float


@dataclass(frozen=True, slots=True)
class Sample:
    """One measurement: time (s), gyro (rad/s), optional accelerometer (m/s^2) and magnetometer (uT)."""

    t: float
    gyr: Vec3
    acc: Vec3 | None = None
    mag: Vec3 | None = None


def _optional_rows(v: Vec3 | None) -> tuple[float, float, float]:
    return (np.nan, np.nan, np.nan) if v is None else v


@dataclass(frozen=True)
class SampleBatch:
    """N samples as arrays: t (N,) s, gyr (N, 3) rad/s, acc (N, 3) m/s^2, mag (N, 3) uT.

    ``acc`` / ``mag`` are None when the source has no such sensor at all; a NaN row
    marks a sample without that reading. Arrays are float64 and C-contiguous.
    """

    t: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray | None = None
    mag: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.t)
        for name in ("t", "gyr", "acc", "mag"):
            a = getattr(self, name)
            if a is None:
                continue
            a = np.ascontiguousarray(a, dtype=np.float64)
            expected = (n,) if name == "t" else (n, 3)
            if a.shape != expected:
                raise ValueError(f"SampleBatch.{name} has shape {a.shape}, expected {expected}")
            object.__setattr__(self, name, a)

    def __len__(self) -> int:
        return len(self.t)

    @classmethod
    def from_samples(cls, samples: Iterable[Sample]) -> SampleBatch:
        samples = list(samples)
        t = np.array([s.t for s in samples], dtype=np.float64)
        gyr = np.array([s.gyr for s in samples], dtype=np.float64).reshape(-1, 3)
        has_acc = any(s.acc is not None for s in samples)
        has_mag = any(s.mag is not None for s in samples)
        acc = np.array([_optional_rows(s.acc) for s in samples]).reshape(-1, 3) if has_acc else None
        mag = np.array([_optional_rows(s.mag) for s in samples]).reshape(-1, 3) if has_mag else None
        return cls(t, gyr, acc, mag)

    def samples(self) -> Iterator[Sample]:
        """The rows as Samples (NaN rows of acc/mag become None)."""
        acc = self.acc.tolist() if self.acc is not None else None
        mag = self.mag.tolist() if self.mag is not None else None
        for k, (t, g) in enumerate(zip(self.t.tolist(), self.gyr.tolist())):
            a = acc[k] if acc is not None and acc[k][0] == acc[k][0] else None
            m = mag[k] if mag is not None and mag[k][0] == mag[k][0] else None
            yield Sample(t, Vec3(*g), None if a is None else Vec3(*a), None if m is None else Vec3(*m))

    def slice(self, start: int, stop: int) -> SampleBatch:
        """Rows start:stop as a new batch (views, no copy)."""
        cut = slice(start, stop)
        return SampleBatch(
            self.t[cut],
            self.gyr[cut],
            None if self.acc is None else self.acc[cut],
            None if self.mag is None else self.mag[cut],
        )
