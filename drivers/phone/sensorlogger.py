"""Sensor Logger (Android / iOS app) HTTP push as a live Source.

The app POSTs JSON batches to a URL the user enters (Settings > Data Streaming):

    {"messageId": 1, "sessionId": "...", "deviceId": "...",
     "payload": [{"name": "gyroscope", "time": <UTC epoch ns>, "values": {"x": .., "y": .., "z": ..}}, ...]}

This source opens no socket: the service's HTTP endpoint hands each request body to
``accept(body)`` (thread-safe; validates and queues, returns counts), and ``run(sink,
stop)`` turns what was queued into Samples. Entries used (others, e.g.
``gyroscopeuncalibrated``, are counted as ignored):

* ``gyroscope`` x, y, z rad/s: drives the Samples;
* acceleration, specific force m/s^2: ``totalacceleration`` (includes gravity); while no
  ``totalacceleration`` has been seen in the session, ``accelerometer`` (gravity removed)
  plus the latest ``gravity`` entry no more than ``max_age`` away;
* ``magnetometer`` x, y, z uT;
* ``orientation`` qw, qx, qy, qz: the app's own estimate, exposed as ``status()["reference"]``
  = {"t": s, "q": [w, x, y, z], "frame": ...} (ENU on Android; on iOS Apple's attitude frame,
  passed on as is, as the export reader does).

Platform, the same rule as the export reader (drivers.logs.sensorlogger): Android axes and
signs are imutrack's; on iOS with the app's "Standardise Units & Frames" option off (its
default) acceleration and gravity have the opposite sign, so they are negated; pass
``platform="ios", standardised=True`` for a phone with the option on. The push body does not
say which platform sent it, so the option is the user's.

Time: t = (time - time of the first entry of the session) / 1e9 s, in integers. Each
batch's entries are put in time order (entries at one instant: gravity, then
acceleration and magnetometer, then the gyro) before merging, since the app groups them by
sensor. A new ``sessionId`` restarts the merger and rebases the time; a ``messageId`` that
skips ahead counts the missing batches (``missed_batches``).

``accept`` rejects, with a reason and without raising: a body that is not JSON or not an
object, a ``payload`` that is not a list, and each entry that is not an object, has no
string ``name``, a ``time`` that is not an integer ns, or values that are missing, not
numbers or not finite; the good entries of the batch are kept. A batch of more used entries
than ``max_queued`` is refused as ``too_large`` (413); one that would make more than
``max_queued`` waiting (``run`` is not keeping up or not running) as ``queue_full`` (503): a
batch is queued whole or not at all, and what is queued is never dropped (the service waits
for room in its buffer, ``waits_for_room``). ``BODY_SCHEMA`` is the JSON Schema of a body.
``open_url`` opens a ``sensorlogger:`` URL (``imutrack.drivers.open_source``).
"""

from __future__ import annotations

import json
import math
import threading
from collections import deque

from imutrack.orientation.sample import Vec3

from ..live import live_status
from ..logs.sensorlogger import acceleration_sign
from ..source import PushSource, Sink
from ..url import BOOLEAN, Choice, Option, SourceUrl
from .stream import MAX_AGE, SampleStream, nanoseconds, real

__all__ = ["BODY_SCHEMA", "SensorLoggerPushSource", "ENTRY_VALUES", "PLATFORMS", "URL_OPTIONS", "open_url"]

#: The platforms the app runs on (they differ in the sign of acceleration; see the module docstring).
PLATFORMS = ("android", "ios")

#: Entry names read, with their value keys.
ENTRY_VALUES = {
    "gyroscope": ("x", "y", "z"),
    "totalacceleration": ("x", "y", "z"),
    "accelerometer": ("x", "y", "z"),
    "gravity": ("x", "y", "z"),
    "magnetometer": ("x", "y", "z"),
    "orientation": ("qw", "qx", "qy", "qz"),
}
#: JSON Schema of a pushed body (what the app sends; ``accept`` checks each entry itself).
BODY_SCHEMA = {
    "type": "object",
    "title": "SensorLoggerBatch",
    "required": ["payload"],
    "properties": {
        "messageId": {"type": "integer", "description": "batch counter of the session (skips are counted)"},
        "sessionId": {"type": "string", "description": "a new session restarts the time base"},
        "deviceId": {"type": "string"},
        "payload": {
            "type": "array",
            "description": "readings, any order",
            "items": {
                "type": "object",
                "required": ["name", "time", "values"],
                "properties": {
                    "name": {"type": "string", "description": "sensor: " + ", ".join(ENTRY_VALUES)
                             + " (others are ignored)", "examples": ["gyroscope"]},
                    "time": {"type": "integer", "description": "UTC epoch, ns"},
                    "values": {"type": "object", "additionalProperties": {"type": "number"},
                               "description": "x, y, z (rad/s, m/s^2, uT) or qw, qx, qy, qz (orientation)"},
                },
            },
        },
    },
}
# Order of entries at one instant: what the gyro sample needs comes before it.
_ORDER = {"gravity": 0, "totalacceleration": 1, "accelerometer": 1, "magnetometer": 2, "orientation": 3,
          "gyroscope": 4}


class SensorLoggerPushSource(PushSource):
    """Samples pushed by the Sensor Logger app through ``accept``; see the module docstring.

    platform: "android" or "ios". standardised: the iOS app's "Standardise Units & Frames"
    option is on. max_age: s, see SensorMerger (also the gravity pairing bound).
    max_queued: entries waiting for ``run`` beyond which a batch is refused.
    """

    kind = "sensorlogger"
    push_path = "sensorlogger"
    body_schema = BODY_SCHEMA
    WAIT = 0.1  # s, longest wait of run for a batch (bounds its reaction to stop)

    def __init__(self, *, platform: str = "android", standardised: bool = False, max_age: float = 0.1,
                 max_queued: int = 100_000) -> None:
        if platform not in PLATFORMS:
            raise ValueError(f"platform must be 'android' or 'ios', got {platform!r}")
        if isinstance(max_queued, bool) or not isinstance(max_queued, int) or max_queued < 1:
            raise ValueError(f"max_queued must be a positive integer, got {max_queued!r}")
        self.platform = platform
        self.standardised = bool(standardised)
        self._acc_sign = acceleration_sign(platform, standardised)
        # as the export reader labels Orientation.csv
        self._reference_frame = "ENU" if platform == "android" else "iOS attitude frame as sent (not verified ENU)"
        self.max_age = max_age
        self.max_queued = max_queued
        self._stream = SampleStream(max_age)
        # batches waiting for run: (session, device, message id, entries in time order)
        self._queue: deque[tuple[str, str | None, int | None, list]] = deque()
        self._queued = 0
        self._ready = threading.Condition()
        # counters of accept (under _ready's lock)
        self.batches = 0
        self.bad_batches = 0
        self.refused_batches = 0
        self.entries_accepted = 0
        self.entries_rejected = 0
        self.entries_ignored = 0
        self.last_error: str | None = None
        # state of run
        self.session: str | None = None
        self.device: str | None = None
        self.sessions = 0
        self.missed_batches = 0
        self.acc_without_gravity = 0
        self.reference: dict | None = None
        self._message_id: int | None = None
        self._ns0: int | None = None
        self._total_seen = False
        self._gravity: tuple[float, Vec3] | None = None

    @property
    def name(self) -> str:
        return f"sensorlogger:?platform={self.platform}" + ("&standardised=true" if self.standardised else "")

    @property
    def sensors(self) -> frozenset[str]:
        return frozenset(self._stream.flow.seen) or frozenset({"gyr", "acc", "mag"})

    # -- the endpoint's side -------------------------------------------------------------
    def accept(self, body) -> dict:
        """Validate and queue one pushed batch (bytes, str or an already parsed dict).

        Returns {"ok": bool, "error": None | "bad_body" | "too_large" | "queue_full", "accepted": n entries
        queued, "rejected": n bad entries, "ignored": n entries of unused sensors, "reason": str | None}
        (the reason of the bad body, the full queue, or the first bad entry). An HTTP endpoint
        answers 200 when ok, 400 for "bad_body", 413 for "too_large", 503 for "queue_full".
        """
        batch, reason = _parse_body(body)
        if batch is None:
            with self._ready:
                self.bad_batches += 1
                self.last_error = reason
            return {"ok": False, "error": "bad_body", "accepted": 0, "rejected": 0, "ignored": 0, "reason": reason}
        session, device, message_id, entries, rejected, ignored, entry_reason = batch
        if len(entries) > self.max_queued:
            with self._ready:
                self.refused_batches += 1
                self.last_error = f"a batch of {len(entries)} entries; at most {self.max_queued} are queued"
                return {"ok": False, "error": "too_large", "accepted": 0, "rejected": 0, "ignored": 0,
                        "reason": self.last_error}
        with self._ready:
            if self._queued + len(entries) > self.max_queued:
                self.refused_batches += 1
                self.last_error = "queue full: the source is not consuming batches"
                return {"ok": False, "error": "queue_full", "accepted": 0, "rejected": 0, "ignored": 0,
                        "reason": self.last_error}
            self.batches += 1
            self.entries_accepted += len(entries)
            self.entries_rejected += rejected
            self.entries_ignored += ignored
            if entry_reason is not None:
                self.last_error = entry_reason
            self._queue.append((session, device, message_id, entries))
            self._queued += len(entries)
            self._ready.notify()
        return {"ok": True, "error": None, "accepted": len(entries), "rejected": rejected, "ignored": ignored,
                "reason": entry_reason}

    # -- the source's side ---------------------------------------------------------------
    def run(self, sink: Sink, stop: threading.Event) -> None:
        while not stop.is_set():
            with self._ready:
                if not self._queue:
                    self._ready.wait(self.WAIT)
                batches = list(self._queue)
                self._queue.clear()
                self._queued = 0
            for batch in batches:
                self._deliver(*batch, sink)

    def status(self) -> dict:
        with self._ready:
            received = {
                "batches": self.batches,
                "bad_batches": self.bad_batches,
                "refused_batches": self.refused_batches,
                "entries_accepted": self.entries_accepted,
                "entries_rejected": self.entries_rejected,
                "entries_ignored": self.entries_ignored,
                "queued": self._queued,
                "last_error": self.last_error,
            }
        return {
            **live_status(self._stream.flow),
            "platform": self.platform,
            "standardised": self.standardised,
            "session": self.session,
            "device": self.device,
            "sessions": self.sessions,
            "missed_batches": self.missed_batches,
            "acc_without_gravity": self.acc_without_gravity,
            **received,
            **self._stream.stats(),
            "reference": self.reference,
        }

    def _deliver(self, session: str, device: str | None, message_id: int | None, entries: list, sink: Sink) -> None:
        if session != self.session:
            if self.session is not None:
                self.sessions += 1
            self.session, self.device = session, device
            self._stream.restart()
            self._ns0 = None
            self._message_id = None
            self._total_seen = False
            self._gravity = None
        if message_id is not None:
            if self._message_id is not None and message_id > self._message_id + 1:
                self.missed_batches += message_id - self._message_id - 1
            self._message_id = message_id
        if self._ns0 is None and entries:
            self._ns0 = entries[0][0]
        ns0, sign, stream = self._ns0, self._acc_sign, self._stream
        for ns, _, name, v in entries:
            t = (ns - ns0) / 1e9
            if name == "gyroscope":
                stream.event("gyr", t, v, sink)
            elif name == "totalacceleration":
                self._total_seen = True
                stream.event("acc", t, (sign * v[0], sign * v[1], sign * v[2]), sink)
            elif name == "gravity":
                self._gravity = (t, v)
            elif name == "accelerometer":
                if self._total_seen:
                    continue
                gravity = self._gravity
                if gravity is None or abs(t - gravity[0]) > self.max_age:
                    self.acc_without_gravity += 1
                    continue
                g = gravity[1]
                stream.event("acc", t, (sign * (v[0] + g[0]), sign * (v[1] + g[1]), sign * (v[2] + g[2])), sink)
            elif name == "magnetometer":
                stream.event("mag", t, v, sink)
            elif name == "orientation":
                self.reference = {"t": t, "q": list(v), "frame": self._reference_frame}


#: The options of ``sensorlogger:`` URLs (see ``open_url``).
URL_OPTIONS = (Option("platform", Choice(PLATFORMS)), Option("standardised", BOOLEAN), MAX_AGE)


def open_url(url: SourceUrl) -> SensorLoggerPushSource:
    """``sensorlogger:?platform=android|ios&standardised=false&max_age=0.1``: no address, the phone pushes."""
    url.no_target("sensorlogger takes no address (the phone pushes to the service), e.g. sensorlogger:?platform=ios")
    return SensorLoggerPushSource(**url.options(URL_OPTIONS))


def _parse_body(body):
    """(session, device, message_id, entries sorted, rejected, ignored, first reason), or (None, reason)."""
    if isinstance(body, (bytes, bytearray, str)):
        try:
            body = json.loads(body)
        except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
            return None, f"body is not JSON: {exc}"
    if not isinstance(body, dict):
        return None, "body is not a JSON object"
    payload = body.get("payload")
    if not isinstance(payload, list):
        return None, "no payload list in the body"
    session = body.get("sessionId", "")
    if not isinstance(session, str):
        return None, "sessionId is not a string"
    device = body.get("deviceId")
    device = device if isinstance(device, str) else None
    message_id = body.get("messageId")
    if isinstance(message_id, bool) or not isinstance(message_id, int):
        message_id = None
    entries, rejected, ignored, reason = [], 0, 0, None
    for k, entry in enumerate(payload):
        parsed = _parse_entry(entry)
        if isinstance(parsed, tuple):
            entries.append(parsed)
        elif parsed is None:
            ignored += 1
        else:
            rejected += 1
            if reason is None:
                reason = f"payload[{k}]: {parsed}"
    entries.sort(key=lambda e: (e[0], e[1]))
    return (session, device, message_id, entries, rejected, ignored, reason), None


def _parse_entry(entry):
    """(ns, order, name, values) for a used entry, None for an ignored one, or the reason (str) it is bad."""
    if not isinstance(entry, dict):
        return "not an object"
    name = entry.get("name")
    if not isinstance(name, str):
        return "no name"
    keys = ENTRY_VALUES.get(name)
    if keys is None:
        return None
    ns = nanoseconds(entry.get("time"))
    if ns is None:
        return f"{name}: time is not an integer number of ns"
    values = entry.get("values")
    if not isinstance(values, dict):
        return f"{name}: no values object"
    numbers = [v for v in (real(values.get(key)) for key in keys) if v is not None]
    if len(numbers) < len(keys):
        return f"{name}: values {', '.join(keys)} are not all numbers"
    if not all(math.isfinite(v) for v in numbers):
        return f"{name}: non-finite value"
    return (ns, _ORDER[name], name, tuple(numbers))
