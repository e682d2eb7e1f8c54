"""SensorServer (Android app, umer0586/SensorServer) as a live Source: a WebSocket client of the phone.

The phone runs a WebSocket server (the app's default port is 8080). This source subscribes
to the gyroscope, accelerometer and magnetometer on the multi-sensor endpoint

    ws://HOST:PORT/sensors/connect?types=["android.sensor.gyroscope","android.sensor.accelerometer",...]

(the query URL-encoded; the app refuses this endpoint with fewer than two types, so a
single sensor is asked for on ``/sensor/connect?type=...``) and receives one JSON text
message per sensor event:

    {"values":[x,y,z],"timestamp":<ns since boot>,"accuracy":3,"type":"android.sensor.gyroscope"}

Units are Android ``SensorEvent`` units, which are imutrack's (rad/s, m/s^2 with gravity,
uT; device frame x right, y up the screen, z out of it), so values pass unchanged (they
are Java floats: 7 significant digits); ``timestamp`` (ns since boot, an integer) becomes
seconds relative to the first event of the connection, t = (timestamp - first) / 1e9,
computed in integers. Only the first three entries of ``values`` are read. ``accuracy`` is
Android's SENSOR_STATUS_*: the latest of each sensor is reported, and magnetometer events
marked 0 (UNRELIABLE: the compass needs calibrating) are not used (counted as
``unreliable``). Events become Samples through ``SampleStream`` (gyro-driven, acc/mag
attached within ``max_age``; see merge.py).

The app closes a connection it will not serve with a code of its own
(``SensorWebSocketServer.kt``): 4001 sensor not found, 4002 unsupported request, 4003
parameter missing, 4004 server stopped, 4005 closed by the app's user, 4006 invalid JSON
array, 4007 too few sensors, 4008 no sensor specified, 4009 permission denied. A 4001 for
an optional sensor (magnetometer, accelerometer) drops it from the subscription and
subscribes again at once, reporting it in ``unavailable`` (a phone without a magnetometer
tracks in imu mode). 4004 (the server was stopped in the app) reconnects with the backoff.
Every other code (and 4001 for the gyroscope) would be refused again: it is reported in
``refused`` and tried again only every ``REFUSED_RETRY`` s. A connection closed before it
delivered any event does not reset the backoff (no reconnect storm).

The app samples at 5 Hz unless its "Sampling Rate (Microseconds)" setting is changed
(default 200000): ``warnings`` says so when the gyroscope arrives slower than
``SLOW_RATE_HZ``.

Robustness: a message that is not JSON, not an object, lacks ``values``/``timestamp``/
``type`` (multi-sensor endpoint), or has wrong types, counts as ``malformed``; an unknown
``type`` as ``ignored``; neither raises. ``recv`` waits at most ``RECV_TIMEOUT`` so ``run``
returns promptly after ``stop``. When the phone goes away (connection closed or refused,
timeouts, or keepalive pings unanswered for ``PING_TIMEOUT`` s: a phone that left the Wi-Fi
without closing) the source is disconnected and reconnects with exponential backoff
(``BACKOFF_MIN`` .. ``BACKOFF_MAX`` s); each reconnect restarts the merger and rebases the
time guard. ``open_url`` opens a ``sensorserver://`` URL (``imutrack.drivers.open_source``).
"""

from __future__ import annotations

import json
import re
import socket
import threading
from urllib.parse import quote

from websockets.exceptions import ConnectionClosed, WebSocketException
from websockets.sync.client import ClientConnection, connect

from ..live import Link, live_status
from ..source import Sink, Source
from ..url import NameList, Option, SourceUrl
from .merge import KINDS
from .stream import MAX_AGE, SampleStream, check_address, nanoseconds, vector3

__all__ = ["SensorServerSource", "SENSOR_TYPES", "CLOSE_CODES", "URL_OPTIONS", "open_url", "sensorserver_path"]

#: Android sensor type strings -> imutrack event kinds.
SENSOR_TYPES = {
    "android.sensor.gyroscope": "gyr",
    "android.sensor.accelerometer": "acc",
    "android.sensor.magnetic_field": "mag",
}
_TYPE_OF = {kind: name for name, kind in SENSOR_TYPES.items()}
_NAMES = {"gyr": "gyroscope", "acc": "accelerometer", "mag": "magnetometer"}

#: SensorServer's close codes (SensorWebSocketServer.kt), as the source reports them.
CLOSE_CODES = {
    4001: "sensor not found",
    4002: "unsupported request",
    4003: "parameter missing",
    4004: "server stopped",
    4005: "connection closed by the app's user",
    4006: "invalid JSON array",
    4007: "too few sensors",
    4008: "no sensor specified",
    4009: "permission denied",
}
_TRANSIENT = frozenset({4004})  # the server comes back when the user starts it again
_NOT_FOUND = re.compile(r"type\s+(\S+)\s+not\s+found", re.IGNORECASE)
_UNRELIABLE = 0  # SensorManager.SENSOR_STATUS_UNRELIABLE


def sensorserver_path(types=tuple(SENSOR_TYPES)) -> str:
    """The endpoint path subscribing to ``types`` (Android type strings): the multi-sensor endpoint
    with its ``types`` query (a JSON list, URL-encoded) for two or more, the single-sensor one for one."""
    types = list(types)
    if len(types) == 1:
        return "/sensor/connect?type=" + quote(types[0], safe="")
    return "/sensors/connect?types=" + quote(json.dumps(types, separators=(",", ":")), safe="")


class SensorServerSource(Source):
    """Samples from the SensorServer app on an Android phone at ``host:port``; see the module docstring.

    sensors: which of "gyr", "acc", "mag" to subscribe to ("gyr" required).
    max_age: s, largest gap between a gyro event and the acc/mag reading attached to it.
    """

    kind = "sensorserver"
    RECV_TIMEOUT = 0.1  # s, bound of one recv call
    OPEN_TIMEOUT = 3.0  # s, bound of the connection handshake
    BACKOFF_MIN = 0.1  # s
    BACKOFF_MAX = 2.0  # s
    REFUSED_RETRY = 30.0  # s between tries after a refusal that would be repeated (4002-4009 but 4004)
    PING_INTERVAL = 5.0  # s between keepalive pings: a phone gone without closing (Wi-Fi lost) ...
    PING_TIMEOUT = 5.0  # s ... is declared lost this long after an unanswered ping
    SLOW_RATE_HZ = 20.0  # a gyroscope slower than this is the app's default rate: warned about

    def __init__(self, host: str, port: int = 8080, *, sensors=("gyr", "acc", "mag"), max_age: float = 0.1) -> None:
        check_address(host, port)
        wanted = frozenset(sensors)
        if "gyr" not in wanted or not wanted <= set(SENSOR_TYPES.values()):
            raise ValueError(f"sensors must include 'gyr' and come from gyr, acc, mag; got {sorted(wanted)}")
        self.host = host
        self.port = port
        self._wanted = wanted
        self._subscribed = [k for k in KINDS if k in wanted]  # in SENSOR_TYPES order: the gyro first
        self._netloc = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"  # an IPv6 literal in brackets
        self.url = self._subscription_url()
        self._stream = SampleStream(max_age)
        self._ns0: int | None = None
        self.link = Link(self.BACKOFF_MIN, self.BACKOFF_MAX, name=self.name)
        self.messages = 0
        self.malformed = 0
        self.ignored = 0
        self.unreliable = 0
        self.unavailable: set[str] = set()  # sensors the phone said it lacks (4001)
        self.accuracy: dict[str, int] = {}  # the latest SENSOR_STATUS_* of each sensor
        self.close: dict | None = None  # the phone's last close: {"code", "meaning", "reason"}
        self.refused: str | None = None  # a refusal that would be repeated, while it lasts

    @property
    def name(self) -> str:
        return f"sensorserver://{self.host}:{self.port}"

    @property
    def sensors(self) -> frozenset[str]:
        """Sensors seen so far, or those subscribed to before any sample."""
        return frozenset(self._stream.flow.seen) or frozenset(self._subscribed)

    def _subscription_url(self) -> str:
        return f"ws://{self._netloc}{sensorserver_path(_TYPE_OF[k] for k in self._subscribed)}"

    def run(self, sink: Sink, stop: threading.Event) -> None:
        while not stop.is_set():
            ws = self._connect()
            if ws is None:
                self.link.wait(stop)
                continue
            with ws:
                closed = self._receive(ws, sink, stop)
            self.link.down()
            if stop.is_set():
                break
            if closed is None:  # lost: try again after the backoff (reset only if it had delivered)
                self.link.wait(stop)
            elif not self._resubscribe(*closed):
                self.link.wait(stop, self.REFUSED_RETRY if self.refused else 0.0)

    def _receive(self, ws: ClientConnection, sink: Sink, stop: threading.Event) -> tuple[int, str] | None:
        """Handle messages until ``stop`` or the connection ends: (code, reason) when the phone
        closed it with a close frame, None when it was lost (or stopped)."""
        while not stop.is_set():
            try:
                message = ws.recv(timeout=self.RECV_TIMEOUT)
            except TimeoutError:
                continue
            except ConnectionClosed as exc:
                frame = exc.rcvd
                if frame is None:
                    self.link.fail(f"{self.url} lost: {exc}")
                    return None
                meaning = CLOSE_CODES.get(frame.code, "closed")
                self.close = {"code": frame.code, "meaning": meaning, "reason": frame.reason}
                self.link.fail(f"{self.url} closed by the phone: {frame.code} ({meaning}) {frame.reason}".rstrip())
                return frame.code, frame.reason
            except (WebSocketException, OSError) as exc:
                self.link.fail(f"{self.url} lost: {exc}")
                return None
            self._handle(message, sink)
        return None

    def _resubscribe(self, code: int, reason: str) -> bool:
        """After the phone closed the connection with ``code``: True to try again at once (an optional
        sensor the phone lacks was dropped), else False (``refused`` set when a retry would be refused)."""
        if code == 4001:
            found = _NOT_FOUND.search(reason)
            kind = SENSOR_TYPES.get(found.group(1).lower()) if found else None
            if kind is not None and kind != "gyr" and kind in self._subscribed:
                self._subscribed.remove(kind)
                self.unavailable.add(kind)
                self.url = self._subscription_url()
                return True
        if 4001 <= code <= 4009 and code not in _TRANSIENT:
            self.refused = (f"{code} ({CLOSE_CODES[code]}) {reason}: SensorServer refuses this subscription; "
                            f"trying again every {self.REFUSED_RETRY:g} s")
        return False

    def status(self) -> dict:
        return {
            **live_status(self._stream.flow, self.link),
            "url": self.url,
            "subscribed": list(self._subscribed),
            "unavailable": sorted(self.unavailable),
            "refused": self.refused,
            "close": self.close,
            "accuracy": dict(self.accuracy),
            "messages": self.messages,
            "malformed": self.malformed,
            "ignored": self.ignored,
            "unreliable": self.unreliable,
            **self._stream.stats(),
            "warnings": self.warnings(),
        }

    def warnings(self) -> list[str]:
        """What the user should know or change on the phone, one sentence each."""
        out = []
        period = self._stream.guard.period
        if period is not None and period > 1.0 / self.SLOW_RATE_HZ:
            out.append(f"the gyroscope arrives at {1.0 / period:.1f} Hz: SensorServer samples at 5 Hz unless its "
                       "setting 'Sampling Rate (Microseconds)' is changed (default 200000); set it to 5000 "
                       "(200 Hz) and restart the server in the app")
        for kind in sorted(self.unavailable):
            out.append(f"the phone has no {_NAMES[kind]} ({_TYPE_OF[kind]}: SensorServer closed with 4001): "
                       "tracking without it")
        if self.accuracy.get("mag") == _UNRELIABLE:
            out.append("the magnetometer reports accuracy 0 (unreliable): its readings are not used until it is "
                       "calibrated (move the phone in a figure 8)")
        if self.refused:
            out.append(self.refused)
        return out

    # -- connection ----------------------------------------------------------------------
    def _connect(self) -> ClientConnection | None:
        """An open connection (connected, not yet proven), or None with ``last_error`` set.

        The TCP socket is opened here, so no proxy from the environment is used (the phone
        is on the local network) and the connect is bounded by ``OPEN_TIMEOUT``.
        """
        self.link.attempt()
        sock = None
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.OPEN_TIMEOUT)
            ws = connect(self.url, sock=sock, open_timeout=self.OPEN_TIMEOUT, close_timeout=1.0, compression=None,
                         ping_interval=self.PING_INTERVAL, ping_timeout=self.PING_TIMEOUT)
        except (WebSocketException, OSError) as exc:  # TimeoutError is an OSError
            if sock is not None:
                sock.close()
            self.link.fail(f"cannot connect to {self.url}: {exc}")
            return None
        self.link.up(proven=False)  # the app accepts every handshake, then may close at once
        self._stream.restart()
        self._ns0 = None
        return ws

    # -- messages ------------------------------------------------------------------------
    def _handle(self, message, sink: Sink) -> None:
        self.messages += 1
        try:
            event = json.loads(message)
        except (ValueError, RecursionError):  # UnicodeDecodeError is a ValueError
            self.malformed += 1
            return
        if not isinstance(event, dict):
            self.malformed += 1
            return
        xyz = vector3(event.get("values"))
        ns = nanoseconds(event.get("timestamp"))
        sensor_type = event.get("type")
        if sensor_type is None and len(self._subscribed) == 1:  # the single-sensor endpoint sends no type
            sensor_type = _TYPE_OF[self._subscribed[0]]
        if not isinstance(sensor_type, str) or xyz is None or ns is None:
            self.malformed += 1
            return
        kind = SENSOR_TYPES.get(sensor_type)
        if kind is None or kind not in self._subscribed:
            self.ignored += 1
            return
        self.link.working()
        self.refused = None
        accuracy = event.get("accuracy")
        if isinstance(accuracy, int):
            self.accuracy[kind] = accuracy
            if accuracy == _UNRELIABLE and kind == "mag":
                self.unreliable += 1
                return
        if self._ns0 is None:
            self._ns0 = ns
        self._stream.event(kind, (ns - self._ns0) / 1e9, xyz, sink)


#: The options of ``sensorserver://`` URLs (see ``open_url``).
URL_OPTIONS = (Option("sensors", NameList("sensor kinds", allowed=KINDS, required=("gyr",))), MAX_AGE)


def open_url(url: SourceUrl) -> SensorServerSource:
    """``sensorserver://HOST[:PORT]?sensors=gyr,acc,mag&max_age=0.1`` (port 8080 by default)."""
    host, port = url.host_port(8080)
    return SensorServerSource(host, port, **url.options(URL_OPTIONS))
