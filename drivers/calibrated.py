"""A source whose samples are calibrated on the way out: the one place a calibration is applied live.

``open_source`` (registry.py) wraps any source whose URL has ``calibration=FILE``:

    serial:///dev/ttyUSB0?protocol=witmotion&calibration=wt901.toml
    replay:session.csv?speed=max&calibration=wt901.toml

The wrapped source runs as before; every Sample it hands on passes through the calibration's
corrector first (orientation.calibration.model: plain floats, no numpy per sample), so the
estimator, a recording and the HTTP API all see calibrated readings. ``status()`` is the
source's own plus ``calibration``: the file, device, date, sensors and fit figures in force
(/health reports it). A push source stays a push source (its bodies are accepted as before).
"""

from __future__ import annotations

import threading

from imutrack.errors import UsageError
from imutrack.orientation.calibration import Calibration

from .source import FleetSource, PolledSource, PollWait, PushSource, Sink, Source

__all__ = ["CalibratedPolledSource", "CalibratedSource", "CalibratedPushSource", "calibrated"]


class CalibratedSource(Source):
    """``inner``'s samples, corrected by ``calibration``."""

    def __init__(self, inner: Source, calibration: Calibration) -> None:
        self.inner = inner
        self.calibration = calibration
        self.kind = inner.kind
        self._correct = calibration.corrector()
        self._summary = calibration.summary()

    @property
    def name(self) -> str:
        return self.inner.name

    @property
    def sensors(self) -> frozenset[str]:
        return self.inner.sensors

    @property
    def nominal_rate_hz(self) -> float | None:
        return self.inner.nominal_rate_hz

    @property
    def playback(self):
        return self.inner.playback

    def run(self, sink: Sink, stop: threading.Event) -> None:
        correct = self._correct
        self.inner.run(lambda sample: sink(correct(sample)), stop)

    def status(self) -> dict:
        return {**self.inner.status(), "calibration": self._summary}


class CalibratedPushSource(CalibratedSource, PushSource):
    """A calibrated push source: bodies go to the inner source, samples come out calibrated."""

    def __init__(self, inner: PushSource, calibration: Calibration) -> None:
        super().__init__(inner, calibration)
        self.push_path = inner.push_path

    def accept(self, body: bytes) -> dict:
        inner = self.inner
        assert isinstance(inner, PushSource)
        return inner.accept(body)


class CalibratedPolledSource(CalibratedSource, PolledSource):
    """A calibrated polled source: still polled (drivers.poller), its samples corrected on the way out."""

    def __init__(self, inner: PolledSource, calibration: Calibration) -> None:
        super().__init__(inner, calibration)
        self.POLL_INTERVAL = inner.POLL_INTERVAL
        self._sinks: tuple[Sink, Sink] | None = None  # (the poller's sink, the correcting one)

    def poll(self, sink: Sink, now: float) -> PollWait:
        inner = self.inner
        assert isinstance(inner, PolledSource)
        sinks = self._sinks
        if sinks is None or sinks[0] is not sink:
            correct = self._correct
            sinks = self._sinks = (sink, lambda sample: sink(correct(sample)))
        return inner.poll(sinks[1], now)

    def close(self) -> None:
        inner = self.inner
        assert isinstance(inner, PolledSource)
        inner.close()

    run = PolledSource.run


def calibrated(source: Source, calibration: Calibration) -> CalibratedSource:
    """``source`` with ``calibration`` applied to every sample it delivers (UsageError for a fleet: its
    devices are different sensors, each with a calibration of its own)."""
    if isinstance(source, FleetSource):
        raise UsageError(f"{source.name} is a fleet of devices: one calibration= cannot fit them all; name each "
                         "device's topic with its own calibration")
    if isinstance(source, PushSource):
        return CalibratedPushSource(source, calibration)
    if isinstance(source, PolledSource):
        return CalibratedPolledSource(source, calibration)
    return CalibratedSource(source, calibration)
