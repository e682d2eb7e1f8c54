"""WebSocket fan-out: each new document fetched and decoded once for every client that wants it.

``create_app`` puts one ``Fanout`` on ``app.state.fanout``. A WebSocket subscribes with a key
(what it is sent: a device's documents in one variant, or a pair's relative documents), the
trackers whose publications make news for it, and ``current()``, the latest document's bytes
(a new bytes object: a new document). Clients of one key form a group that shares one
``current()`` call and one decode per document.

When any watched tracker publishes (in the scheduler's thread, service.scheduler), the fan-out
notes it; at the end of that scheduler round it asks the event loop for one ``flush``
(``call_soon_threadsafe``, and only when none is pending): the devices stepped in one round
make one wake-up of the loop between them, not one per device and client. (A tracker not in a
scheduler asks at once.) The flush looks at every group once and hands each new document to its
clients. Each client is its socket's own task, waiting on a future: a client that reads slowly
is sent the latest document when it is ready for the next (nothing queues up) and holds up no
other. ``close()`` (the server stopping: api.streams.Streams.close) ends every client.
"""

from __future__ import annotations

import asyncio
import threading
from collections.abc import Callable, Hashable, Sequence
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from ..scheduler import Scheduler
    from ..tracker import Tracker

__all__ = ["Fanout", "FanoutClient"]


class FanoutClient:
    """One subscriber: ``await next()`` gives each new document's text, None once it is to end."""

    __slots__ = ("_text", "_sent", "_waiter", "_ended", "group")

    def __init__(self, group: _Group) -> None:
        self.group = group
        self._text: str | None = None
        self._sent: bytes | None = None  # the document last handed on (not handed twice)
        self._waiter: asyncio.Future | None = None
        self._ended = False

    def offer(self, document: bytes, text: str | None = None) -> None:
        """The latest document (and its text, if decoded already); replaces one not yet taken."""
        if document is self._sent:
            return
        self._sent = document
        self._text = document.decode() if text is None else text
        self._wake()

    def end(self) -> None:
        """``next()`` returns None from now on."""
        self._ended = True
        self._wake()

    async def next(self) -> str | None:
        """The next document's text (waits for one), or None when the client is to end."""
        while self._text is None:
            if self._ended:
                return None
            self._waiter = asyncio.get_running_loop().create_future()
            try:
                await self._waiter
            finally:
                self._waiter = None
        if self._ended:
            return None
        text, self._text = self._text, None
        return text

    def _wake(self) -> None:
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)


class _Group:
    __slots__ = ("current", "trackers", "clients", "last")

    def __init__(self, current: Callable[[], bytes | None], trackers: Sequence[Tracker]) -> None:
        self.current = current
        self.trackers = tuple(trackers)
        self.clients: list[FanoutClient] = []
        self.last = current()


class Fanout:
    """The WebSocket subscriptions of one app; see the module docstring."""

    def __init__(self) -> None:
        self._groups: dict[Hashable, _Group] = {}
        self._watched: dict[Tracker, int] = {}  # tracker: groups watching it
        self._loop: asyncio.AbstractEventLoop | None = None
        self._loop_thread: int | None = None
        self._news = False  # a watched tracker published since the last flush was asked for
        self._pending = False  # a flush is asked for and has not started
        self._closed = False
        self._schedulers: set[Scheduler] = set()  # those this fan-out listens to the rounds of

    def subscribe(self, key: Hashable, trackers: Sequence[Tracker],
                  current: Callable[[], bytes | None]) -> FanoutClient:
        """A new client of group ``key`` (made with ``trackers`` and ``current`` if it is the first);
        in the event loop. The current document, if any, is its first."""
        self._loop = asyncio.get_running_loop()
        self._loop_thread = threading.get_ident()
        group = self._groups.get(key)
        if group is None:
            group = self._groups[key] = _Group(current, trackers)
            document = group.last  # not current() again: a feed of one client's news would skip this one
            for tracker in group.trackers:
                count = self._watched.get(tracker, 0)
                if not count:
                    tracker.add_listener(self._published)
                    scheduler = tracker.scheduler
                    if scheduler is not None and scheduler not in self._schedulers:
                        self._schedulers.add(scheduler)
                        scheduler.add_round_listener(self._round_done)
                self._watched[tracker] = count + 1
        else:
            document = group.current()
        client = FanoutClient(group)
        group.clients.append(client)
        if document is not None:
            client.offer(document)
        if self._closed:
            client.end()
        return client

    def unsubscribe(self, client: FanoutClient) -> None:
        group = client.group
        client.end()
        if client in group.clients:
            group.clients.remove(client)
        if group.clients:
            return
        for key, known in tuple(self._groups.items()):
            if known is group:
                del self._groups[key]
        for tracker in group.trackers:
            count = self._watched.get(tracker, 0) - 1
            if count <= 0:
                self._watched.pop(tracker, None)
                tracker.remove_listener(self._published)
            else:
                self._watched[tracker] = count

    def close(self) -> None:
        """End every client, now and to come (the server is stopping)."""
        self._closed = True
        for scheduler in self._schedulers:
            scheduler.remove_round_listener(self._round_done)
        for group in self._groups.values():
            for client in group.clients:
                client.end()

    def _published(self) -> None:  # in the scheduler's thread, or the loop's (a command: reset, tare)
        self._news = True
        if not self._schedulers or threading.get_ident() == self._loop_thread:
            self._round_done()

    def _round_done(self) -> None:  # in the scheduler's thread
        loop = self._loop
        if not self._news or self._pending or loop is None:
            return
        self._news = False
        self._pending = True
        try:
            loop.call_soon_threadsafe(self._flush)
        except RuntimeError:  # the loop is closed: nobody is left to send to
            self._pending = False

    def _flush(self) -> None:
        self._pending = False
        for group in tuple(self._groups.values()):
            document = group.current()
            if document is None or document is group.last:
                continue
            group.last = document
            text = document.decode()
            for client in group.clients:
                client.offer(document, text)
