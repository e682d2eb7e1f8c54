"""The SensorServer app (Android, umer0586/SensorServer 6.4.0) emulated: its WebSocket server.

Followed from the app's source at tag v6.4.0 (read for this emulator; no code copied):

* ``websocketserver/SensorWebSocketServer.kt``, ``onOpen``: every handshake is accepted
  (Java-WebSocket), then the path, lower-cased, picks the handler; the connection is
  closed with one of the app's codes when the request cannot be served:

  - ``/sensor/connect?type=T``: no ``type`` 4003, an empty one 4008, a type the phone
    has no sensor of (looked up case-insensitively among ``Sensor.getStringType()``)
    4001 "Sensor of type T not found";
  - ``/sensors/connect?types=[...]``: no ``types`` 4003, not a JSON array of strings
    (Jackson) 4006, exactly ONE type 4007 "At least two sensor types must be specified"
    (checked before the empty list, 4008), then the first type the phone lacks 4001
    "sensor of type T not found" (so a phone without a magnetometer refuses a
    subscription that includes one);
  - ``/gps`` without the location permission 4009; ``/touchscreen`` stays open; any other
    path 4002 "unsupported request";
  - ``stop()`` of the server closes every connection with 4004 "Server stopped"; the app's
    user closing a connection is 4005 (``kick()`` here).

* ``onSensorChanged``: one text message per sensor event and subscription entry,
  ``{"values":[...],"timestamp":<SensorEvent.timestamp ns>,"accuracy":<SensorEvent.accuracy>}``
  on the single-sensor endpoint, with ``"type":"<string type>"`` on the multi-sensor one,
  written by Jackson (``util/JsonUtil.kt``) from a LinkedHashMap: the values are Java
  floats (``SensorEvent.values`` is a ``float[]``), printed as ``Float.toString`` prints
  them (``java_float``); a type listed twice gets each event twice.

* ``setting/AppSettings.kt``: ``DEFAULT_SAMPLING_RATE = 200000`` (us) is the delay given to
  ``SensorManager.registerListener``: 5 Hz unless the user changes "Sampling Rate
  (Microseconds)" in the settings (``fragments/SettingsFragment.kt``: "Normal Rate 200000,
  Fastest Rate 0"). Here each sensor delivers every ``round(rate x period)``-th event of
  the simulated hardware (``sampling_period_us``; 0 is the hardware's rate).

* ``webserver/RequestHandler.kt`` (the "Test in web browser" option, an AndServer on
  ``DEFAULT_HTTP_PORT_NO = 9090``): ``GET /wsport`` -> ``{"portNo": <websocket port>}``,
  ``GET /sensors`` -> ``[{"name": ..., "type": ...}, ...]`` of the phone's sensors; served
  when ``http=True``.

Timestamps are ``boot_ns`` + round(t x 1e9) (ns since boot, t the phone time). Events go
out in time order (a real phone's sensor HAL may batch and interleave sensors; not emulated).
"""

from __future__ import annotations

import json
import threading
from collections import Counter
from urllib.parse import unquote, urlsplit

import numpy as np
from websockets.exceptions import ConnectionClosed
from websockets.sync.server import Server, ServerConnection, serve

from .http import HttpServer, Reply
from .sensors import KINDS, PhoneSensors

__all__ = ["SensorServerEmulator", "ANDROID_TYPES", "CLOSE_CODES", "DEFAULT_SAMPLING_PERIOD_US", "java_float"]

#: Android sensor string types of the emulated sensors, and their kinds.
ANDROID_TYPES = {"android.sensor.gyroscope": "gyr", "android.sensor.accelerometer": "acc",
                 "android.sensor.magnetic_field": "mag"}
_TYPE_OF = {kind: name for name, kind in ANDROID_TYPES.items()}
_SENSOR_NAMES = {"gyr": "Emulated Gyroscope", "acc": "Emulated Accelerometer", "mag": "Emulated Magnetometer"}

#: SensorWebSocketServer.kt's close codes.
CLOSE_CODES = {
    4001: "CLOSE_CODE_SENSOR_NOT_FOUND",
    4002: "CLOSE_CODE_UNSUPPORTED_REQUEST",
    4003: "CLOSE_CODE_PARAMETER_MISSING",
    4004: "CLOSE_CODE_SERVER_STOPPED",
    4005: "CLOSE_CODE_CONNECTION_CLOSED_BY_APP_USER",
    4006: "CLOSE_CODE_INVALID_JSON_ARRAY",
    4007: "CLOSE_CODE_TOO_FEW_SENSORS",
    4008: "CLOSE_CODE_NO_SENSOR_SPECIFIED",
    4009: "CLOSE_CODE_PERMISSION_DENIED",
}
#: AppSettings.kt: the sampling rate (us) the app registers its sensor listeners with unless changed.
DEFAULT_SAMPLING_PERIOD_US = 200_000


def java_float(x: float) -> str:
    """``Float.toString`` of the Java float nearest ``x``: the shortest digits that identify the
    float (Android's libcore), plain for 1e-3 <= |x| < 1e7, else ``d.ddddE-n``."""
    f = np.float32(x)
    if not np.isfinite(f):
        return '"NaN"' if np.isnan(f) else ('"Infinity"' if f > 0 else '"-Infinity"')  # Jackson quotes them
    magnitude = abs(float(f))
    if magnitude == 0.0 or 1e-3 <= magnitude < 1e7:
        return np.format_float_positional(f, unique=True, trim="0")
    return np.format_float_scientific(f, unique=True, trim="0", exp_digits=1).replace("e+", "E").replace("e", "E")


def _query_parameter(query: str, name: str) -> str | None:
    """The first value of ``name`` in a raw query, percent-decoded (android.net.Uri.getQueryParameter)."""
    for pair in query.split("&"):
        key, sep, value = pair.partition("=")
        if unquote(key) == name:
            return unquote(value) if sep else ""
    return None


def _json_string_list(text: str) -> list | None:
    """Jackson's reading of ``text`` as a List<String>: scalars coerced to strings, null kept; None if not one."""
    try:
        value = json.loads(text)
    except ValueError:
        return None
    if not isinstance(value, list):
        return None
    out: list[str | None] = []
    for item in value:
        if isinstance(item, (list, dict)):
            return None
        out.append(None if item is None else (json.dumps(item) if not isinstance(item, str) else item))
    return out


class SensorServerEmulator:
    """The SensorServer app streaming ``sensors``' events; see the module docstring.

    available: the sensors the emulated phone has (a phone without a magnetometer: ("gyr", "acc")).
    sampling_period_us: the app's "Sampling Rate (Microseconds)" setting (default 200000: 5 Hz).
    accuracy: per kind, the ``SensorEvent.accuracy`` sent (default 3, SENSOR_STATUS_ACCURACY_HIGH).
    http: also serve the app's web page endpoints (/wsport, /sensors) on ``http_port``.
    stream: send the simulated sensors' events (False: only what ``push`` and ``inject`` give,
    for a bench that times each event). ``inject(text)`` queues a raw message for the next send.
    """

    TICK = 0.005  # s of host time between sends

    def __init__(self, sensors: PhoneSensors | None = None, host: str = "127.0.0.1", port: int = 0, *,
                 available=KINDS, sampling_period_us: int = DEFAULT_SAMPLING_PERIOD_US,
                 accuracy: dict[str, int] | None = None, boot_ns: int = 86_400_000_000_000,
                 http: bool = False, http_port: int = 0, stream: bool = True) -> None:
        if not set(available) <= set(KINDS):
            raise ValueError(f"available sensors must come from {KINDS}, got {available!r}")
        self.sensors = sensors or PhoneSensors()
        self.host = host
        self.port = port
        self.available = tuple(available)
        self.sampling_period_us = int(sampling_period_us)
        self.accuracy = {kind: 3 for kind in KINDS} | (accuracy or {})
        self.boot_ns = boot_ns
        self.stream = stream
        self.handshakes = 0  # WebSocket handshakes accepted (every one is)
        self.connections = 0  # subscriptions served
        self.closes: list[tuple[int, str]] = []  # (code, reason) the app closed connections with
        self.sent = 0
        self._open: dict[ServerConnection, tuple[list[str], bool]] = {}  # connection: (kinds, multi)
        self._injected: list[str] = []
        self._lock = threading.Lock()
        self._server: Server | None = None
        self._thread: threading.Thread | None = None
        self._stopping = threading.Event()
        self.http = HttpServer(self._respond_http, host, http_port) if http else None

    # -- lifecycle -----------------------------------------------------------------------
    def start(self) -> SensorServerEmulator:
        self._stopping.clear()
        server = self._server = serve(self._handle, self.host, self.port, compression=None)
        self.port = server.socket.getsockname()[1]
        self._thread = threading.Thread(target=server.serve_forever, daemon=True)
        self._thread.start()
        if self.http is not None:
            self.http.start()
        return self

    def stop(self) -> None:
        """The user stops the server: every connection is closed with 4004 "Server stopped"."""
        self._close_all(4004, "Server stopped")
        self._stopping.set()
        server, self._server = self._server, None
        if server is not None:
            server.shutdown()
        if self._thread is not None:
            self._thread.join(10.0)
        if self.http is not None:
            self.http.stop()

    def kick(self) -> None:
        """The app's user closes the connections (4005)."""
        self._close_all(4005, "Connection closed by the app user")

    def _close_all(self, code: int, reason: str) -> None:
        with self._lock:
            connections = list(self._open)
        for connection in connections:
            self.closes.append((code, reason))
            connection.close(code, reason)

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

    def every(self, kind: str) -> int:
        """Every how many hardware events of ``kind`` one is delivered at the sampling rate setting."""
        return max(1, round(self.sensors.rates[kind] * self.sampling_period_us / 1e6))

    def message(self, kind: str, t: float, xyz, multi: bool = True) -> str:
        """The text SensorServer sends for one event (see the module docstring)."""
        values = ",".join(java_float(v) for v in xyz)
        text = f'{{"values":[{values}],"timestamp":{self.timestamp_ns(t)},"accuracy":{self.accuracy[kind]}'
        return text + (f',"type":"{_TYPE_OF[kind]}"}}' if multi else "}")

    def push(self, kind: str, t: float, xyz) -> int:
        """Send one event now to every connection subscribed to ``kind`` (the latency bench); how many got it."""
        with self._lock:
            targets = [(c, multi) for c, (kinds, multi) in self._open.items() if kind in kinds]
        for connection, multi in targets:
            try:
                connection.send(self.message(kind, t, xyz, multi))
            except ConnectionClosed:
                continue
            self.sent += 1
        return len(targets)

    # -- the WebSocket server ----------------------------------------------------------------
    def _subscribe(self, target: str) -> tuple[tuple[int, str] | None, list[str] | None, bool]:
        """(close code and reason, or None; the kinds subscribed, one entry per listed type; multi)."""
        parts = urlsplit(target)
        path = parts.path.lower()
        if path == "/sensor/connect":
            wanted = _query_parameter(parts.query, "type")
            if wanted is None:
                return (4003, "<type> param required"), None, False
            if not wanted:
                return (4008, "No sensor specified"), None, False
            kind = self._sensor(wanted)
            if kind is None:
                return (4001, f"Sensor of type {wanted} not found"), None, False
            return None, [kind], False
        if path == "/sensors/connect":
            raw = _query_parameter(parts.query, "types")
            if raw is None:
                return (4003, "<Types> parameter required"), None, True
            names = _json_string_list(raw)
            if names is None:
                return (4006, f"Syntax error : {raw} is not valid JSON array"), None, True
            if len(names) == 1:
                return (4007, "At least two sensor types must be specified"), None, True
            if not names:
                return (4008, " No sensor specified"), None, True
            kinds = []
            for name in names:
                kind = None if name is None else self._sensor(name)
                if kind is None:
                    return (4001, f"sensor of type {name} not found"), None, True
                kinds.append(kind)
            return None, kinds, True
        if path == "/touchscreen":
            return None, [], False
        if path == "/gps":
            return (4009, "Location permission required. Please enable it in your device's App Settings."), None, False
        return (4002, "unsupported request"), None, False

    def _sensor(self, string_type: str) -> str | None:
        """The kind of the phone's sensor of ``string_type`` (any case), None if it has none."""
        kind = ANDROID_TYPES.get(string_type.lower())
        return kind if kind in self.available else None

    def _handle(self, connection: ServerConnection) -> None:
        self.handshakes += 1
        target = "" if connection.request is None else connection.request.path
        refusal, kinds, multi = self._subscribe(target)
        if refusal is not None:
            self.closes.append(refusal)
            connection.close(*refusal)
            return
        assert kinds is not None
        self.connections += 1
        with self._lock:
            self._open[connection] = (kinds, multi)
        copies = Counter(kinds)
        every = {kind: self.every(kind) for kind in copies}
        cursor = self.sensors.now()
        try:
            while not self._stopping.wait(self.TICK):
                now = self.sensors.now()
                for t, kind, xyz in self.sensors.events(cursor, now, tuple(copies), every) if self.stream else ():
                    text = self.message(kind, t, xyz, multi)
                    for _ in range(copies[kind]):
                        connection.send(text)
                        self.sent += 1
                cursor = now
                with self._lock:
                    injected, self._injected = self._injected, []
                for message in injected:
                    connection.send(message)
        except ConnectionClosed:
            pass
        finally:
            with self._lock:
                self._open.pop(connection, None)

    # -- the web page's HTTP endpoints ---------------------------------------------------------
    def _respond_http(self, method: str, target: str, body: bytes) -> Reply:
        path = urlsplit(target).path
        if method == "GET" and path == "/wsport":
            return 200, "application/json", json.dumps({"portNo": self.port}).encode(), {}
        if method == "GET" and path == "/sensors":
            listed = [{"name": _SENSOR_NAMES[kind], "type": _TYPE_OF[kind]} for kind in self.available]
            return 200, "application/json", json.dumps(listed).encode(), {}
        return 404, "text/plain", b"Not Found", {}
