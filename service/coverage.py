"""The magnetometer's coverage of the sphere while the service runs, for the live page's point cloud.

``FieldCoverage.add`` takes each reading the estimator steps (uT, as the source delivers it:
calibrated when a calibration is in force; implausible ones skipped, as the estimator skips
them): it is kept when it lies more than ``spacing_uT`` from the last one kept (a still device
adds nothing), in a preallocated ring of ``capacity`` points. ``refresh`` (at most once per
``interval_s``, called by the tracker after an estimator update, never by a request) fits an
ellipsoid to the points and renders the document that ``GET /calibration`` serves: the points,
the coverage of the equal-area direction bins, the residual and field strength of the fit, or
why there is no fit yet. The fit costs tens of milliseconds (up to ~140 ms for 1500 points), so
it runs only while someone reads the document: ``GET /calibration`` calls ``want`` and the
refreshes go on for ``wanted_s`` after the last read (the page reads it every second); a
service nobody asks spends nothing on it, however many devices it tracks.
"""

from __future__ import annotations

import math
import time

import numpy as np

from imutrack.errors import CalibrationError
from imutrack.orientation.calibration import MagFitLimits, fit_magnetometer
from imutrack.orientation.fusion.scalar import MAG_LIMIT

__all__ = ["FieldCoverage"]

_QUICK = MagFitLimits(min_samples=30, min_coverage=0.0, max_condition=math.inf, max_axis_ratio=math.inf)


class FieldCoverage:
    """Magnetometer readings spread over the sphere (bounded) and the last rendered coverage document."""

    def __init__(self, capacity: int = 1500, spacing_uT: float = 2.0, interval_s: float = 1.0,
                 wanted_s: float = 10.0) -> None:
        self.capacity = capacity
        self.spacing2 = spacing_uT * spacing_uT
        self.interval_s = interval_s
        self.wanted_s = wanted_s
        self._wanted_until = -math.inf  # time.monotonic() s: refresh until then
        self._points = np.zeros((capacity, 3))
        self._count = 0  # points kept so far (the ring holds the last ``capacity``)
        self._last = (math.inf, math.inf, math.inf)
        self._refreshed = -math.inf
        self._kept_at_refresh = -1
        self.document: dict = {"points_uT": [], "count": 0, "coverage": None, "residual_rms_uT": None,
                               "field_uT": None, "centre_uT": None, "problem": "no magnetometer readings yet"}

    def add(self, mag) -> None:
        """One reading (x, y, z) uT, or None."""
        if mag is None:
            return
        x, y, z = mag[0], mag[1], mag[2]
        if not (abs(x) < MAG_LIMIT and abs(y) < MAG_LIMIT and abs(z) < MAG_LIMIT):  # NaN, inf, implausible
            return
        lx, ly, lz = self._last
        if (x - lx) ** 2 + (y - ly) ** 2 + (z - lz) ** 2 < self.spacing2:
            return
        self._last = (x, y, z)
        row = self._points[self._count % self.capacity]
        row[0], row[1], row[2] = x, y, z
        self._count += 1

    def want(self) -> None:
        """The document is being read: keep it fresh for the next ``wanted_s`` seconds."""
        self._wanted_until = time.monotonic() + self.wanted_s

    def refresh(self) -> None:
        """Re-render the document if it is wanted, ``interval_s`` has passed and points were added."""
        now = time.monotonic()
        if now > self._wanted_until or now - self._refreshed < self.interval_s or self._count == self._kept_at_refresh:
            return
        self._refreshed = now
        self._kept_at_refresh = self._count
        points = self._points[: min(self._count, self.capacity)].copy()
        document: dict = {"points_uT": np.round(points, 2).tolist(), "count": len(points), "coverage": None,
                          "residual_rms_uT": None, "field_uT": None, "centre_uT": None, "problem": None}
        try:
            fit = fit_magnetometer(points, limits=_QUICK)
        except (CalibrationError, np.linalg.LinAlgError) as exc:  # no fit yet: say why
            document["problem"] = str(exc)
        else:
            document.update(coverage=fit.coverage, residual_rms_uT=fit.residual_rms_uT, field_uT=fit.field_uT,
                            centre_uT=list(fit.offset_uT))
        self.document = document
