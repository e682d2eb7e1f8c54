"""A bounded, thread-safe queue of Samples between a source's reader and the estimator.

The reader thread ``put``s; the estimator thread ``drain``s everything waiting in
one go. When the buffer is full the *new* sample is refused and counted: samples
already accepted are never discarded. ``put_waiting`` instead waits for room (for sources
that lose nothing by waiting: a file, a pushed batch already acknowledged).
"""

from __future__ import annotations

import threading
from collections import deque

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

    def put(self, sample: Sample) -> bool:
        """Queue one sample; False (and counted) if the buffer is full."""
        with self._ready:
            if len(self._items) >= self.capacity:
                self.overflowed += 1
                return False
            self._items.append(sample)
            self.accepted += 1
            self._ready.notify()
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
            self._items.append(sample)
            self.accepted += 1
            self._ready.notify()
            return True

    def drain(self, timeout: float) -> list[Sample]:
        """All queued samples, oldest first; waits up to ``timeout`` s for the first one."""
        with self._ready:
            if not self._items:
                self._ready.wait(timeout)
            items = list(self._items)
            self._items.clear()
            self._room.notify_all()
            return items

    def __len__(self) -> int:
        return len(self._items)
