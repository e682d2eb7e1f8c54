"""ReplaySource: play a recorded log back as a live Source, paced by its timestamps.

Sample k is delivered at wall time start + (t_k - t_0) / speed on ``clock`` (time.monotonic
by default); ``speed="max"`` never sleeps. Sleeps are cut into slices of at most
``max_sleep_s`` so that ``stop`` is honoured promptly.

Timestamp faults in the file are found once, up front (vectorised, with
``orientation.timebase.classify_times``), and counted by kind in ``status()["time"]``: a
sample whose time repeats the latest earlier time (``repeat``) or is before it
(``backward``) is dropped, so no zero or negative dt reaches the estimator; a step longer
than ``gap_factor`` median periods (``gap``) is passed on but counted; a row with a
non-finite time or gyro (``invalid``) is dropped; a file has no ``jump`` (its clock is its
own). With ``loop=True`` playback rewinds at the end, and the times of pass n are offset
by n * (duration + one period) so they keep increasing. A sample the sink refuses (the
estimator's buffer is full) is offered again after ``RETRY_S``, counted in
``status()["waits"]``: a file loses nothing (``samples`` counts those delivered, and there are
no ``drops``). ``open_url`` opens a ``replay:`` URL.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from imutrack.orientation.sample import Sample, Vec3
from imutrack.orientation.timebase import Step, classify_times, fault_counts

from .logs import READERS, Recording, open_log
from .logs.merge import median_period
from .protocols import PROTOCOLS
from .source import Sink, Source
from .url import BOOLEAN, TEXT, Choice, Number, Option, SourceUrl

__all__ = ["ReplaySource", "URL_OPTIONS", "open_url"]


def _timeline(t: np.ndarray, gyr: np.ndarray, gap_factor: float) -> tuple[np.ndarray, dict, float]:
    """Indices of the rows to deliver, the timestamp fault counts (orientation.timebase kinds),
    and the median period of those rows (s; NaN with fewer than two).

    A row without a finite gyro is invalid like one without a finite time; repeats and
    backward steps (against the latest earlier time) are dropped; a gap is a step longer than
    ``gap_factor`` median periods.
    """
    t = np.where(np.isfinite(gyr).all(axis=1), t, np.nan)
    kinds = classify_times(t)
    rows = np.flatnonzero(kinds == Step.OK)
    period = median_period(t[rows])
    if period > 0:
        kinds = classify_times(t, gap_s=gap_factor * period)
    return rows, fault_counts(np.bincount(kinds, minlength=len(Step))), period


class ReplaySource(Source):
    """Replay a log file (any format open_log reads) or a Recording in real time.

    ``speed``: playback rate (> 0; 2.0 = twice as fast) or "max" (no pacing).
    ``loop``: rewind at the end instead of ending. ``clock``/``sleep``: injectable time
    functions (seconds). ``open_options`` go to open_log (e.g. ``format=``, ``sort=True``).
    """

    kind = "replay"
    waits_for_room = True
    RETRY_S = 0.001  # s between offers of a refused sample

    def __init__(
        self,
        path_or_recording,
        speed: float | str = 1.0,
        loop: bool = False,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
        max_sleep_s: float = 0.05,
        gap_factor: float = 5.0,
        **open_options,
    ) -> None:
        if speed != "max":
            speed = float(speed)
            if not (np.isfinite(speed) and speed > 0):
                raise ValueError(f"speed must be a positive number or 'max', got {speed!r}")
        self.speed = speed
        self.loop = bool(loop)
        if isinstance(path_or_recording, Recording):
            self.recording = path_or_recording
            self.file = str(self.recording.metadata.get("path", "<recording>"))
        else:
            self.file = str(Path(path_or_recording))
            self.recording = open_log(path_or_recording, **open_options)
        self._clock = clock
        self._sleep = sleep
        self._max_sleep = float(max_sleep_s)
        batch = self.recording.batch
        self._rows, self.faults, period = _timeline(batch.t, batch.gyr, gap_factor)
        t = batch.t[self._rows]
        self._t = t.tolist()
        self._gyr = batch.gyr[self._rows].tolist()
        self._acc = None if batch.acc is None else batch.acc[self._rows].tolist()
        self._mag = None if batch.mag is None else batch.mag[self._rows].tolist()
        if not period > 0:  # fewer than two distinct times: one nominal period, else 1 s
            rate = self.recording.metadata.get("rate_hz")
            period = 1.0 / rate if rate else 1.0
        self.period = period
        self.duration = float(t[-1] - t[0]) if len(t) else 0.0
        self.position = 0
        self.loops = 0
        self.waits = 0
        self.samples = 0
        self._live = False
        self._ended = False

    @property
    def name(self) -> str:
        return f"replay:{self.file}"

    @property
    def sensors(self) -> frozenset[str]:
        b = self.recording.batch
        return frozenset(["gyr"] + (["acc"] if b.acc is not None else []) + (["mag"] if b.mag is not None else []))

    @property
    def nominal_rate_hz(self) -> float | None:
        return self.recording.metadata.get("rate_hz")

    def _sample(self, k: int, offset: float) -> Sample:
        a = None if self._acc is None else self._acc[k]
        m = None if self._mag is None else self._mag[k]
        return Sample(
            self._t[k] + offset,
            Vec3(*self._gyr[k]),
            None if a is None or a[0] != a[0] else Vec3(*a),
            None if m is None or m[0] != m[0] else Vec3(*m),
        )

    def _wait_until(self, target: float, stop: threading.Event) -> None:
        while not stop.is_set():
            remaining = target - self._clock()
            if remaining <= 0:
                return
            self._sleep(min(remaining, self._max_sleep))

    def run(self, sink: Sink, stop: threading.Event) -> None:
        """Deliver the samples to ``sink`` until the end (no loop) or until ``stop`` is set."""
        n = len(self._t)
        if n == 0:
            self._ended = True
            return
        self._live = True
        try:
            t0 = self._t[0]
            start = self._clock()
            span = self.duration + self.period
            while not stop.is_set():
                offset = self.loops * span
                for k in range(n):
                    if stop.is_set():
                        return
                    if self.speed != "max":
                        self._wait_until(start + (self._t[k] + offset - t0) / self.speed, stop)
                        if stop.is_set():
                            return
                    self.position = k + 1
                    sample = self._sample(k, offset)
                    # A file can wait for a busy estimator (a device could not): a refused
                    # sample is offered again, so nothing is lost even at speed=max.
                    while not sink(sample):
                        self.waits += 1
                        if stop.wait(self.RETRY_S):
                            return
                    self.samples += 1
                if not self.loop:
                    self._ended = True
                    return
                self.loops += 1
        finally:
            self._live = False

    def status(self) -> dict:
        meta = self.recording.metadata
        return {
            "live": self._live,
            "samples": self.samples,
            "file": self.file,
            "format": self.recording.format,
            "position": self.position,
            "total": len(self._t),
            "speed": self.speed,
            "loop": self.loop,
            "loops": self.loops,
            "waits": self.waits,
            "time": {**self.faults, "period_s": self.period},
            "skipped_rows": meta.get("skipped_rows", 0),
            "ended": self._ended,
        }


#: The options of ``replay:`` URLs (see ``open_url``).
URL_OPTIONS = (
    Option("speed", Number(above=0.0, words=("max",))),
    Option("loop", BOOLEAN),
    Option("format", Choice(READERS)),
    Option("sort", BOOLEAN),
    Option("protocol", Choice(PROTOCOLS)),
    Option("rate", Number(above=0.0), keyword="rate_hz"),
    Option("topic", TEXT),
    Option("mag_topic", TEXT),
)


def open_url(url: SourceUrl) -> ReplaySource:
    """``replay:FILE?speed=2&loop=true&format=euroc&sort=true`` as a ReplaySource.

    FILE (percent-decoded) is any log ``open_log`` reads; ``speed`` a number > 0 or ``max``;
    ``loop``, ``sort`` booleans; ``format`` a log format (default: recognised from the
    content). A raw serial capture replays through its protocol's parser:
    ``replay:capture.bin?protocol=witmotion&rate=200`` (rate: Hz, for protocols without a
    clock). A ROS bag takes ``topic`` and ``mag_topic`` (needed only when it has several Imu or
    MagneticField topics). A log that cannot be read raises LogFormatError.
    """
    path = url.require_target("names no file, e.g. replay:session.csv")
    return ReplaySource(path, **url.options(URL_OPTIONS))
