"""Exponential backoff between reconnect attempts, shared by every live source."""

from __future__ import annotations

import threading

__all__ = ["Backoff"]


class Backoff:
    """Exponential wait from ``low`` to ``high`` seconds between reconnect attempts."""

    def __init__(self, low: float = 0.1, high: float = 2.0) -> None:
        self.low, self.high = low, high
        self.delay = low

    def reset(self) -> None:
        self.delay = self.low

    def wait(self, stop: threading.Event) -> None:
        """Wait the current delay (returns early when ``stop`` is set), then double it."""
        stop.wait(self.delay)
        self.delay = min(2.0 * self.delay, self.high)
