"""One thread, many sources: a Poller waits for any of its PolledSources at once and polls those with news.

A ``Poller`` holds PolledSources (drivers.source), each with its sink. ``round()`` waits (a
``selectors`` selector) until one of their file descriptors is readable, the earliest time one
asked to be polled at comes, ``wake()`` is called, or ``timeout`` passes, then polls each source
that is readable or due, in the calling thread. So the serial ports of a whole process are read
by one thread, with one wake-up for all the bytes that arrived meanwhile, instead of a thread
and a wake-up per port.

Time batching: rounds that read are at least ``interval_s`` apart (``PolledSource.POLL_INTERVAL``),
so a device that sends faster (1 kHz) is read a few samples at a time and N devices cost one
wake-up per interval, not N; the latency this adds is at most ``interval_s``.

Isolation: a poll never blocks (the PolledSource contract), so a silent, slow or reconnecting
source holds up no other; a source whose ``poll`` raises is closed and dropped alone, its error
kept in ``errors`` and given to its ``on_error``. ``add``, ``remove`` and ``wake`` may be called
from any thread (they take effect at the next round, which ``wake`` starts at once); ``round``
and ``close`` from one thread at a time. A source that closes its file descriptor returns None
for it from that same poll (the descriptor's number may be reused by the next open).
"""

from __future__ import annotations

import contextlib
import os
import selectors
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

from .source import PolledSource, Sink

__all__ = ["Poller"]


@dataclass(eq=False)
class _Entry:
    source: PolledSource
    sink: Sink
    on_error: Callable[[Exception], None] | None
    removed: threading.Event = field(default_factory=threading.Event)
    fd: int | None = None
    due: float | None = 0.0  # polled at once when added: it connects


class Poller:
    """Drives PolledSources from the thread that calls ``round``; see the module docstring."""

    #: s, the longest one round waits (how soon a caller polling ``round`` in a loop notices a stop).
    MAX_WAIT_S = 0.1

    def __init__(self, interval_s: float = PolledSource.POLL_INTERVAL) -> None:
        """interval_s: s, the shortest time between two rounds that read (time batching)."""
        self.interval_s = interval_s
        self._selector = selectors.DefaultSelector()
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._selector.register(self._wake_r, selectors.EVENT_READ, None)
        self._entries: dict[PolledSource, _Entry] = {}
        self._lock = threading.Lock()
        self._added: list[_Entry] = []
        self._removed: list[PolledSource] = []
        self._read_at = -float("inf")
        #: (source, exception) of each source whose poll raised (it was closed and dropped).
        self.errors: list[tuple[PolledSource, Exception]] = []

    @property
    def sources(self) -> tuple[PolledSource, ...]:
        """The sources polled (those added and not yet taken up included)."""
        with self._lock:
            return (*self._entries, *(entry.source for entry in self._added))

    def add(self, source: PolledSource, sink: Sink, on_error: Callable[[Exception], None] | None = None) -> None:
        """Poll ``source`` from the next round on, handing its samples to ``sink``; ``on_error(exc)``
        (in the polling thread) if its poll raises."""
        with self._lock:
            self._added.append(_Entry(source, sink, on_error))
        self.wake()

    def remove(self, source: PolledSource) -> threading.Event:
        """Stop polling ``source`` and close it at the next round; the event is set once it is closed."""
        with self._lock:
            pending = next((entry for entry in self._added if entry.source is source), None)
            entry = pending or self._entries.get(source)
            if entry is None:
                done = threading.Event()
                done.set()
                return done
            self._removed.append(source)
        self.wake()
        return entry.removed

    def wake(self) -> None:
        """Start the next round now (from any thread; cheap: one byte to a pipe)."""
        with contextlib.suppress(BlockingIOError, OSError):  # a full pipe: a round is due anyway
            os.write(self._wake_w, b"\0")

    def round(self, timeout: float = MAX_WAIT_S) -> bool:
        """Wait up to ``timeout`` s for news (see the module docstring) and poll the sources that
        have some; True if any source was polled."""
        self._take_changes()
        clock = time.monotonic
        now = clock()
        rest = self._read_at + self.interval_s - now
        if rest > 0.0:  # the bytes arriving meanwhile are read together, after one wake-up
            time.sleep(rest)
            now = clock()
        due = min((entry.due for entry in self._entries.values() if entry.due is not None), default=now + timeout)
        events = self._selector.select(max(0.0, min(timeout, due - now)))
        now = clock()
        readable = set()
        for key, _ in events:
            if key.data is None:
                with contextlib.suppress(BlockingIOError, OSError):
                    while os.read(self._wake_r, 4096):
                        pass
            else:
                readable.add(key.data)
        if readable:
            self._read_at = now
        polled = False
        for entry in tuple(self._entries.values()):
            if entry in readable or (entry.due is not None and entry.due <= now):
                self._poll(entry, now)
                polled = True
        return polled

    def close(self) -> None:
        """Close every source (and those being added) and the poller itself."""
        self._take_changes()
        for entry in tuple(self._entries.values()):
            self._drop(entry)
        with contextlib.suppress(OSError):
            self._selector.close()
        for fd in (self._wake_r, self._wake_w):
            with contextlib.suppress(OSError):
                os.close(fd)

    # -- inside -------------------------------------------------------------------------------------------

    def _take_changes(self) -> None:
        with self._lock:
            added, self._added = self._added, []
            removed, self._removed = self._removed, []
        for entry in added:
            self._entries[entry.source] = entry
        for source in removed:
            taken = self._entries.get(source)
            if taken is not None:
                self._drop(taken)

    def _poll(self, entry: _Entry, now: float) -> None:
        try:
            fd, due = entry.source.poll(entry.sink, now)
        except Exception as exc:  # a broken source must not take the others down
            self.errors.append((entry.source, exc))
            self._drop(entry)
            if entry.on_error is not None:
                entry.on_error(exc)
            return
        entry.due = due
        if fd != entry.fd:
            self._watch(entry, fd)

    def _watch(self, entry: _Entry, fd: int | None) -> None:
        if entry.fd is not None:
            with contextlib.suppress(KeyError, ValueError, OSError):
                self._selector.unregister(entry.fd)
        entry.fd = fd
        if fd is not None:
            self._selector.register(fd, selectors.EVENT_READ, entry)

    def _drop(self, entry: _Entry) -> None:
        self._entries.pop(entry.source, None)
        self._watch(entry, None)
        with contextlib.suppress(Exception):  # closing a device that is gone releases nothing
            entry.source.close()
        entry.removed.set()
