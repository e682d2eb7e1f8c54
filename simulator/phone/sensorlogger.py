"""Sensor Logger's HTTP push emulated (Android and iOS), from the app's published documentation.

The app is closed source; this follows tszheichoi/awesome-sensor-logger (read for this
emulator; no text copied):

* ``PUSHING.md``: during a recording the app POSTs ``application/json`` bodies
  ``{"messageId", "sessionId", "deviceId", "payload": [{"name", "time", "values"}, ...]}``
  every batch period; ``messageId`` "is incremented for each message sent" (the example
  starts at 0) and "messages can be received out-of-order"; ``time`` is UTC epoch ns;
  XYZ readings carry ``values: {z, y, x}``; ``orientation`` carries ``qw qx qy qz`` and
  ``yaw pitch roll``; "on Android only, some sensors report accuracy". Servers are
  expected to answer 200; a 499 with a text body is shown to the user, once per recording
  (``notice`` keeps the first).
* ``UNITS.md``: on Android ``accelerometer`` is acceleration without gravity and
  ``totalacceleration`` (TotalAcceleration.csv) includes it; "On iOS, only Accelerometer.csv
  is logged": iOS sends no total acceleration, so acceleration with gravity needs the
  Gravity sensor enabled (``gravity``). The push schema's list of XYZ names does not name
  ``totalacceleration``; the name is the export file's, lower-cased as every other entry
  name is (an inference, not documented).
* ``COORDINATES.md``, ``CROSSPLATFORM.md``: with "Standardise Units & Frames" off (the
  default) iOS acceleration and gravity have the opposite sign of Android's.

iOS takes accelerometer, gravity and orientation from one Core Motion device-motion update,
so they share their instants here; on Android gravity is a sensor of its own, given the
accelerometer's instants here too (a simplification). ``reorder`` > 0 sends each batch from
its own thread after a random delay of up to ``reorder`` s, so batches overtake each other
as the app's concurrent requests do.
"""

from __future__ import annotations

import http.client
import json
import random
import threading
import urllib.error
import urllib.request
import uuid
from collections import Counter

import numpy as np

from imutrack.orientation import quaternion as quat

from .sensors import PhoneSensors

__all__ = ["SensorLoggerPusher"]


class SensorLoggerPusher:
    """Sensor Logger's HTTP push: POSTs JSON batches of ``sensors``' events to ``url``; see the module docstring.

    platform: "android" or "ios". standardised: "Standardise Units & Frames" (off by default:
    iOS acceleration and gravity negated). total: send ``totalacceleration`` (Android only;
    default on Android). accelerometer: send ``accelerometer`` (gravity removed; default on).
    gravity: the Gravity sensor is enabled. interval: s of phone time per batch. reorder:
    s, the largest random delay of a batch's POST (0: in order). ``body(t0, t1)`` builds
    the next batch, of the events with t0 < t <= t1 (usable without any network).
    """

    def __init__(self, url: str | None = None, sensors: PhoneSensors | None = None, *, platform: str = "android",
                 standardised: bool = False, total: bool | None = None, accelerometer: bool = True,
                 gravity: bool = True, interval: float = 0.2, reorder: float = 0.0, seed: int = 0,
                 epoch_ns: int = 1_700_000_000_000_000_000, session_id: str | None = None,
                 device_id: str = "emulated-phone") -> None:
        if platform not in ("android", "ios"):
            raise ValueError(f"platform must be 'android' or 'ios', got {platform!r}")
        if total is None:
            total = platform == "android"
        if total and platform == "ios":
            raise ValueError("Sensor Logger on iOS sends no total acceleration (UNITS.md)")
        self.url = url
        self.sensors = sensors or PhoneSensors()
        self.platform = platform
        self.standardised = standardised
        self.total, self.accelerometer, self.gravity = total, accelerometer, gravity
        self.interval = interval
        self.reorder = reorder
        self.epoch_ns = epoch_ns
        self.session_id = session_id or str(uuid.uuid4())
        self.device_id = device_id
        self.message_id = 0  # the next batch's messageId
        self.posts = 0
        self.failures = 0
        self.replies: Counter[int] = Counter()  # HTTP status -> count
        self.notice: str | None = None  # the first 499 text, as the app shows it
        self.last_error: str | None = None
        self._random = random.Random(seed)
        self._lock = threading.Lock()
        self._senders: list[threading.Thread] = []
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def time_ns(self, t: float) -> int:
        """The UTC epoch ns of phone time t (s)."""
        return self.epoch_ns + round(t * 1e9)

    def body(self, t0: float | None, t1: float) -> dict:
        """The next batch: every event with t0 < t <= t1, grouped by sensor as the app does."""
        sign = -1.0 if self.platform == "ios" and not self.standardised else 1.0
        gravity = np.array([0.0, 0.0, self.sensors.spec.gravity])
        payload: list[dict] = []

        def entries(name, t, values, columns=("z", "y", "x"), accuracy=True):
            for ti, row in zip(t.tolist(), np.asarray(values).tolist()):
                named = dict(zip(("x", "y", "z"), row)) if columns == ("z", "y", "x") else dict(zip(columns, row))
                entry = {"name": name, "time": self.time_ns(ti), "values": {c: named[c] for c in columns}}
                if self.platform == "android" and accuracy:
                    entry["accuracy"] = 3
                payload.append(entry)

        t, v, _ = self.sensors.series("gyr", t0, t1)
        entries("gyroscope", t, v)
        t, v, q = self.sensors.series("acc", t0, t1)
        g_sensor = quat.rotate(quat.conjugate(q), gravity) if len(t) else np.empty((0, 3))
        if self.total:
            entries("totalacceleration", t, sign * v)
        if self.accelerometer:
            entries("accelerometer", t, sign * (v - g_sensor))
        if self.gravity:
            entries("gravity", t, sign * g_sensor)
        euler = quat.to_euler_zyx(q).reshape(-1, 3) if len(t) else np.empty((0, 3))  # yaw, pitch, roll
        entries("orientation", t, np.hstack((q, euler)), ("qw", "qx", "qy", "qz", "yaw", "pitch", "roll"), False)
        t, v, _ = self.sensors.series("mag", t0, t1)
        entries("magnetometer", t, v)
        with self._lock:
            message_id, self.message_id = self.message_id, self.message_id + 1
        return {"messageId": message_id, "sessionId": self.session_id, "deviceId": self.device_id,
                "payload": payload}

    def post(self, body: dict, timeout: float = 5.0) -> int:
        """POST one batch to ``url``; the HTTP status (raises urllib.error.URLError if unreachable)."""
        if self.url is None:
            raise ValueError("this emulator has no url to post to")
        request = urllib.request.Request(self.url, data=json.dumps(body).encode(), method="POST",
                                         headers={"Content-Type": "application/json"})
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        try:
            with opener.open(request, timeout=timeout) as response:
                status, text = response.status, b""
        except urllib.error.HTTPError as error:
            status, text = error.code, error.read()
        with self._lock:
            self.replies[status] += 1
            if status == 499 and text and self.notice is None:
                self.notice = text.decode("utf-8", "replace")
        return status

    def start(self) -> SensorLoggerPusher:
        """Push in real time from a thread until ``stop()``."""
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(10.0)
            self._thread = None
        for sender in self._senders:
            sender.join(10.0)
        self._senders = []

    def _run(self) -> None:
        cursor = self.sensors.now()
        while not self._stop.wait(self.interval / self.sensors.speed):
            now = self.sensors.now()
            body = self.body(cursor, now)
            cursor = now
            if self.reorder > 0.0:
                delay = self._random.uniform(0.0, self.reorder)
                sender = threading.Thread(target=self._send, args=(body, delay), daemon=True)
                self._senders = [s for s in self._senders if s.is_alive()] + [sender]
                sender.start()
            else:
                self._send(body, 0.0)

    def _send(self, body: dict, delay: float) -> None:
        if delay:
            self._stop.wait(delay)
        try:
            self.post(body)
            self.posts += 1
        except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:
            self.failures += 1
            self.last_error = str(exc)

