"""The running tracker of one device: its source -> bounded buffer -> estimator -> published state.

Two threads per device: the source's reader (``Source.run``) puts samples into a SampleBuffer;
the estimator thread drains it, turns timestamps into steps with a StepClock
(invalid, repeated and backward times are dropped; gaps longer than the estimator's
``max_dt`` and clock jumps are not integrated; each is counted by its kind of
orientation.timebase.FAULTS), steps the estimator over the whole chunk at once
(FusionFilter.step_chunk: the compiled loop), and publishes one OrientationState per
chunk, at most ``publish_hz`` a second: samples that arrive in between wait in the buffer
and form the next chunk. HTTP handlers only read the latest published state and the
counters published with it; a state renders each of its documents once, on first use
(service.state). Devices share nothing, so one failing, reconnecting or slow device never
holds up another (service.devices).

The estimator itself skips and counts unusable readings (NaN, infinite, implausibly
large, zero, gravity-free). Should it still fail on a sample, the failure is
reported in ``/health``, the estimator restarts, and the service goes on.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable, Sequence
from typing import Protocol

from imutrack.drivers.source import Source
from imutrack.orientation.frames import continuous_sign
from imutrack.orientation.fusion import Diagnostics
from imutrack.orientation.sample import Sample
from imutrack.orientation.timebase import StepClock

from .buffer import SampleBuffer
from .coverage import FieldCoverage
from .settings import DEFAULTS
from .state import OrientationState

__all__ = ["Estimator", "Tracker"]


class EstimatorParams(Protocol):
    """What the tracker reads of an estimator's parameters."""

    @property
    def max_dt(self) -> float:
        """s: longer sample intervals are not integrated."""
        ...


class Estimator(Protocol):
    """What the tracker needs of an estimator: orientation.fusion.FusionFilter's interface."""

    @property
    def params(self) -> EstimatorParams: ...

    def step_chunk(self, samples: Sequence[Sample], dt: Sequence[float]) -> None: ...

    @property
    def q(self) -> tuple[float, float, float, float]: ...

    @property
    def mode(self) -> str: ...

    @property
    def frame(self) -> str: ...

    @property
    def reference_frame(self) -> str: ...

    def diagnostics(self) -> Diagnostics: ...

    def reset(self) -> None: ...

    def tare(self, kind: str) -> None: ...

    def clear_tare(self) -> None: ...


class Tracker:
    """Runs a device's source and estimator; ``state`` is the latest estimate, ``health()`` the counters."""

    def __init__(self, source: Source, estimator: Estimator, *, name: str = "default",
                 buffer_capacity: int = DEFAULTS.buffer_capacity, stale_after_s: float = DEFAULTS.stale_after_s,
                 publish_hz: float = DEFAULTS.publish_hz) -> None:
        """name: the device's name (service.devices); buffer_capacity: samples queued for the
        estimator; stale_after_s: a source that has delivered nothing for this long (s) is reported
        as not live; publish_hz: the most states published a second (service.settings)."""
        self.name = name
        self.publish_hz = publish_hz
        self.source = source
        self.estimator = estimator
        #: s, the shortest time between two chunks of the estimator thread (1 / publish_hz): samples
        #: arriving faster are stepped together, each still at its own dt, and published once.
        self.min_chunk_s = 1.0 / publish_hz
        self.buffer = SampleBuffer(buffer_capacity)
        self.stale_after_s = stale_after_s
        rate = source.nominal_rate_hz
        nominal_period = 1.0 / rate if rate is not None and math.isfinite(rate) and rate > 0.0 else None
        self.clock = StepClock(nominal_period, max_gap_s=estimator.params.max_dt)
        self.state: OrientationState | None = None
        #: The magnetometer readings' coverage of the sphere (GET /calibration, the page's point cloud).
        self.coverage = FieldCoverage()
        self.integrated = 0
        self.source_error: str | None = None
        self.estimator_error: str | None = None
        self.estimator_restarts = 0
        self._estimator_counts: dict[str, int] = estimator.diagnostics()["counts"]
        self._last_sample_monotonic: float | None = None
        self._last_sample: Sample | None = None
        self._last_q: tuple[float, float, float, float] | None = None  # of the last state, sign continuous
        #: Called (no arguments, in the estimator's thread) after each state is published.
        self._listeners: tuple[Callable[[], None], ...] = ()
        self._stop_reading = threading.Event()
        self._reader_done = threading.Event()
        self._threads: list[threading.Thread] = []
        # Held while the estimator steps, so that a command (reset, tare) from an HTTP
        # handler runs between two batches of samples, never in the middle of one.
        self._estimator_lock = threading.Lock()

    # -- lifecycle ---------------------------------------------------------------

    def start(self) -> None:
        """Start the reader and estimator threads (returns at once)."""
        self._stop_reading.clear()
        self._reader_done.clear()
        self._threads = [
            threading.Thread(target=self._read, name=f"imutrack-source-{self.name}", daemon=True),
            threading.Thread(target=self._estimate, name=f"imutrack-estimator-{self.name}", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def stop_reading(self) -> None:
        """Ask the source to stop (returns at once; ``stop`` waits)."""
        self._stop_reading.set()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop reading; the estimator processes every sample already accepted, then stops too."""
        self._stop_reading.set()
        for thread in self._threads:
            thread.join(timeout)

    def _read(self) -> None:
        sink = self.buffer.put
        if self.source.waits_for_room:  # back-pressure instead of refusals
            stop, put_waiting = self._stop_reading, self.buffer.put_waiting

            def sink(sample: Sample) -> bool:
                return put_waiting(sample, stop)

        try:
            self.source.run(sink, self._stop_reading)
        except Exception as exc:  # a broken source must not take the service down
            self.source_error = f"{type(exc).__name__}: {exc}"
        finally:
            self._reader_done.set()

    def _estimate(self) -> None:
        clock, period = time.monotonic, self.min_chunk_s
        while True:
            reader_done = self._reader_done.is_set()
            samples = self.buffer.drain(timeout=0.05)
            if samples:
                started = clock()
                self.process(samples)
                rest = started + period - clock()
                if rest > 0.0:  # let the next samples gather: one step and one publication for them all
                    time.sleep(rest)
            elif reader_done:  # nothing can arrive any more, and nothing is left
                return

    # -- the per-sample path -----------------------------------------------------

    def process(self, samples: list[Sample]) -> None:
        """Run the estimator over samples (oldest first) and publish the result."""
        with self._estimator_lock:
            try:
                self._process(samples)
            except Exception as exc:  # never expected; reported, and the service goes on
                self.estimator_error = f"{type(exc).__name__}: {exc}"
                self.estimator_restarts += 1
                self.estimator.reset()

    def command(self, action) -> None:
        """Run ``action(estimator)`` between sample batches, then republish the state."""
        with self._estimator_lock:
            action(self.estimator)
            if self._last_sample is not None:
                self._publish(self._last_sample)

    def add_listener(self, listener: Callable[[], None]) -> None:
        """Call ``listener()`` after each published state (in the estimator's thread: keep it short,
        e.g. ``loop.call_soon_threadsafe``)."""
        self._listeners = (*self._listeners, listener)

    def remove_listener(self, listener: Callable[[], None]) -> None:
        self._listeners = tuple(known for known in self._listeners if known is not listener)

    def _process(self, samples: list[Sample]) -> None:
        step = self.clock.step
        add_field = self.coverage.add
        kept: list[Sample] = []
        intervals: list[float] = []
        for sample in samples:
            dt = step(sample.t)
            if dt is None:
                continue
            kept.append(sample)
            intervals.append(dt)
            add_field(sample.mag)
        if not kept:
            return
        self.estimator.step_chunk(kept, intervals)
        self.integrated += len(kept)
        last = kept[-1]
        self._last_sample_monotonic = time.monotonic()
        self._last_sample = last
        self._publish(last)
        self.coverage.refresh()

    def _publish(self, last: Sample) -> None:
        estimator = self.estimator
        q = estimator.q
        if not all(map(math.isfinite, q)):  # the estimator's own guards make this unreachable
            raise FloatingPointError(f"non-finite orientation {q}")
        period = self.clock.period
        diagnostics = estimator.diagnostics()
        self._estimator_counts = diagnostics["counts"]
        self._last_q = q_continuous = continuous_sign(q, self._last_q)
        self.state = OrientationState(
            last.t,
            q,
            q_continuous,
            mode=estimator.mode,
            frame=estimator.reference_frame,
            absolute=estimator.frame,
            device=self.name,
            source=self.source.kind,
            samples=self.integrated,
            rate_hz=1.0 / period if period and math.isfinite(period) else None,
            diagnostics=diagnostics,
        )
        for listener in self._listeners:
            listener()

    # -- reporting -----------------------------------------------------------------

    @property
    def rate_hz(self) -> float | None:
        """Hz, the most estimates a second the tracker publishes: the source's nominal sample rate,
        else the measured one; None while neither is known."""
        rate = self.source.nominal_rate_hz
        if rate is not None and math.isfinite(rate) and rate > 0.0:
            return rate
        period = self.clock.period
        return 1.0 / period if period and math.isfinite(period) and period > 0.0 else None

    def health(self) -> dict:
        """Liveness and every counter, JSON-serialisable."""
        source_status = self.source.status()
        age = None if self._last_sample_monotonic is None else time.monotonic() - self._last_sample_monotonic
        live = bool(source_status.get("live")) and age is not None and age < self.stale_after_s
        time_faults = self.clock.stats()
        dropped = {
            "buffer_overflow": self.buffer.overflowed,
            # samples whose time is invalid, repeated or backward
            "time_fault": time_faults["invalid"] + time_faults["repeat"] + time_faults["backward"],
        }
        return {
            "device": self.name,
            "status": "ok" if live else "degraded",
            "live": live,
            "source": {"kind": self.source.kind, "name": self.source.name, **source_status},
            "error": self.source_error or self.estimator_error,
            "mode": self.estimator.mode,
            # Readings the estimator skipped or rejected, as published with the last state.
            "estimator": {**self._estimator_counts, "restarts": self.estimator_restarts},
            "samples": {
                "received": self.buffer.accepted,
                "integrated": self.integrated,
                "dropped": dropped,
                "dropped_total": sum(dropped.values()),
            },
            # By kind: invalid, repeat, backward (dropped); gap, jump (used with dt = 0, not integrated over)
            "time_faults": time_faults,
            "last_sample_age_s": age,
            # The calibration the source applies (drivers.calibrated), or None.
            "calibration": source_status.get("calibration"),
        }
