"""The Source interface: anything that delivers Samples in real time.

A source runs in its own thread (a ``PolledSource`` is polled instead; see below): the
service calls ``run(sink, stop)``, which reads
from the device (or file, or simulator) and calls ``sink(sample)`` for each Sample
until ``stop`` is set, then returns. ``sink`` returns False when the sample could
not be accepted (the service's buffer was full); the source counts that as a drop.

Samples are in imutrack units (s, rad/s, m/s^2, uT; see orientation.sample), with
``t`` on the source's own clock. ``status()`` must be cheap and thread-safe: it is
read by the HTTP health endpoint while ``run`` is going.

Counters have one verb per kind of thing, and the same names wherever they mean the same:

* ``Source.status()``: a source's JSON snapshot. Every source reports ``live`` and
  ``samples`` (handed to the sink); a source that can lose samples ``drops`` (refused by
  the sink); a live source (drivers.live) also ``rate_hz`` (measured), ``connected``,
  ``connect_attempts``, ``reconnect_attempts``, ``reconnects`` and ``last_error``; a source
  that checks its times ``time``, the five timestamp-fault kinds of orientation.timebase
  (``invalid``, ``repeat``, ``backward``, ``gap``, ``jump``) and ``period_s``.
* ``stats()``: the counters of a part a source is built from (a protocol parser, the phone
  merger, the time guard, the link, the tracker's step clock), nested in ``status()``.
* ``Tracker.health()`` (service) assembles ``/health`` from them; the estimator's own
  ``diagnostics()`` (bias, rest, flags, skipped readings) go out with every estimate.

A ``FleetSource`` is many devices behind one URL (an MQTT topic filter with wildcards): it is
not run itself; ``watch(on_device)`` starts it, and each device it finds becomes a Source of
its own, run like any other (its own buffer, estimator and counters).

A ``PolledSource`` never blocks: instead of a thread of its own it is driven by a
``drivers.poller.Poller``, which one thread uses to read many sources at once (the service
polls every serial port of a process from one thread). ``poll(sink, now)`` does what is due at
host time ``now`` (connect, read what has arrived, hand its samples on) and says what to wait
for next: a readable file descriptor and/or a time. ``run`` is still there: it drives the source
with a Poller of its own, in the calling thread.

A ``PushSource`` opens no connection of its own: the device sends its data to the
service (an HTTP POST to ``/push/<push_path>``), which hands each request body to
``accept``. The service mounts that endpoint only when its source is a PushSource, so
it needs to know no driver class.
"""

from __future__ import annotations

import threading
from abc import ABC, abstractmethod
from collections.abc import Callable
from typing import TYPE_CHECKING

from imutrack.orientation.sample import Sample

if TYPE_CHECKING:
    from .replay import ReplaySource

__all__ = ["FleetSource", "OnDevice", "PolledSource", "PollWait", "PushSource", "Sink", "Source"]

Sink = Callable[[Sample], bool]
#: ``on_device(name, source) -> accepted``: a FleetSource hands each device it finds to the service.
OnDevice = Callable[[str, "Source"], bool]


class Source(ABC):
    """Base class of sample sources (serial device, log replay, phone, simulator)."""

    #: Short kind name reported to clients, e.g. "sim", "serial", "replay".
    kind: str = "source"

    #: True for a source that loses nothing by waiting (a file; a pushed batch, already
    #: acknowledged): the service's sink then waits for room in its buffer instead of refusing.
    #: A device's samples keep coming, so a full buffer refuses them (counted drops).
    waits_for_room: bool = False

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

    @property
    def playback(self) -> ReplaySource | None:
        """The controls of a source that plays a recording back (pause, seek, ...: drivers.replay), else None."""
        return None

    @abstractmethod
    def run(self, sink: Sink, stop: threading.Event) -> None:
        """Deliver samples to ``sink`` until ``stop`` is set (or the source ends)."""

    @abstractmethod
    def status(self) -> dict:
        """A JSON-serialisable snapshot: at least {"live": bool, "samples": int}; see the module docstring."""


#: What a polled source waits for: (a file descriptor whose readability is news, or None;
#: a time.monotonic() time, s, to be polled at the latest, or None).
PollWait = tuple[int | None, float | None]


class PolledSource(Source):
    """A source driven by a poller (drivers.poller.Poller) instead of a thread of its own; see the
    module docstring. ``poll`` and ``close`` are called from one thread at a time."""

    #: s, the shortest time between two polls of a source that has data (bytes arriving sooner wait
    #: for the next poll): a 1 kHz device is read a few samples at a time, one wake-up for them all.
    POLL_INTERVAL = 0.004

    @abstractmethod
    def poll(self, sink: Sink, now: float) -> PollWait:
        """Do what is due at host time ``now`` (s, time.monotonic) without blocking: connect or
        reconnect when the backoff allows, read what has arrived and hand its samples to ``sink``.
        Returns what to wait for before the next call (PollWait). Raising ends the source (the
        poller closes it and reports the error)."""

    @abstractmethod
    def close(self) -> None:
        """Release the device (the source may be polled again later: it reconnects)."""

    def run(self, sink: Sink, stop: threading.Event) -> None:
        """Poll this source alone in the calling thread until ``stop`` is set (returns within about
        ``Poller.MAX_WAIT_S`` after)."""
        from .poller import Poller

        poller = Poller(self.POLL_INTERVAL)
        poller.add(self, sink)
        try:
            while not stop.is_set() and poller.sources:
                poller.round()
        finally:
            poller.close()
        if poller.errors:
            raise poller.errors[0][1]


class PushSource(Source):
    """A source whose data is pushed to the service: ``accept(body)`` takes one request body.

    ``push_path``: the endpoint's name, one URL path segment: the service receives the
    pushes at ``POST /push/<push_path>``.
    """

    push_path: str
    #: The JSON Schema of the body the device sends (the OpenAPI document gives it for the endpoint).
    body_schema: dict
    waits_for_room = True

    @abstractmethod
    def accept(self, body: bytes) -> dict:
        """Validate and queue one pushed body; thread-safe, never raises for bad input.

        Returns {"ok": bool, "error": None | "bad_body" | "too_large" | "queue_full", "reason": str | None,
        "accepted": n, "rejected": n, "ignored": n}: ``bad_body`` when the body is not what
        the device sends (an HTTP endpoint answers 400), ``too_large`` when it holds more than
        the source ever queues (413), ``queue_full`` when it was refused because ``run`` is not
        keeping up (503; a batch is queued whole or not at all); ``reason`` the one-line why (or the first bad
        entry of a good body); the counts of entries queued, skipped as bad, and of sensors
        not used; optionally "notice", a text for the device's user (the endpoint answers an
        accepted body that has one with 499 and the text, which Sensor Logger shows).
        """


class FleetSource(Source):
    """Many devices behind one URL; see the module docstring.

    ``watch(on_device)`` starts the fleet (returns at once). When a device's first data arrives,
    ``on_device(name, source)`` is called, in the fleet's own thread, with its name (as the fleet
    derives it, e.g. the topic level a wildcard matched) and a Source that delivers that device's
    samples once it is run; what arrives before it runs is kept (a bounded number of samples).
    ``on_device`` answers False to refuse a device (a name the service cannot use, too many
    devices): the fleet then ignores that device's data (counted). ``close()`` stops the fleet.
    A fleet cannot be run as one source: ``run`` raises UsageError.
    """

    @abstractmethod
    def watch(self, on_device: OnDevice) -> None:
        """Start the fleet: hand each device it finds to ``on_device``."""

    @abstractmethod
    def close(self) -> None:
        """Stop the fleet (its devices' sources stop delivering)."""

    def run(self, sink: Sink, stop: threading.Event) -> None:
        from imutrack.errors import UsageError

        raise UsageError(f"{self.name} names many devices (a topic filter with wildcards): serve it, and each "
                         "device is tracked on its own; to record one device, name its topic without wildcards")
