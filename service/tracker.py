"""The running tracker: one source -> bounded buffer -> estimator -> published state.

Two threads: the source's reader (``Source.run``) puts samples into a SampleBuffer;
the estimator thread drains it, turns timestamps into steps with a StepClock
(repeats, backward jumps and gaps are counted and never integrated as such),
steps the estimator, and publishes one OrientationState per drained batch. HTTP
handlers only read the latest published state.

Samples with a non-finite gyroscope reading or timestamp are dropped and counted;
non-finite accelerometer or magnetometer readings are removed from the sample
(counted) before the estimator sees them.
"""

from __future__ import annotations

import math
import threading
import time
from typing import Protocol

from drivers.source import Source
from orientation.sample import Sample
from orientation.timebase import StepClock

from .buffer import SampleBuffer
from .state import OrientationState

__all__ = ["Estimator", "Tracker"]


class Estimator(Protocol):
    """What the tracker needs of an estimator: orientation.fusion.FusionFilter's interface."""

    def step(self, sample: Sample, dt: float) -> None: ...

    @property
    def q(self) -> tuple[float, float, float, float]: ...

    @property
    def mode(self) -> str: ...

    @property
    def frame(self) -> str: ...

    def diagnostics(self) -> dict: ...

    def reset(self) -> None: ...

    def tare(self, kind: str) -> None: ...

    def clear_tare(self) -> None: ...


def _finite(v) -> bool:
    return math.isfinite(v[0]) and math.isfinite(v[1]) and math.isfinite(v[2])


class Tracker:
    """Runs a source and an estimator; ``state`` is the latest estimate, ``health()`` the counters."""

    #: A source that has delivered nothing for this long (s) is reported as not live.
    STALE_AFTER_S = 1.0

    def __init__(self, source: Source, estimator: Estimator, *, buffer_capacity: int = 8192) -> None:
        self.source = source
        self.estimator = estimator
        self.buffer = SampleBuffer(buffer_capacity)
        self.clock = StepClock(None if source.nominal_rate_hz is None else 1.0 / source.nominal_rate_hz)
        self.state: OrientationState | None = None
        self.integrated = 0
        self.invalid_gyro = 0
        self.invalid_acc = 0
        self.invalid_mag = 0
        self.source_error: str | None = None
        self._last_sample_monotonic: float | None = None
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        # Held while the estimator steps, so that a command (reset, tare) from an HTTP
        # handler runs between two batches of samples, never in the middle of one.
        self._estimator_lock = threading.Lock()
        self._last_sample: Sample | None = None

    # -- lifecycle ---------------------------------------------------------------

    def start(self) -> None:
        """Start the reader and estimator threads (returns at once)."""
        self._stop.clear()
        self._threads = [
            threading.Thread(target=self._read, name=f"imutrack-source-{self.source.kind}", daemon=True),
            threading.Thread(target=self._estimate, name="imutrack-estimator", daemon=True),
        ]
        for thread in self._threads:
            thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop both threads; samples already accepted are processed first."""
        self._stop.set()
        for thread in self._threads:
            thread.join(timeout)

    def _read(self) -> None:
        try:
            self.source.run(self.buffer.put, self._stop)
        except Exception as exc:  # a broken source must not take the service down
            self.source_error = f"{type(exc).__name__}: {exc}"

    def _estimate(self) -> None:
        while True:
            stopping = self._stop.is_set()
            samples = self.buffer.drain(timeout=0.05)
            if samples:
                self.process(samples)
            elif stopping:
                return

    # -- the per-sample path -----------------------------------------------------

    def process(self, samples: list[Sample]) -> None:
        """Run the estimator over samples (oldest first) and publish the result."""
        with self._estimator_lock:
            self._process(samples)

    def command(self, action) -> None:
        """Run ``action(estimator)`` between sample batches, then republish the state."""
        with self._estimator_lock:
            action(self.estimator)
            if self._last_sample is not None:
                self._publish(self._last_sample)

    def _process(self, samples: list[Sample]) -> None:
        last = None
        for sample in samples:
            if not _finite(sample.gyr):
                self.invalid_gyro += 1
                continue
            if sample.acc is not None and not _finite(sample.acc):
                self.invalid_acc += 1
                sample = Sample(sample.t, sample.gyr, None, sample.mag)
            if sample.mag is not None and not _finite(sample.mag):
                self.invalid_mag += 1
                sample = Sample(sample.t, sample.gyr, sample.acc, None)
            dt = self.clock.step(sample.t)
            if dt is None:
                continue
            self.estimator.step(sample, dt)
            self.integrated += 1
            last = sample
        if last is None:
            return
        self._last_sample_monotonic = time.monotonic()
        self._last_sample = last
        self._publish(last)

    def _publish(self, last: Sample) -> None:
        period = self.clock.period
        estimator = self.estimator
        self.state = OrientationState.render(
            last.t,
            estimator.q,
            mode=estimator.mode,
            absolute=estimator.frame,
            source=self.source.kind,
            samples=self.integrated,
            rate_hz=None if not period else 1.0 / period,
            diagnostics=estimator.diagnostics(),
        )

    # -- reporting -----------------------------------------------------------------

    def health(self) -> dict:
        """Liveness and every counter, JSON-serialisable."""
        source_status = self.source.status()
        age = None if self._last_sample_monotonic is None else time.monotonic() - self._last_sample_monotonic
        live = bool(source_status.get("live")) and age is not None and age < self.STALE_AFTER_S
        clock = self.clock.counters()
        dropped = {
            "buffer_overflow": self.buffer.overflowed,
            "invalid_gyro": self.invalid_gyro,
            "repeated_time": clock["repeated"],
            "backward_time": clock["backwards"],
            "bad_time": clock["bad_time"],
        }
        return {
            "status": "ok" if live else "degraded",
            "live": live,
            "source": {"kind": self.source.kind, "name": self.source.name, **source_status},
            "error": self.source_error,
            "mode": self.estimator.mode,
            "estimator": self.estimator.diagnostics()["counts"],
            "samples": {
                "received": self.buffer.accepted,
                "integrated": self.integrated,
                "dropped": dropped,
                "dropped_total": sum(dropped.values()),
                "readings_removed": {"acc": self.invalid_acc, "mag": self.invalid_mag},
            },
            # Integrated over one typical period instead of the full jump:
            "time_faults": {"gaps": clock["gaps"], "clock_resets": clock["clock_resets"]},
            "last_sample_age_s": age,
        }
