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
``open_url`` opens a ``sensorserver://`` URL (``imutrack.drivers.open_source``).
"""

from __future__ import annotations

import json
import socket
import threading
from urllib.parse import quote

from websockets.exceptions import WebSocketException
from websockets.sync.client import ClientConnection, connect

from ..live import Link, live_status
from ..source import Sink, Source
from ..url import NameList, Option, SourceUrl
from .merge import KINDS
from .stream import MAX_AGE, SampleStream, check_address, nanoseconds, vector3

__all__ = ["SensorServerSource", "SENSOR_TYPES", "URL_OPTIONS", "open_url", "sensorserver_path"]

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
        check_address(host, port)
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
        self.link = Link(self.BACKOFF_MIN, self.BACKOFF_MAX, name=self.name)
        self.messages = 0
        self.malformed = 0
        self.ignored = 0

    @property
    def name(self) -> str:
        return f"sensorserver://{self.host}:{self.port}"

    @property
    def sensors(self) -> frozenset[str]:
        """Sensors seen so far, or those subscribed to before any sample."""
        return frozenset(self._stream.flow.seen) or self._wanted

    def run(self, sink: Sink, stop: threading.Event) -> None:
        while not stop.is_set():
            ws = self._connect()
            if ws is None:
                self.link.wait(stop)
                continue
            with ws:
                self._receive(ws, sink, stop)
            self.link.down()

    def _receive(self, ws: ClientConnection, sink: Sink, stop: threading.Event) -> None:
        """Handle messages until ``stop`` or the connection is lost."""
        while not stop.is_set():
            try:
                message = ws.recv(timeout=self.RECV_TIMEOUT)
            except TimeoutError:
                continue
            except (WebSocketException, OSError) as exc:
                self.link.fail(f"{self.url} lost: {exc}")
                return
            self._handle(message, sink)

    def status(self) -> dict:
        return {
            **live_status(self._stream.flow, self.link),
            "url": self.url,
            "messages": self.messages,
            "malformed": self.malformed,
            "ignored": self.ignored,
            **self._stream.stats(),
        }

    # -- connection ----------------------------------------------------------------------
    def _connect(self) -> ClientConnection | None:
        """An open connection (status connected), or None with ``last_error`` set.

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
        self.link.up()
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



#: The options of ``sensorserver://`` URLs (see ``open_url``).
URL_OPTIONS = (Option("sensors", NameList("sensor kinds", allowed=KINDS, required=("gyr",))), MAX_AGE)


def open_url(url: SourceUrl) -> SensorServerSource:
    """``sensorserver://HOST[:PORT]?sensors=gyr,acc,mag&max_age=0.1`` (port 8080 by default)."""
    host, port = url.host_port(8080)
    return SensorServerSource(host, port, **url.options(URL_OPTIONS))
