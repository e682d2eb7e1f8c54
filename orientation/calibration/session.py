"""A calibration session: every sensor's fit from one stretch of samples, and a bounded collector.

``calibrate(batch)`` runs the three fits on a SampleBatch (a log, or what a live session has
collected): the magnetometer ellipsoid (ellipsoid.py) on every reading, the gyro bias and the
accelerometer poses (static.py) on the rest periods. A fit that the data cannot support is
not made: ``CalibrationReport.refused`` says why, per sensor, and the calibration has no part
for it.

``Collector`` holds the samples of a live session in preallocated arrays (no allocation per
sample); when full it keeps every other sample, so memory stays bounded however long the
session runs.
"""

from __future__ import annotations

import math
import threading
from dataclasses import dataclass, field
from datetime import datetime, timezone

import numpy as np

from imutrack.errors import CalibrationError
from imutrack.orientation.sample import Sample, SampleBatch

from .ellipsoid import MagFitLimits, fit_magnetometer
from .model import Calibration, MagCalibration
from .static import GRAVITY, RestLimits, fit_accelerometer, gyro_bias, rest_mask

__all__ = ["CalibrationReport", "Collector", "calibrate", "utc_now"]


def utc_now() -> str:
    """Now as ISO-8601 UTC to the second, the calibration file's ``date``."""
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


@dataclass
class CalibrationReport:
    """``calibration``: the fits made; ``refused``: sensor -> why its fit was not made;
    ``partial_mag``: a refused magnetometer fit, where one was computed (for a live display);
    ``rest``: (N,) bool, the samples taken as rest."""

    calibration: Calibration
    refused: dict[str, str] = field(default_factory=dict)
    partial_mag: MagCalibration | None = None
    rest: np.ndarray | None = None


def calibrate(batch: SampleBatch, *, device: str = "", sensors=("gyr", "acc", "mag"), field_uT: float | None = None,
              gravity: float = GRAVITY, mag_limits: MagFitLimits | None = None,
              rest_limits: RestLimits | None = None, temperature_degC: float | None = None,
              date: str | None = None) -> CalibrationReport:
    """Calibrate the ``sensors`` (of "gyr", "acc", "mag") that ``batch`` can support.

    field_uT: the local field strength for the magnetometer (None: det W = 1); gravity (m/s^2)
    for the accelerometer; temperature_degC: the device's temperature, where it is known."""
    sensors = set(sensors)
    mag_limits = mag_limits or MagFitLimits()
    rest_limits = rest_limits or RestLimits()
    refused: dict[str, str] = {}
    notes: list[str] = []
    mag = gyro = acc = None
    partial = None
    if "mag" in sensors:
        if batch.mag is None or not np.isfinite(batch.mag).all(axis=1).any():
            refused["mag"] = "the source has no magnetometer readings"
        else:
            try:
                mag = fit_magnetometer(batch.mag, field_uT, mag_limits)
            except CalibrationError as exc:
                refused["mag"] = str(exc)
                partial = exc.partial if isinstance(exc.partial, MagCalibration) else None
    rest = rest_mask(batch.t, batch.gyr, batch.acc, rest_limits)
    period = float(np.median(np.diff(batch.t))) if len(batch) > 1 else math.nan
    if "gyr" in sensors:
        try:
            gyro = gyro_bias(batch.gyr, rest, period, temperature_degC)
            if temperature_degC is None:
                notes.append("gyro: the source reports no temperature; the bias holds near the temperature it was "
                             "taken at")
        except CalibrationError as exc:
            refused["gyr"] = str(exc)
    if "acc" in sensors:
        if batch.acc is None:
            refused["acc"] = "the source has no accelerometer readings"
        else:
            try:
                acc = fit_accelerometer(batch.acc, rest, gravity, rest_limits)
            except CalibrationError as exc:
                refused["acc"] = str(exc)
    notes += [f"{name}: not calibrated: {why}" for name, why in refused.items()]
    calibration = Calibration(device=device, date=date or utc_now(), mag=mag, gyro=gyro, acc=acc, notes=tuple(notes))
    return CalibrationReport(calibration, refused, partial, rest)


class Collector:
    """The samples of a live session, bounded: ``add`` from the reader thread, ``batch`` from any.

    capacity: samples held; when full, every other one is dropped (the session's span is
    kept at half the density), so ``stride`` grows by 2."""

    def __init__(self, capacity: int = 60_000) -> None:
        self.capacity = int(capacity)
        self._t = np.empty(self.capacity)
        self._data = np.full((self.capacity, 9), np.nan)
        self._n = 0
        self._skip = 0
        self.stride = 1
        self.received = 0
        self._lock = threading.Lock()

    def add(self, sample: Sample) -> bool:
        """Keep ``sample`` (every ``stride``-th one); always True (a sink that never refuses)."""
        with self._lock:
            self.received += 1
            self._skip += 1
            if self._skip < self.stride:
                return True
            self._skip = 0
            if self._n == self.capacity:
                half = self.capacity // 2
                self._t[:half] = self._t[0:self.capacity:2][:half]
                self._data[:half] = self._data[0:self.capacity:2][:half]
                self._data[half:] = np.nan
                self._n = half
                self.stride *= 2
            k = self._n
            self._t[k] = sample.t
            row = self._data[k]
            row[0:3] = sample.gyr
            if sample.acc is not None:
                row[3:6] = sample.acc
            if sample.mag is not None:
                row[6:9] = sample.mag
            self._n = k + 1
        return True

    def __len__(self) -> int:
        return self._n

    def batch(self) -> SampleBatch:
        """A copy of what is held, as a SampleBatch (acc / mag None when never seen)."""
        with self._lock:
            n = self._n
            t = self._t[:n].copy()
            data = self._data[:n].copy()
        acc = data[:, 3:6] if np.isfinite(data[:, 3]).any() else None
        mag = data[:, 6:9] if np.isfinite(data[:, 6]).any() else None
        return SampleBatch(t, data[:, 0:3], acc, mag)
