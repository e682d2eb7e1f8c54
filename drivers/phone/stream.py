"""What every phone source shares: events -> merger -> time guard -> sink, counters.

``SampleStream`` owns a ``SensorMerger`` (gyro-driven Samples) and a
``drivers.timestamps.TimeGuard`` (every dt handed on positive and bounded; a reconnect
is rebased, not counted as a jump), counts samples and sink refusals, and measures the
delivered rate.
``real``, ``nanoseconds`` and ``vector3`` check JSON values (a bool is not a number).
"""

from __future__ import annotations

import math
import time

from imutrack.drivers.timestamps import TimeGuard

from ..source import Sink
from .merge import SensorMerger

__all__ = ["SampleStream", "real", "nanoseconds", "vector3"]

_NS_LIMIT = 2**63  # timestamps are signed 64-bit integers on the phones


def real(value) -> float | None:
    """``value`` as a float if it is a JSON number (int or float, not bool), else None."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    try:
        return float(value)
    except OverflowError:  # an int too large for a float
        return None


def nanoseconds(value) -> int | None:
    """A JSON timestamp as integer ns (an integral float is accepted), or None; |ns| < 2**63."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    if isinstance(value, float):
        if not math.isfinite(value) or value != int(value):
            return None
        value = int(value)
    return value if abs(value) < _NS_LIMIT else None


def vector3(values) -> tuple[float, float, float] | None:
    """The first three entries of a JSON list as floats, or None if it is not one (may be NaN)."""
    if not isinstance(values, list) or len(values) < 3:
        return None
    x, y, z = (real(v) for v in values[:3])
    if x is None or y is None or z is None:
        return None
    return (x, y, z)


class SampleStream:
    """Phone events in, safe Samples out to a sink; see the module docstring.

    max_age: s, see SensorMerger. live_window: s without a sample after which ``live`` is False.
    """

    def __init__(self, max_age: float = 0.1, live_window: float = 2.0) -> None:
        self.merger = SensorMerger(max_age)
        self.guard = TimeGuard()
        self.live_window = live_window
        self.samples = 0
        self.drops = 0
        self.rate_hz = 0.0
        self.seen: set[str] = set()
        self._last_sample_at: float | None = None
        self._rate_mark: tuple[float, int] | None = None

    def restart(self) -> None:
        """A new connection or session: the streams start afresh and the time is rebased."""
        self.merger.reset()
        self.guard.rebase_next()

    def event(self, kind: str, t: float, xyz, sink: Sink) -> None:
        """Feed one event (kind "gyr"/"acc"/"mag", t s, xyz floats); deliver the Sample it makes."""
        sample = self.merger.add(kind, t, xyz)
        if sample is None:
            return
        t_safe = self.guard.check(sample.t)
        if t_safe is None:
            return
        if t_safe != sample.t:
            sample = type(sample)(t_safe, sample.gyr, sample.acc, sample.mag)
        self.seen.add("gyr")
        if sample.acc is not None:
            self.seen.add("acc")
        if sample.mag is not None:
            self.seen.add("mag")
        self.samples += 1
        if not sink(sample):
            self.drops += 1
        self._tick(time.monotonic())

    def _tick(self, now: float) -> None:
        self._last_sample_at = now
        if self._rate_mark is None:
            self._rate_mark = (now, self.samples)
        mark_t, mark_n = self._rate_mark
        if now - mark_t >= 1.0:
            self.rate_hz = (self.samples - mark_n) / (now - mark_t)
            self._rate_mark = (now, self.samples)

    def live(self) -> bool:
        """True while samples keep coming (the last one within ``live_window`` seconds)."""
        last = self._last_sample_at
        return last is not None and time.monotonic() - last < self.live_window

    def stats(self) -> dict:
        """Common status fields: samples, drops, rate_hz, merge counters, time guard counters."""
        live = self.live()
        return {
            "samples": self.samples,
            "drops": self.drops,
            "rate_hz": self.rate_hz if live else 0.0,
            "merge": self.merger.stats(),
            "time": self.guard.stats(),
        }

