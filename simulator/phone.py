"""Emulators of the phone apps people stream from, driven by the simulated IMU.

``PhoneSensors`` is the simulated phone: one motion profile read by three sensors, each
its own ``SimulatedImu`` with its own rate and seed (gyro ``seed``, accelerometer
``seed + 1``, magnetometer ``seed + 2``; the accelerometer and magnetometer with a
timestamp jitter of 0.2 periods so their instants never coincide with the gyro's), on
one clock: phone time t (s) = (host monotonic time since creation) x ``speed``, so
sample k of a sensor at rate r is due at t = k / r (+ jitter). Sensor values are exactly
those of ``SimulatedImu(profile, r, spec, seed_i, jitter_s, sensors={"gyr", kind})``, so a
test regenerates them independently as ground truth.

Three emulators serve it the way the apps do (see drivers.phone for the formats):

* ``SensorServerEmulator``: a WebSocket server (``/sensors/connect?types=[...]`` and
  ``/sensor/connect?type=...``), one JSON message per event, ``timestamp`` ns since boot
  = ``boot_ns`` + round(t * 1e9), events sent in time order;
* ``PhyphoxEmulator``: an HTTP server answering ``/get`` with buffers gyrX, gyrY, gyrZ,
  gyr_time, accX, ..., acc_time, magX, ..., mag_time (times = phone time, s since the
  experiment start) and partial updates after T;
* ``SensorLoggerPusher``: POSTs Sensor Logger JSON batches (``time`` UTC epoch ns =
  ``epoch_ns`` + round(t * 1e9)) to a URL, every ``interval`` s of phone time.

All bind 127.0.0.1 (port 0: any free port; ``port`` gives the bound one), start with
``start()`` and stop cleanly with ``stop()``; a stopped server can be started again on
the same port (the phone left the network and came back; its sensor clock kept running).
"""

from __future__ import annotations

import http.client
import json
import threading
import time
import urllib.error
import urllib.request
import uuid
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import parse_qsl, urlsplit

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import Server, ServerConnection, serve

from imutrack.orientation import quaternion as quat

from .imu import ImuSpec, SimulatedImu
from .profiles import Profile, make_profile

__all__ = ["PhoneSensors", "SensorServerEmulator", "PhyphoxEmulator", "SensorLoggerPusher",
           "SENSOR_SEED_OFFSET", "JITTER_PERIODS"]

#: Seed of each sensor's SimulatedImu relative to the phone's seed.
SENSOR_SEED_OFFSET = {"gyr": 0, "acc": 1, "mag": 2}
#: Timestamp jitter of each sensor, in periods of its own rate.
JITTER_PERIODS = {"gyr": 0.0, "acc": 0.2, "mag": 0.2}
#: Events at one instant are sent readings first, then the gyro (the merger attaches the latest).
_ORDER = {"acc": 0, "mag": 1, "gyr": 2}
_CHUNK_S = 0.25  # s of phone time generated at once


class _Series:
    """One sensor's generated events: times (n,) s and values (n, 3), grown on demand."""

    def __init__(self, imu: SimulatedImu, kind: str) -> None:
        self.imu, self.kind = imu, kind
        self.t = np.empty(0)
        self.v = np.empty((0, 3))
        self.q = np.empty((0, 4))  # true orientation at each event

    def extend_to(self, t_end: float) -> None:
        while len(self.t) == 0 or self.t[-1] < t_end:
            batch, truth = self.imu.next_batch(max(1, round(_CHUNK_S * self.imu.rate_hz)))
            self.t = np.concatenate((self.t, batch.t))
            self.v = np.concatenate((self.v, getattr(batch, self.kind)))
            self.q = np.concatenate((self.q, truth.q))

    def between(self, t0: float | None, t1: float) -> slice:
        """Rows with t0 < t <= t1 (t0 None: from the first)."""
        start = 0 if t0 is None else int(np.searchsorted(self.t, t0, side="right"))
        return slice(start, int(np.searchsorted(self.t, t1, side="right")))


class PhoneSensors:
    """A simulated phone: gyro, accelerometer and magnetometer of one motion; see the module docstring.

    profile: a simulator.profiles name or Profile. rates in Hz. spec: ImuSpec (default
    ImuSpec()). speed: phone seconds per host second.
    """

    def __init__(self, profile: str | Profile = "random", gyro_hz: float = 200.0, acc_hz: float = 100.0,
                 mag_hz: float = 50.0, spec: ImuSpec | None = None, seed: int = 0, speed: float = 1.0) -> None:
        if not speed > 0.0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.profile = make_profile(profile, seed=seed) if isinstance(profile, str) else profile
        self.spec = spec or ImuSpec()
        self.seed = seed
        self.speed = float(speed)
        self.rates = {"gyr": float(gyro_hz), "acc": float(acc_hz), "mag": float(mag_hz)}
        self._series = {kind: _Series(self.imu(kind), kind) for kind in self.rates}
        self._lock = threading.Lock()
        self._start = time.monotonic()

    def imu(self, kind: str) -> SimulatedImu:
        """A fresh SimulatedImu producing exactly the events of sensor ``kind`` (the ground truth)."""
        rate = self.rates[kind]
        return SimulatedImu(self.profile, rate, self.spec, self.seed + SENSOR_SEED_OFFSET[kind],
                            jitter_s=JITTER_PERIODS[kind] / rate, sensors={"gyr", kind})

    def now(self) -> float:
        """Phone time (s) now."""
        return (time.monotonic() - self._start) * self.speed

    def series(self, kind: str, t0: float | None, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Events of ``kind`` with t0 < t <= t1: times (n,) s, values (n, 3), true q (n, 4)."""
        with self._lock:
            s = self._series[kind]
            s.extend_to(t1)
            rows = s.between(t0, t1)
            return s.t[rows], s.v[rows], s.q[rows]

    def events(self, t0: float | None, t1: float, kinds=("gyr", "acc", "mag")) -> list[tuple[float, str, list]]:
        """Events of ``kinds`` with t0 < t <= t1 as (t, kind, [x, y, z]), in time order."""
        out: list[tuple[float, str, list]] = []
        for kind in kinds:
            t, v, _ = self.series(kind, t0, t1)
            out.extend(zip(t.tolist(), [kind] * len(t), v.tolist()))
        out.sort(key=lambda e: (e[0], _ORDER[e[1]]))
        return out


# -- SensorServer -----------------------------------------------------------------------

_ANDROID_TYPES = {"android.sensor.gyroscope": "gyr", "android.sensor.accelerometer": "acc",
                  "android.sensor.magnetic_field": "mag"}
_TYPE_OF = {kind: name for name, kind in _ANDROID_TYPES.items()}


def _requested_kinds(path: str) -> list[str] | None:
    """Sensor kinds a SensorServer endpoint path asks for, or None for an unknown path/type."""
    parts = urlsplit(path)
    query = dict(parse_qsl(parts.query))
    if parts.path == "/sensors/connect":
        try:
            names = json.loads(query.get("types", ""))
        except ValueError:
            return None
    elif parts.path == "/sensor/connect":
        names = [query.get("type")]
    else:
        return None
    if not isinstance(names, list) or not names or not all(n in _ANDROID_TYPES for n in names):
        return None
    return [_ANDROID_TYPES[n] for n in names]


class SensorServerEmulator:
    """The SensorServer app: a WebSocket server streaming ``sensors``' events; see the module docstring.

    ``inject(text)`` queues a raw message (e.g. malformed JSON) for the next client loop.
    """

    TICK = 0.005  # s of host time between sends

    def __init__(self, sensors: PhoneSensors | None = None, host: str = "127.0.0.1", port: int = 0,
                 boot_ns: int = 86_400_000_000_000) -> None:
        self.sensors = sensors or PhoneSensors()
        self.host = host
        self.port = port
        self.boot_ns = boot_ns
        self.connections = 0
        self.sent = 0
        self._injected: list = []
        self._lock = threading.Lock()
        self._server: Server | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()

    def start(self) -> SensorServerEmulator:
        self._stopping.clear()
        server = self._server = serve(self._handle, self.host, self.port, compression=None)
        self.port = server.socket.getsockname()[1]
        self._thread = threading.Thread(target=server.serve_forever, daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        """Close the server and every connection (the phone left)."""
        self._stopping.set()
        server, self._server = self._server, None
        if server is not None:
            server.shutdown()
        if self._thread is not None:
            self._thread.join(10.0)

    def inject(self, message) -> None:
        with self._lock:
            self._injected.append(message)

    @property
    def pending(self) -> int:
        """Injected messages not sent yet."""
        with self._lock:
            return len(self._injected)

    def timestamp_ns(self, t: float) -> int:
        """The Android timestamp (ns since boot) of phone time t (s)."""
        return self.boot_ns + round(t * 1e9)

    def _handle(self, connection: ServerConnection) -> None:
        path = "" if connection.request is None else connection.request.path
        kinds = _requested_kinds(path)
        if kinds is None:
            connection.close(1008, "unknown endpoint or sensor type")
            return
        self.connections += 1
        multi = path.startswith("/sensors/")
        cursor = self.sensors.now()
        try:
            while not self._stopping.wait(self.TICK):
                now = self.sensors.now()
                for t, kind, xyz in self.sensors.events(cursor, now, kinds):
                    event = {"values": xyz, "timestamp": self.timestamp_ns(t), "accuracy": 3}
                    if multi:
                        event["type"] = _TYPE_OF[kind]
                    connection.send(json.dumps(event))
                    self.sent += 1
                cursor = now
                with self._lock:
                    injected, self._injected = self._injected, []
                for message in injected:
                    connection.send(message)
        except ConnectionClosed:
            pass


# -- phyphox ----------------------------------------------------------------------------

#: Buffer names of the emulated experiment: name -> (kind, column); column 3 is the time.
PHYPHOX_BUFFERS = {
    f"{prefix}{axis}": (kind, i)
    for kind, prefix in (("gyr", "gyr"), ("acc", "acc"), ("mag", "mag"))
    for i, axis in enumerate(("X", "Y", "Z"))
} | {f"{kind}_time": (kind, 3) for kind in ("gyr", "acc", "mag")}


class PhyphoxEmulator:
    """phyphox's remote-access REST server for an experiment recording ``sensors``; see the module docstring.

    ``inject(body)`` makes the next /get answer ``body`` (bytes) instead of the data.
    """

    def __init__(self, sensors: PhoneSensors | None = None, host: str = "127.0.0.1", port: int = 0) -> None:
        self.sensors = sensors or PhoneSensors()
        self.host = host
        self.port = port
        self.session = uuid.uuid4().hex[:8]
        self.requests = 0
        self._injected: list[bytes] = []
        self._lock = threading.Lock()
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None

    def start(self) -> PhyphoxEmulator:
        emulator = self

        class Handler(BaseHTTPRequestHandler):
            def do_GET(self):
                emulator.requests += 1
                status, body = emulator.respond(self.path)
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def log_message(self, *args):
                pass

        server = self._server = ThreadingHTTPServer((self.host, self.port), Handler)
        server.daemon_threads = True
        self.port = server.server_address[1]
        self._thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            server.shutdown()
            server.server_close()
        if self._thread is not None:
            self._thread.join(10.0)

    def inject(self, body: bytes) -> None:
        with self._lock:
            self._injected.append(body)

    @property
    def pending(self) -> int:
        """Injected replies not served yet."""
        with self._lock:
            return len(self._injected)

    def respond(self, path: str) -> tuple[int, bytes]:
        """(HTTP status, body) for a request path."""
        with self._lock:
            if self._injected:
                return 200, self._injected.pop(0)
        parts = urlsplit(path)
        if parts.path != "/get":
            return 404, b'{"error":"not found"}'
        now = self.sensors.now()
        buffers = {}
        for name, request in parse_qsl(parts.query, keep_blank_values=True):
            if name not in PHYPHOX_BUFFERS:
                continue
            kind, column = PHYPHOX_BUFFERS[name]
            threshold, _, _time_buffer = request.partition("|")
            full = threshold == "full"
            try:
                after = None if full else float(threshold)
            except ValueError:
                after = None
                full = True
            t, v, _ = self.sensors.series(kind, after, now)
            data = t if column == 3 else v[:, column]
            buffers[name] = {"size": 0, "updateMode": "full" if full else "partial", "buffer": data.tolist()}
        body = {"buffer": buffers, "status": {"session": self.session, "measuring": True, "timedRun": False,
                                              "countDown": 0}}
        return 200, json.dumps(body).encode()


# -- Sensor Logger ----------------------------------------------------------------------

class SensorLoggerPusher:
    """Sensor Logger's HTTP push: POSTs JSON batches of ``sensors``' events to ``url``.

    platform: "android" or "ios". On iOS with ``standardised=False`` (the app's default)
    acceleration and gravity are sent with the opposite sign (Apple's convention).
    split_acceleration: send ``accelerometer`` (gravity removed) + ``gravity`` instead of
    ``totalacceleration``. interval: s of phone time per batch. ``body(t0, t1)`` builds the
    batch of the events with t0 < t <= t1 (usable without any network).
    """

    def __init__(self, url: str | None = None, sensors: PhoneSensors | None = None, *, platform: str = "android",
                 standardised: bool = False, split_acceleration: bool = False, interval: float = 0.2,
                 epoch_ns: int = 1_700_000_000_000_000_000, session_id: str | None = None,
                 device_id: str = "emulated-phone") -> None:
        if platform not in ("android", "ios"):
            raise ValueError(f"platform must be 'android' or 'ios', got {platform!r}")
        self.url = url
        self.sensors = sensors or PhoneSensors()
        self.platform = platform
        self.standardised = standardised
        self.split_acceleration = split_acceleration
        self.interval = interval
        self.epoch_ns = epoch_ns
        self.session_id = session_id or str(uuid.uuid4())
        self.device_id = device_id
        self.message_id = 0
        self.posts = 0
        self.failures = 0
        self.last_error: str | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()

    def time_ns(self, t: float) -> int:
        """The UTC epoch ns of phone time t (s)."""
        return self.epoch_ns + round(t * 1e9)

    def body(self, t0: float | None, t1: float) -> dict:
        """The next batch: every event with t0 < t <= t1, grouped by sensor as the app does."""
        sign = -1.0 if self.platform == "ios" and not self.standardised else 1.0
        gravity = np.array([0.0, 0.0, self.sensors.spec.gravity])
        payload = []

        def entries(name, t, values, columns=("x", "y", "z")):
            for ti, row in zip(t.tolist(), np.asarray(values).tolist()):
                entry = {"name": name, "time": self.time_ns(ti), "values": dict(zip(columns, row))}
                if self.platform == "android":
                    entry["accuracy"] = 3
                payload.append(entry)

        t, v, _ = self.sensors.series("gyr", t0, t1)
        entries("gyroscope", t, v)
        t, v, q = self.sensors.series("acc", t0, t1)
        if self.split_acceleration:
            g_sensor = quat.rotate(quat.conjugate(q), gravity) if len(t) else np.empty((0, 3))
            entries("accelerometer", t, sign * (v - g_sensor))
            entries("gravity", t, sign * g_sensor)
        else:
            entries("totalacceleration", t, sign * v)
        entries("orientation", t, q, ("qw", "qx", "qy", "qz"))
        t, v, _ = self.sensors.series("mag", t0, t1)
        entries("magnetometer", t, v)
        self.message_id += 1
        return {"messageId": self.message_id, "sessionId": self.session_id, "deviceId": self.device_id,
                "payload": payload}

    def post(self, body: dict, timeout: float = 5.0) -> int:
        """POST one batch to ``url``; the HTTP status (raises urllib.error.URLError if unreachable)."""
        if self.url is None:
            raise ValueError("this emulator has no url to post to")
        request = urllib.request.Request(self.url, data=json.dumps(body).encode(), method="POST",
                                         headers={"Content-Type": "application/json"})
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        with opener.open(request, timeout=timeout) as response:
            return response.status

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

    def _run(self) -> None:
        cursor = self.sensors.now()
        while not self._stop.wait(self.interval / self.sensors.speed):
            now = self.sensors.now()
            body = self.body(cursor, now)
            cursor = now
            try:
                self.post(body)
                self.posts += 1
            except (urllib.error.URLError, http.client.HTTPException, OSError) as exc:
                self.failures += 1
                self.last_error = str(exc)
