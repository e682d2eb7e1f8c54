"""What every phone source shares: events -> merger -> time guard -> sink, counters, URL options.

``SampleStream`` owns a ``SensorMerger`` (gyro-driven Samples), a
``drivers.timestamps.TimeGuard`` (every dt handed on positive and bounded; a reconnect
is rebased, not counted as a jump) and a ``drivers.live.SampleFlow`` (samples, sink
refusals, sensors seen, delivered rate, liveness).
``real``, ``nanoseconds`` and ``vector3`` check JSON values (a bool is not a number).
``MAX_AGE`` is the URL option every phone scheme takes (see SensorMerger); ``check_address``
checks the phone's host and port of the sources that connect to it.
"""

from __future__ import annotations

import math
import time

from ..live import SampleFlow
from ..source import Sink
from ..timestamps import TimeGuard
from ..url import Number, Option
from .merge import SensorMerger

__all__ = ["SampleStream", "MAX_AGE", "check_address", "real", "nanoseconds", "vector3"]

#: The ``max_age`` URL option of every phone scheme: s, see SensorMerger.
MAX_AGE = Option("max_age", Number(above=0.0))

_NS_LIMIT = 2**63  # timestamps are signed 64-bit integers on the phones


def check_address(host: str, port: int) -> None:
    """ValueError unless ``host`` is given and ``port`` is an integer in 1..65535."""
    if not isinstance(port, int) or isinstance(port, bool) or not 0 < port < 65536:
        raise ValueError(f"port must be an integer in 1..65535, got {port!r}")
    if not host:
        raise ValueError("host must be given (the phone's address)")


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

    max_age: s, see SensorMerger. live_window: s without a sample after which ``flow.live()`` is False.
    """

    def __init__(self, max_age: float = 0.1, live_window: float = 2.0) -> None:
        self.merger = SensorMerger(max_age)
        self.guard = TimeGuard()
        self.flow = SampleFlow(live_window)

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
        self.flow.deliver(sample, sink)
        self.flow.tick(time.monotonic())

    def stats(self) -> dict:
        """The merge counters and the time guard's fault counts (``merge``, ``time``)."""
        return {"merge": self.merger.stats(), "time": self.guard.stats()}
