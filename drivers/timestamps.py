"""Sample timestamps on the driver side: device counters, host arrival times, and a guard.

Three small pieces, used in this order by a serial source:

``CounterUnwrapper``
    A device clock that is a counter modulo M (Xsens SampleTimeFine: u32 of 10 kHz
    ticks; Arduino ``micros()``: u32 of microseconds) becomes a monotonic count: a step
    backwards by more than M/2 is taken as one wrap and M is added to the offset.
    Smaller backward steps are left alone (they are real: a device reset, a repeat)
    for the guard to see.

``HostClock``
    For protocols without a device clock: sample times from host arrival times.
    A USB serial adapter delivers bytes in batches (FTDI: every 16 ms by default), so
    several samples share one arrival time and the arrival of each is late by a
    varying latency d >= 0. Model: sample k of the stream was taken at

        t_k = a + T k,

    with period T and origin a. Each chunk j gives one constraint point
    (k_j = index of the last sample it completed, h_j = its arrival time); since a
    sample cannot arrive before it was taken, h_j >= a + T k_j. Over a sliding window
    of the last ``window`` chunks, T is the least-squares slope of h on k (the
    latencies average out; a sliding window follows a slow drift of the device's
    oscillator), and a is put at the lower envelope,

        a = min_j (h_j - T k_j),

    the latest origin compatible with every constraint (the least-latency chunk
    defines it, so the estimate is not biased late by the mean latency). Samples of
    a chunk are then spaced T apart: batching jitter is gone, while the times still
    follow the host clock over the window. With fewer than two chunks (or all chunks
    with the same k) T is the nominal period, else ``DEFAULT_PERIOD``. Outputs are
    forced strictly increasing (at least T/4 apart) so a refit never steps back.

``TimeGuard``
    Last line before the integrator, for either kind of time: classifies each time
    against the previous one with ``orientation.timebase.classify_step`` (the one
    vocabulary of timestamp faults) and repairs what a stream does wrong, so that every
    dt handed on is positive and bounded:

    * ``invalid`` (not finite) and ``repeat`` (t equal to the previous one): dropped;
    * ``backward`` (t smaller) and ``jump`` (a step of more than ``max_dt`` either way,
      e.g. a reconnect or a device reset): the stream is rebased;
    * ``gap`` (dt > ``gap_factor`` x the typical period, a lost sample or more): passed
      on (the time really elapsed).

    Each is counted by its kind (``stats()``). Rebasing shifts all later times by a
    constant so that the offending sample lands one typical period after the previous
    one: the integrator sees an ordinary step. The typical period is an exponential
    moving average of the accepted dt that are not gaps, seeded with the nominal period
    when the rate is known; three gaps in a row restart it from the current step.
"""

from __future__ import annotations

import math
from collections import deque

from imutrack.orientation.timebase import Step, classify_step, fault_counts

__all__ = ["CounterUnwrapper", "HostClock", "TimeGuard", "DEFAULT_PERIOD"]

#: Period (s) assumed for a stream whose rate is neither given nor measured yet.
DEFAULT_PERIOD = 0.01

_INF = math.inf
_OK, _INVALID, _REPEAT, _BACKWARD, _GAP, _JUMP = Step  # plain globals for the per-sample path


class CounterUnwrapper:
    """Unwraps a counter modulo ``modulus`` into a monotonic count (same units)."""

    __slots__ = ("modulus", "_offset", "_last")

    def __init__(self, modulus: float) -> None:
        if not modulus > 0:
            raise ValueError(f"counter modulus must be positive, got {modulus!r}")
        self.modulus = modulus
        self.reset()

    def reset(self) -> None:
        """Start a new stream: the next value is taken as is."""
        self._offset: float = 0
        self._last: float | None = None

    def unwrap(self, raw: float) -> float:
        """The monotonic value of counter reading ``raw`` (0 <= raw < modulus expected)."""
        last = self._last
        if last is not None and raw - last < -0.5 * self.modulus:
            self._offset += self.modulus
        self._last = raw
        return raw + self._offset


class HostClock:
    """Sample times (s) from chunk arrival times; see the module docstring for the model."""

    def __init__(self, nominal_rate_hz: float | None = None, window: int = 256) -> None:
        if nominal_rate_hz is not None and not nominal_rate_hz > 0:
            raise ValueError(f"nominal rate must be positive, got {nominal_rate_hz!r}")
        if window < 2:
            raise ValueError(f"window must hold at least 2 chunks, got {window!r}")
        self.nominal_period = None if nominal_rate_hz is None else 1.0 / nominal_rate_hz
        self._points: deque[tuple[int, float]] = deque(maxlen=window)
        self.reset()

    def reset(self) -> None:
        """Forget the stream (after a reconnect or a long silence)."""
        self._points.clear()
        self._count = 0  # samples stamped since the reset
        self._last_t: float | None = None
        self.period = self.nominal_period or DEFAULT_PERIOD

    @property
    def rate_hz(self) -> float:
        """The current period estimate as a rate (Hz)."""
        return 1.0 / self.period

    def stamp(self, n: int, t_host: float) -> list[float]:
        """Times (s) of the ``n`` samples completed by a chunk that arrived at ``t_host`` (s)."""
        if n <= 0:
            return []
        first = self._count
        self._count += n
        self._points.append((self._count - 1, t_host))
        origin = self._fit()
        times = [origin + self.period * k for k in range(first, first + n)]
        floor = None if self._last_t is None else self._last_t + 0.25 * self.period
        if floor is not None and times[0] < floor:
            shift = floor - times[0]
            times = [t + shift for t in times]
        self._last_t = times[-1]
        return times

    def _fit(self) -> float:
        """Update ``period`` by least squares over the window; return the lower-envelope origin."""
        points = self._points
        m = len(points)
        if m >= 2:
            k0, h0 = points[0]
            sk = sh = skk = skh = 0.0
            for k, h in points:
                dk, dh = k - k0, h - h0
                sk += dk
                sh += dh
                skk += dk * dk
                skh += dk * dh
            var = skk - sk * sk / m
            if var > 0:
                slope = (skh - sk * sh / m) / var
                if slope > 0:
                    self.period = slope
        period = self.period
        return min(h - period * k for k, h in points)


class TimeGuard:
    """Makes a stream of sample times safe to integrate; see the module docstring."""

    GAP_RUN_RESET = 3  # consecutive gaps after which the period estimate restarts

    def __init__(self, max_dt: float = 1.0, gap_factor: float = 1.8, nominal_period: float | None = None) -> None:
        if not max_dt > 0:
            raise ValueError(f"max_dt must be positive, got {max_dt!r}")
        self.max_dt = max_dt
        self.gap_factor = gap_factor
        self.faults = [0] * len(Step)  # per Step kind
        self.period: float | None = nominal_period
        self._gap_run = 0
        self._offset = 0.0
        self._last_in: float | None = None
        self._last_out: float | None = None

    def rebase_next(self) -> None:
        """Treat the next time as a fresh start (after a reconnect): it is rebased, not counted."""
        self._last_in = None

    def check(self, t: float) -> float | None:
        """The safe time for raw time ``t`` (s), or None when the sample must be dropped."""
        last_in = self._last_in
        period = self.period
        max_dt = self.max_dt
        kind = classify_step(t, last_in, _INF if period is None else self.gap_factor * period, max_dt, max_dt)
        if kind is _OK and last_in is not None:
            dt = t - last_in
            self.period = dt if period is None else period + 0.05 * (dt - period)
            self._gap_run = 0
        elif kind is _INVALID or kind is _REPEAT:
            self.faults[kind] += 1
            return None
        elif last_in is None or kind is _BACKWARD or kind is _JUMP:
            # Resuming after rebase_next() (not a fault), a step back or a jump: the output goes on
            # one period after the last time out.
            if last_in is not None:
                self.faults[kind] += 1
            last_out = self._last_out
            if last_out is not None:
                self._offset = last_out + (period or DEFAULT_PERIOD) - t
        else:  # a gap
            self.faults[kind] += 1
            self._gap_run += 1
            # Gaps in a row mean the period estimate itself is wrong (say, a first dt
            # taken inside one USB batch): start it again from this step.
            if self._gap_run >= self.GAP_RUN_RESET:
                self.period = t - last_in
                self._gap_run = 0
        self._last_in = t
        self._last_out = t + self._offset
        return self._last_out

    def stats(self) -> dict:
        """Fault counts by kind (``orientation.timebase.FAULTS``) and the typical period (s)."""
        return {**fault_counts(self.faults), "period_s": self.period}
