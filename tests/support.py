"""Test helpers shared by the suite: waiting on a condition, running a Source in a thread."""

from __future__ import annotations

import threading
import time

from orientation.sample import Sample

#: s, generous: the machine may be shared. Conditions are polled, never timed.
TIMEOUT = 20.0


def wait_for(condition, what: str = "condition", *, timeout: float = TIMEOUT, pump=None):
    """Poll ``condition`` until it returns a truthy value, which is returned; fail after ``timeout`` s.

    ``pump()``, if given, is called between polls (e.g. to keep writing to a device).
    """
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > deadline:
            raise AssertionError(f"timed out waiting for {what}")
        if pump is not None:
            pump()
        time.sleep(0.02)


class Running:
    """Runs a source's ``run`` in a thread, collecting samples; always stopped (and joined) at the end.

    ``accept``: what the sink answers (False: the service's buffer is full).
    """

    def __init__(self, source, accept=True):
        self.source = source
        self.samples: list[Sample] = []
        self.stop = threading.Event()
        self.errors: list[Exception] = []
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.accept = accept

    def _run(self):
        try:
            self.source.run(self.sink, self.stop)
        except Exception as exc:  # recorded so the test fails with it
            self.errors.append(exc)

    def sink(self, sample):
        self.samples.append(sample)
        return self.accept

    def __enter__(self):
        self.thread.start()
        return self

    def __exit__(self, *exc):
        self.stop.set()
        self.thread.join(TIMEOUT)
        assert not self.thread.is_alive(), "run() did not return after stop was set"
        assert not self.errors, f"run() raised {self.errors[0]!r}"
