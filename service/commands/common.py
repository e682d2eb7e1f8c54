"""What the subcommands share: stopping on signals, a clear one-line error, a progress bar."""

from __future__ import annotations

import signal
import sys
import threading

__all__ = ["progress_bar", "stop_on_signals"]


def stop_on_signals(stop: threading.Event, duration_s: float | None = None) -> None:
    """Set ``stop`` on SIGINT or SIGTERM, and after ``duration_s`` seconds if given."""
    for stop_signal in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop_signal, lambda *_: stop.set())
    if duration_s is not None:
        timer = threading.Timer(duration_s, stop.set)
        timer.daemon = True
        timer.start()


def progress_bar(total: int, description: str, stream=None):
    """One tqdm progress bar of ``total`` steps on stderr, drawn only when stderr is a terminal.

    tqdm is imported here, when a command that shows progress runs (not at start-up)."""
    from tqdm import tqdm

    stream = sys.stderr if stream is None else stream
    return tqdm(total=total, desc=description, file=stream, disable=not stream.isatty(), leave=False,
                bar_format="{desc:<28.28} {percentage:3.0f}%|{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}]")
