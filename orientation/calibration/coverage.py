"""Coverage of the sphere of directions: equal-area bins, and the fraction of them visited.

A magnetometer fit is only as good as the directions it has seen: readings from one
hemisphere, or from turns about one axis, leave the ellipsoid's other half to guesswork.
The sphere is cut into ``bands`` zones of equal height in z (Archimedes: equal height is
equal area) and each zone into ``sectors`` equal longitudes, so every bin has the area
4 pi / (bands * sectors) sr; a direction u = (x, y, z) (unit, any frame) falls in

    band = floor((z + 1) / 2 * bands),  sector = floor((atan2(y, x) + pi) / (2 pi) * sectors).

The default 12 x 24 = 288 bins are 0.044 sr each, about 12 x 12 deg.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["SphereBins", "DEFAULT_BINS"]


@dataclass(frozen=True)
class SphereBins:
    """Equal-area bins of the unit sphere: ``bands`` zones in z times ``sectors`` in longitude."""

    bands: int = 12
    sectors: int = 24

    @property
    def count(self) -> int:
        return self.bands * self.sectors

    def index(self, directions: np.ndarray) -> np.ndarray:
        """Bin index (N,) int of each row of ``directions`` (N, 3); rows need not be unit
        (they are normalised); a zero or non-finite row gets -1."""
        d = np.asarray(directions, dtype=np.float64).reshape(-1, 3)
        norm = np.linalg.norm(d, axis=1)
        ok = np.isfinite(norm) & (norm > 0.0)
        z = np.where(ok, d[:, 2] / np.where(ok, norm, 1.0), 0.0)
        band = np.clip(np.floor((z + 1.0) * 0.5 * self.bands), 0, self.bands - 1).astype(np.int64)
        lon = np.where(ok, np.arctan2(d[:, 1], d[:, 0]), 0.0)
        sector = np.clip(np.floor((lon + math.pi) / (2.0 * math.pi) * self.sectors), 0, self.sectors - 1)
        return np.where(ok, band * self.sectors + sector.astype(np.int64), -1)

    def index_one(self, x: float, y: float, z: float) -> int:
        """The bin of one direction (plain floats, for a per-sample path); -1 for a zero vector."""
        n = math.sqrt(x * x + y * y + z * z)
        if not n > 0.0 or n == math.inf:
            return -1
        band = min(self.bands - 1, max(0, int((z / n + 1.0) * 0.5 * self.bands)))
        sector = min(self.sectors - 1, max(0, int((math.atan2(y, x) + math.pi) / (2.0 * math.pi) * self.sectors)))
        return band * self.sectors + sector

    def visited(self, directions: np.ndarray, min_hits: int = 2) -> np.ndarray:
        """(count,) bool: bins holding at least ``min_hits`` of the directions (one stray
        reading does not make a bin covered)."""
        idx = self.index(directions)
        hits = np.bincount(idx[idx >= 0], minlength=self.count)
        return hits >= min_hits

    def coverage(self, directions: np.ndarray, min_hits: int = 2) -> float:
        """The fraction of bins visited by ``directions`` (0..1)."""
        return float(self.visited(directions, min_hits).mean())

    def centres(self) -> np.ndarray:
        """(count, 3) unit vectors at the centre of each bin (index order)."""
        band = (np.arange(self.bands) + 0.5) / self.bands * 2.0 - 1.0
        lon = (np.arange(self.sectors) + 0.5) / self.sectors * 2.0 * math.pi - math.pi
        z = np.repeat(band, self.sectors)
        phi = np.tile(lon, self.bands)
        r = np.sqrt(1.0 - z * z)
        return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


#: The bins every coverage figure of imutrack is given in (288 bins of 0.044 sr).
DEFAULT_BINS = SphereBins()
