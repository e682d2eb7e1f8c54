"""What every live source keeps the same way: its link to the device, and the samples it hands on.

``Link``: the connection (a serial port, a WebSocket, an HTTP peer). The source calls
``attempt()`` before each try to connect, then ``up()`` when it worked (True when that is a
reconnect after a loss) or ``fail(error)`` when it did not; ``fail`` while connected (the
device went away) counts the link as lost. ``wait(stop)`` sleeps the reconnect backoff
(``next_delay()`` only says how long, for a polled source that sleeps in no thread of its own):
exponential from ``backoff_min`` to ``backoff_max`` seconds (``at_least`` longer, for a
device that refused on purpose), reset when the link proves itself. A link is proven by
``up()`` itself, or, for a peer that may accept a connection and close it at once (a
WebSocket server refusing a subscription), by ``working()`` when data first arrives after
``up(proven=False)``: a connection closed before that is a failed try, not a lost link, and
the backoff keeps growing (no reconnect storm). The first failure before any connection is
logged once, as a warning of the ``imutrack.drivers`` logger naming the source (a device that
is not there yet, or a typo in its URL); later ones are only counted.

``SampleFlow``: the samples handed to the sink. ``deliver(sample, sink)`` counts each
(a refusal by the sink is a drop) and the sensors seen; ``tick(now)`` marks activity at host
time ``now`` (s, time.monotonic) and measures the rate over windows of ``RATE_WINDOW`` s;
``live()`` is True while the last activity is less than ``live_window`` s old.

``live_status(flow, link)`` gives the status fields every live source reports under the
same names: ``live`` (connected and samples arriving), ``connected``, ``connect_attempts``,
``reconnect_attempts``, ``reconnects``, ``last_error``, ``samples``, ``drops``, ``rate_hz``
(measured, Hz; 0 when not live). Neither class is locked: the source's thread writes, and a
status reader sees each counter whole (ints and floats are replaced, never half-written).
"""

from __future__ import annotations

import logging
import threading
import time

from imutrack.orientation.sample import Sample

from .source import Sink

__all__ = ["Backoff", "Link", "SampleFlow", "live_status"]

_log = logging.getLogger("imutrack.drivers")


class Backoff:
    """Exponential wait from ``low`` to ``high`` seconds between reconnect attempts."""

    def __init__(self, low: float = 0.1, high: float = 2.0) -> None:
        self.low, self.high = low, high
        self.delay = low

    def reset(self) -> None:
        self.delay = self.low

    def wait(self, stop: threading.Event, at_least: float = 0.0) -> None:
        """Wait the current delay, or ``at_least`` s if longer (returns early when ``stop`` is
        set), then double the delay (up to ``high``)."""
        stop.wait(self.next_delay(at_least))

    def next_delay(self, at_least: float = 0.0) -> float:
        """The wait before the next attempt, s: the current delay, or ``at_least`` if longer; the
        delay doubles (up to ``high``). For a source that does not wait itself (a polled one)."""
        delay = max(self.delay, at_least)
        self.delay = min(2.0 * self.delay, self.high)
        return delay


class Link:
    """Connection state and counters of a live source; see the module docstring."""

    def __init__(self, backoff_min: float = 0.1, backoff_max: float = 2.0, name: str = "source") -> None:
        """``name``: the source's, for the one warning."""
        self.name = name
        self.connected = False
        self.connect_attempts = 0
        self.reconnect_attempts = 0
        self.reconnects = 0
        self.last_error: str | None = None
        self._lost = False  # connected once and lost since
        self._proven = False  # the current connection has delivered (or was proven by up())
        self._backoff = Backoff(backoff_min, backoff_max)

    def attempt(self) -> None:
        """Count one try to connect (every try after the first is a reconnect attempt)."""
        if self.connect_attempts:
            self.reconnect_attempts += 1
        self.connect_attempts += 1

    def up(self, proven: bool = True) -> bool:
        """The try worked: connected. ``proven``: at once (see ``working``, whose answer this
        returns); else at the first ``working()`` (this returns False)."""
        self.connected = True
        self._proven = False
        return self.working() if proven else False

    def working(self) -> bool:
        """The connection delivered: it is proven and the backoff is reset. True (once per
        connection) when this is a reconnect after a loss (counted in ``reconnects``)."""
        if self._proven or not self.connected:
            return False
        self._proven = True
        self._backoff.reset()
        if self._lost:
            self.reconnects += 1
            return True
        return False

    def fail(self, error: str) -> None:
        """A try failed, or the connection broke (when connected and proven: the link is lost;
        connected but not yet proven: the try failed)."""
        if self.last_error is None and not self.connected and not self._lost:
            _log.warning("%s: %s; retrying until it connects (every %g s at most)", self.name, error,
                         self._backoff.high)
        self.last_error = error
        if self.connected and self._proven:
            self._lost = True
        self.connected = False

    def down(self) -> None:
        """The source closed the connection itself (stopping, or after a failure)."""
        self.connected = False

    def wait(self, stop: threading.Event, at_least: float = 0.0) -> None:
        """Wait before the next try: the backoff, or ``at_least`` s if longer (returns early
        when ``stop`` is set)."""
        self._backoff.wait(stop, at_least)

    def next_delay(self, at_least: float = 0.0) -> float:
        """The wait before the next try, s, as ``wait`` would wait (for a source that does not wait itself)."""
        return self._backoff.next_delay(at_least)

    def stats(self) -> dict:
        return {
            "connected": self.connected,
            "connect_attempts": self.connect_attempts,
            "reconnect_attempts": self.reconnect_attempts,
            "reconnects": self.reconnects,
            "last_error": self.last_error,
        }


class SampleFlow:
    """Counts, sensors seen, measured rate and liveness of the samples a source delivers."""

    RATE_WINDOW = 1.0  # s, shortest interval the rate is measured over

    def __init__(self, live_window: float = 2.0) -> None:
        self.live_window = live_window
        self.samples = 0
        self.drops = 0
        self.rate_hz = 0.0
        self.seen: set[str] = set()
        self._last_at: float | None = None
        self._mark: tuple[float, int] | None = None  # (host time, samples) at the last rate update

    def deliver(self, sample: Sample, sink: Sink) -> None:
        """Hand ``sample`` to ``sink``, counting it (and a refusal as a drop)."""
        seen = self.seen
        seen.add("gyr")
        if sample.acc is not None:
            seen.add("acc")
        if sample.mag is not None:
            seen.add("mag")
        self.samples += 1
        if not sink(sample):
            self.drops += 1

    def tick(self, now: float) -> None:
        """Activity at host time ``now`` (s, monotonic); updates the measured rate."""
        self._last_at = now
        if self._mark is None:
            self._mark = (now, self.samples)
        mark_t, mark_n = self._mark
        if now - mark_t >= self.RATE_WINDOW:
            self.rate_hz = (self.samples - mark_n) / (now - mark_t)
            self._mark = (now, self.samples)

    def live(self) -> bool:
        """True while the last activity is less than ``live_window`` seconds old."""
        last = self._last_at
        return last is not None and time.monotonic() - last < self.live_window


def live_status(flow: SampleFlow, link: Link | None = None) -> dict:
    """The status fields shared by every live source (see the module docstring); no link: a push source."""
    live = flow.live() and (link is None or link.connected)
    return {
        "live": live,
        **({} if link is None else link.stats()),
        "samples": flow.samples,
        "drops": flow.drops,
        "rate_hz": flow.rate_hz if live else 0.0,
    }
