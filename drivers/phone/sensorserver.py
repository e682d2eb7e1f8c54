"""SensorServer (Android app) as a live Source: a WebSocket client of the phone.

The phone runs a WebSocket server (the app's default port is 8080). This source
connects to the multi-sensor endpoint

    ws://HOST:PORT/sensors/connect?types=["android.sensor.gyroscope","android.sensor.accelerometer","android.sensor.magnetic_field"]

(the query URL-encoded) and receives one JSON text message per sensor event:

    {"values":[x,y,z],"timestamp":<ns since boot>,"accuracy":3,"type":"android.sensor.gyroscope"}

Units are Android ``SensorEvent`` units, which are imutrack's (rad/s, m/s^2 with gravity,
uT; device frame x right, y up the screen, z out of it), so values pass unchanged;
``timestamp`` (ns since boot, an integer) becomes seconds relative to the first event of
the connection, t = (timestamp - first) / 1e9, computed in integers so no precision is
lost. Only the first three entries of ``values`` are read. Events become Samples through
``SampleStream`` (gyro-driven, acc/mag attached within ``max_age``; see merge.py).

Robustness: a message that is not JSON, not an object, lacks ``values``/``timestamp``/
``type``, or has wrong types, counts as ``malformed``; an unknown ``type`` as ``ignored``;
neither raises. ``recv`` waits at most ``RECV_TIMEOUT`` so ``run`` returns promptly after
``stop``. When the phone goes away (connection closed or refused, timeouts, or keepalive
pings unanswered for ``PING_TIMEOUT`` s: a phone that left the Wi-Fi without closing) the source
is disconnected and reconnects with exponential backoff (``BACKOFF_MIN`` ..
``BACKOFF_MAX`` s); each reconnect restarts the merger and rebases the time guard.
"""

from __future__ import annotations

import json
import socket
import threading
from urllib.parse import quote

from websockets.exceptions import WebSocketException
from websockets.sync.client import ClientConnection, connect

from ..source import Sink, Source
from ..backoff import Backoff
from .stream import SampleStream, nanoseconds, vector3

__all__ = ["SensorServerSource", "SENSOR_TYPES", "sensorserver_path"]

#: Android sensor type strings -> imutrack event kinds.
SENSOR_TYPES = {
    "android.sensor.gyroscope": "gyr",
    "android.sensor.accelerometer": "acc",
    "android.sensor.magnetic_field": "mag",
}


def sensorserver_path(types=tuple(SENSOR_TYPES)) -> str:
    """The multi-sensor endpoint path with its ``types`` query (a JSON list, URL-encoded)."""
    return "/sensors/connect?types=" + quote(json.dumps(list(types), separators=(",", ":")), safe="")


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
    PING_INTERVAL = 5.0  # s between keepalive pings: a phone gone without closing (Wi-Fi lost) ...
    PING_TIMEOUT = 5.0  # s ... is declared lost this long after an unanswered ping

    def __init__(self, host: str, port: int = 8080, *, sensors=("gyr", "acc", "mag"), max_age: float = 0.1) -> None:
        if not isinstance(port, int) or isinstance(port, bool) or not 0 < port < 65536:
            raise ValueError(f"port must be an integer in 1..65535, got {port!r}")
        if not host:
            raise ValueError("host must be given (the phone's address)")
        wanted = frozenset(sensors)
        if "gyr" not in wanted or not wanted <= set(SENSOR_TYPES.values()):
            raise ValueError(f"sensors must include 'gyr' and come from gyr, acc, mag; got {sorted(wanted)}")
        self.host = host
        self.port = port
        types = [t for t, k in SENSOR_TYPES.items() if k in wanted]
        netloc = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"  # an IPv6 literal in brackets
        self.url = f"ws://{netloc}{sensorserver_path(types)}"
        self._wanted = wanted
        self._stream = SampleStream(max_age)
        self._ns0: int | None = None
        self.connected = False
        self.connect_attempts = 0
        self.reconnects = 0
        self.reconnect_attempts = 0
        self.messages = 0
        self.malformed = 0
        self.ignored = 0
        self.last_error: str | None = None
        self._lost = False

    @property
    def name(self) -> str:
        return f"sensorserver://{self.host}:{self.port}"

    @property
    def sensors(self) -> frozenset[str]:
        """Sensors seen so far, or those subscribed to before any sample."""
        return frozenset(self._stream.seen) or self._wanted

    def run(self, sink: Sink, stop: threading.Event) -> None:
        backoff = Backoff(self.BACKOFF_MIN, self.BACKOFF_MAX)
        while not stop.is_set():
            ws = self._connect()
            if ws is None:
                backoff.wait(stop)
                continue
            backoff.reset()
            with ws:
                self._receive(ws, sink, stop)
            self.connected = False

    def _receive(self, ws: ClientConnection, sink: Sink, stop: threading.Event) -> None:
        """Handle messages until ``stop`` or the connection is lost."""
        while not stop.is_set():
            try:
                message = ws.recv(timeout=self.RECV_TIMEOUT)
            except TimeoutError:
                continue
            except (WebSocketException, OSError) as exc:
                self.last_error = f"{self.url} lost: {exc}"
                self._lost = True
                return
            self._handle(message, sink)

    def status(self) -> dict:
        return {
            "live": self.connected and self._stream.live(),
            "connected": self.connected,
            "url": self.url,
            "messages": self.messages,
            "malformed": self.malformed,
            "ignored": self.ignored,
            **self._stream.stats(),
            "reconnects": self.reconnects,
            "reconnect_attempts": self.reconnect_attempts,
            "last_error": self.last_error,
        }

    # -- connection ----------------------------------------------------------------------
    def _connect(self) -> ClientConnection | None:
        """An open connection (status connected), or None with ``last_error`` set.

        The TCP socket is opened here, so no proxy from the environment is used (the phone
        is on the local network) and the connect is bounded by ``OPEN_TIMEOUT``.
        """
        if self.connect_attempts:
            self.reconnect_attempts += 1
        self.connect_attempts += 1
        sock = None
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.OPEN_TIMEOUT)
            ws = connect(self.url, sock=sock, open_timeout=self.OPEN_TIMEOUT, close_timeout=1.0, compression=None,
                         ping_interval=self.PING_INTERVAL, ping_timeout=self.PING_TIMEOUT)
        except (WebSocketException, OSError) as exc:  # TimeoutError is an OSError
            if sock is not None:
                sock.close()
            self.last_error = f"cannot connect to {self.url}: {exc}"
            return None
        if self._lost:
            self.reconnects += 1
        self._stream.restart()
        self._ns0 = None
        self.connected = True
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
        sensor_type = event.get("type")
        xyz = vector3(event.get("values"))
        ns = nanoseconds(event.get("timestamp"))
        if not isinstance(sensor_type, str) or xyz is None or ns is None:
            self.malformed += 1
            return
        kind = SENSOR_TYPES.get(sensor_type)
        if kind is None or kind not in self._wanted:
            self.ignored += 1
            return
        if self._ns0 is None:
            self._ns0 = ns
        self._stream.event(kind, (ns - self._ns0) / 1e9, xyz, sink)

