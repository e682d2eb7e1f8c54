"""ReplaySource: play a recorded log back as a live Source, paced by its timestamps.

Sample k is delivered at wall time start + (t_k - t_0) / speed on ``clock`` (time.monotonic
by default); ``speed="max"`` never sleeps. Sleeps are cut into slices of at most
``max_sleep_s`` so that ``stop`` is honoured promptly.

Timestamp faults in the file are found once, up front (vectorised), and counted in
``status()["faults"]``: a sample whose time repeats the latest earlier time (``repeats``) or
is before it (``backward``) is dropped, so no zero or negative dt reaches the estimator;
a step longer than ``gap_factor`` median periods (``gaps``) is passed on but counted; a row
with a non-finite time or gyro (``invalid``) is dropped. With ``loop=True`` playback
rewinds at the end, and the times of pass n are offset by n * (duration + one period) so
they keep increasing. A sample the sink refuses (the estimator's buffer is full) is
offered again after ``RETRY_S``, counted in ``status()["waits"]``: a file loses nothing.
"""

from __future__ import annotations

import threading
import time
from pathlib import Path
from typing import Callable
from urllib.parse import parse_qsl, unquote

import numpy as np

from imutrack.orientation.sample import Sample, Vec3

from .logs import Recording, open_log
from .logs.merge import median_period
from .source import Sink, Source

__all__ = ["ReplaySource", "parse_replay_url"]


def _timeline(t: np.ndarray, gyr: np.ndarray, gap_factor: float) -> tuple[np.ndarray, dict]:
    """Indices of the rows to deliver, and the fault counts."""
    finite = np.isfinite(t) & np.isfinite(gyr).all(axis=1)
    rows = np.flatnonzero(finite)
    tv = t[rows]
    latest_before = np.concatenate(([-np.inf], np.maximum.accumulate(tv)[:-1])) if len(tv) else tv
    keep = tv > latest_before
    repeats = int(np.count_nonzero(tv == latest_before))
    backward = int(np.count_nonzero(tv < latest_before))
    rows = rows[keep]
    dt = np.diff(t[rows])
    period = float(np.median(dt)) if dt.size else 0.0
    gaps = int(np.count_nonzero(dt > gap_factor * period)) if dt.size else 0
    faults = {"repeats": repeats, "backward": backward, "gaps": gaps, "invalid": int(np.count_nonzero(~finite))}
    return rows, faults


class ReplaySource(Source):
    """Replay a log file (any format open_log reads) or a Recording in real time.

    ``speed``: playback rate (> 0; 2.0 = twice as fast) or "max" (no pacing).
    ``loop``: rewind at the end instead of ending. ``clock``/``sleep``: injectable time
    functions (seconds). ``open_options`` go to open_log (e.g. ``format=``, ``sort=True``).
    """

    kind = "replay"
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
        self._rows, self.faults = _timeline(batch.t, batch.gyr, gap_factor)
        t = batch.t[self._rows]
        self._t = t.tolist()
        self._gyr = batch.gyr[self._rows].tolist()
        self._acc = None if batch.acc is None else batch.acc[self._rows].tolist()
        self._mag = None if batch.mag is None else batch.mag[self._rows].tolist()
        period = median_period(t)
        if not period > 0:  # fewer than two distinct times: one nominal period, else 1 s
            rate = self.recording.metadata.get("rate_hz")
            period = 1.0 / rate if rate else 1.0
        self.period = period
        self.duration = float(t[-1] - t[0]) if len(t) else 0.0
        self.position = 0
        self.loops = 0
        self.waits = 0
        self.delivered = 0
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
                    self.delivered += 1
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
            "kind": self.kind,
            "file": self.file,
            "format": self.recording.format,
            "position": self.position,
            "total": len(self._t),
            "speed": self.speed,
            "loop": self.loop,
            "loops": self.loops,
            "delivered": self.delivered,
            "waits": self.waits,
            "faults": dict(self.faults),
            "skipped_rows": meta.get("skipped_rows", 0),
            "ended": self._ended,
        }


_TRUE = {"1", "true", "yes", "on"}
_FALSE = {"0", "false", "no", "off"}


def parse_replay_url(url: str) -> dict:
    """``replay:FILE?speed=2&loop=true&format=euroc&sort=true`` -> ReplaySource keyword arguments.

    A raw serial capture replays through its protocol's parser:
    ``replay:capture.bin?protocol=witmotion&rate=200`` (rate: Hz, for protocols without a clock).

    Returns {"path_or_recording": FILE, ...}; FILE is percent-decoded. ``speed`` is a positive
    number or "max"; ``loop``/``sort`` are booleans (true/false/1/0/yes/no/on/off). Anything
    else raises ValueError with the offending part.
    """
    if not url.startswith("replay:"):
        raise ValueError(f"not a replay URL (must start with 'replay:'): {url!r}")
    rest = url[len("replay:"):]
    if rest.startswith("//"):
        rest = rest[2:]
    path, _, query = rest.partition("?")
    if not path:
        raise ValueError(f"replay URL names no file: {url!r}")
    kwargs: dict = {"path_or_recording": unquote(path)}
    for key, value in parse_qsl(query, keep_blank_values=True, strict_parsing=False):
        v = value.strip().lower()
        if key == "speed":
            if v == "max":
                kwargs["speed"] = "max"
                continue
            try:
                speed = float(v)
            except ValueError:
                raise ValueError(f"replay speed must be a positive number or 'max', got {value!r}") from None
            if not (np.isfinite(speed) and speed > 0):
                raise ValueError(f"replay speed must be a positive number or 'max', got {value!r}")
            kwargs["speed"] = speed
        elif key in ("loop", "sort"):
            if v not in _TRUE | _FALSE:
                raise ValueError(f"replay {key} must be true or false, got {value!r}")
            kwargs[key] = v in _TRUE
        elif key in ("format", "protocol"):
            kwargs[key] = value
        elif key == "rate":
            try:
                kwargs["rate_hz"] = float(value)
            except ValueError:
                raise ValueError(f"replay rate must be a number (Hz), got {value!r}") from None
        else:
            raise ValueError(f"unknown replay URL option {key!r} (known: speed, loop, format, sort, protocol, rate)")
    return kwargs
