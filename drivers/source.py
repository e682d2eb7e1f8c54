"""The Source interface: anything that delivers Samples in real time.

A source runs in its own thread: the service calls ``run(sink, stop)``, which reads
from the device (or file, or simulator) and calls ``sink(sample)`` for each Sample
until ``stop`` is set, then returns. ``sink`` returns False when the sample could
not be accepted (the service's buffer was full); the source counts that as a drop.

Samples are in imutrack units (s, rad/s, m/s^2, uT; see orientation.sample), with
``t`` on the source's own clock. ``status()`` must be cheap and thread-safe: it is
read by the HTTP health endpoint while ``run`` is going.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from typing import Callable

from imutrack.orientation.sample import Sample

__all__ = ["Sink", "Source"]

Sink = Callable[[Sample], bool]


class Source(ABC):
    """Base class of sample sources (serial device, log replay, phone, simulator)."""

    #: Short kind name reported to clients, e.g. "sim", "serial", "replay".
    kind: str = "source"

    @property
    @abstractmethod
    def name(self) -> str:
        """Human-readable identity, e.g. the URL it was opened from."""

    @property
    @abstractmethod
    def sensors(self) -> frozenset[str]:
        """Which of "gyr", "acc", "mag" this source delivers (the estimator mode follows)."""

    @property
    def nominal_rate_hz(self) -> float | None:
        """The rate the source is configured for, if known."""
        return None

    @abstractmethod
    def run(self, sink: Sink, stop: threading.Event) -> None:
        """Deliver samples to ``sink`` until ``stop`` is set (or the source ends)."""

    @abstractmethod
    def status(self) -> dict:
        """A JSON-serialisable snapshot: at least {"live": bool}; counters, last error."""
