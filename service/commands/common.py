"""What the subcommands share: stopping on signals, a clear one-line error, a progress bar."""

from __future__ import annotations

import logging
import signal
import sys
import threading

__all__ = ["Progress", "log_warnings", "stop_on_signals"]


def log_warnings() -> None:
    """Print the warnings of imutrack's loggers (e.g. a source that cannot connect yet) on stderr,
    one line each: ``imutrack: <message>``."""
    logger = logging.getLogger("imutrack")
    if not logger.handlers:
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(logging.Formatter("imutrack: %(message)s"))
        logger.addHandler(handler)
        logger.setLevel(logging.WARNING)
        logger.propagate = False


def stop_on_signals(stop: threading.Event, duration_s: float | None = None) -> None:
    """Set ``stop`` on SIGINT or SIGTERM, and after ``duration_s`` seconds if given."""
    for stop_signal in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop_signal, lambda *_: stop.set())
    if duration_s is not None:
        timer = threading.Timer(duration_s, stop.set)
        timer.daemon = True
        timer.start()


class Progress:
    """A one-line progress bar on stderr, drawn only when stderr is a terminal."""

    WIDTH = 30

    def __init__(self, label: str, total: int, stream=sys.stderr) -> None:
        self.label = label
        self.total = max(1, total)
        self.stream = stream
        self.enabled = stream.isatty()
        self._shown = -1

    def update(self, done: int) -> None:
        if not self.enabled:
            return
        percent = min(100, 100 * done // self.total)
        if percent == self._shown:
            return
        self._shown = percent
        filled = self.WIDTH * percent // 100
        self.stream.write(f"\r{self.label:12s} [{'#' * filled}{'.' * (self.WIDTH - filled)}] {percent:3d}%")
        if percent == 100:
            self.stream.write("\n")
        self.stream.flush()
