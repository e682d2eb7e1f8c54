"""The open /stream responses of one app: a bounded count, and a way to end them all.

``create_app`` puts one ``Streams`` on ``app.state.streams``; ``GET /stream`` takes a place
before it answers and gives it back when the response ends, however it ends; the server
(service.server.Server) calls ``close()`` when it stops, and every stream returns.
"""

from __future__ import annotations

from collections.abc import Callable

from .errors import ApiError

__all__ = ["Streams"]


class Streams:
    """The open streams of one app: at most ``limit`` at once; ``close()`` ends them all."""

    #: s, the longest a stream sleeps: how soon it notices ``close()``.
    STEP_S = 0.25

    def __init__(self, limit: int) -> None:
        self.limit = limit
        self.open = 0
        self.closing = False
        self._on_close: list[Callable[[], None]] = []

    def on_close(self, callback: Callable[[], None]) -> None:
        """Call ``callback()`` (in the event loop) when ``close()`` is (e.g. the WebSocket fan-out's end)."""
        self._on_close.append(callback)

    def acquire(self) -> None:
        """Take a place for one more stream; ApiError 503 ``too_many_streams`` when none is left."""
        if self.closing:
            raise ApiError(503, "shutting_down", "the service is stopping")
        if self.open >= self.limit:
            raise ApiError(503, "too_many_streams", f"{self.limit} streams are open, the most this service serves; "
                           "try again later")
        self.open += 1

    def release(self) -> None:
        self.open -= 1

    def close(self) -> None:
        """End every open stream (each returns within STEP_S) and refuse new ones."""
        self.closing = True
        for callback in self._on_close:
            callback()
