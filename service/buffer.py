"""A bounded, thread-safe queue of Samples between a source's reader and the estimator.

The reader ``put``s; the estimator ``drain``s everything waiting in one go. When a put
finds the buffer empty it wakes whoever drains: a thread waiting in ``drain``, and the
``on_ready`` callback (the scheduler's wake-up, service.scheduler); later puts wake nobody.
When the buffer is full the *new* sample is refused and counted: samples
already accepted are never discarded. ``put_waiting`` instead waits for room (for sources
that lose nothing by waiting: a file, a pushed batch already acknowledged).
"""

from __future__ import annotations

import threading
from collections import deque
from collections.abc import Callable

from imutrack.orientation.sample import Sample

from .settings import DEFAULTS

__all__ = ["SampleBuffer"]


class SampleBuffer:
    """FIFO of at most ``capacity`` samples; overflow refused and counted."""

    def __init__(self, capacity: int = DEFAULTS.buffer_capacity) -> None:
        if capacity < 1:
            raise ValueError("capacity must be >= 1")
        self.capacity = capacity
        self._items: deque[Sample] = deque()
        lock = threading.Lock()
        self._ready = threading.Condition(lock)  # something to drain
        self._room = threading.Condition(lock)  # room to put
        self.accepted = 0
        self.overflowed = 0
        #: Called (under the buffer's lock: keep it short) when a sample arrives in the empty buffer.
        self.on_ready: Callable[[], None] | None = None

    def put(self, sample: Sample) -> bool:
        """Queue one sample; False (and counted) if the buffer is full."""
        with self._ready:
            if len(self._items) >= self.capacity:
                self.overflowed += 1
                return False
            self._arrive(sample)
            return True

    def put_waiting(self, sample: Sample, stop: threading.Event, poll_s: float = 0.05) -> bool:
        """Queue one sample, waiting while the buffer is full; False (and counted) only if ``stop`` is
        set first (checked every ``poll_s`` s)."""
        with self._ready:
            while len(self._items) >= self.capacity:
                if stop.is_set():
                    self.overflowed += 1
                    return False
                self._room.wait(poll_s)
            self._arrive(sample)
            return True

    def _arrive(self, sample: Sample) -> None:
        items = self._items
        woken = not items
        items.append(sample)  # before the wake-up: whoever is woken sees the sample
        self.accepted += 1
        if woken:
            self._ready.notify()
            if self.on_ready is not None:
                self.on_ready()

    def drain(self, timeout: float) -> list[Sample]:
        """All queued samples, oldest first; waits up to ``timeout`` s for the first one (0: not at all)."""
        with self._ready:
            if not self._items and timeout > 0.0:
                self._ready.wait(timeout)
            items = list(self._items)
            self._items.clear()
            self._room.notify_all()
            return items

    def __len__(self) -> int:
        return len(self._items)
