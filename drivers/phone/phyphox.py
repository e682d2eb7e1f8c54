"""phyphox (Android / iOS app) as a live Source: polls the phone's remote-access REST API.

With "Allow remote access" on, the phone serves HTTP (port 8080 on Android, 80 on iOS).
Every ``POLL_PERIOD`` seconds this source asks for what is new in each sensor group:

    GET /get?gyr_time=T&gyrX=T|gyr_time&gyrY=T|gyr_time&gyrZ=T|gyr_time&acc_time=T&accX=T|acc_time&...

where T is the last time received of that group (``full`` before any), and reads

    {"buffer": {"gyrX": {"size": 0, "updateMode": "partial", "buffer": [...]}, ...},
     "status": {"session": "...", "measuring": true, ...}}

Buffer names depend on the experiment; the defaults (gyrX/gyrY/gyrZ/gyr_time,
accX/accY/accZ/acc_time, magX/magY/magZ/mag_time) are an experiment with all three sensors;
pass ``gyro=("x", "y", "z", "t")``-style tuples for others. Times are seconds since the
experiment's start. Units: phyphox reports gyro rad/s, "acceleration with g" m/s^2
(gravity included) and magnetometer uT, so nothing is converted. On iOS phyphox is
understood to convert Core Motion's g and sign to Android's m/s^2 convention (a phone lying
flat reads +9.81 on z); that is not verified on a device here: check the sign once with the
phone flat. An experiment built on "linear acceleration" gives acc without gravity: do not
use one for fusion.

Robustness: a response that is not JSON, lacks ``buffer``, or has a group whose buffers are
missing, not lists, or of unequal length counts as ``malformed`` (the group's T does not
advance, so nothing is lost; nor does T ever move back); a ``null`` value (phyphox's NaN) is dropped by the merger as
non-finite. A connection error, HTTP error, garbled HTTP reply or timeout (each request bounded by
``TIMEOUT``) disconnects; polling resumes with exponential backoff and continues from T,
so data recorded meanwhile is fetched on return. A new ``status.session`` (the experiment
was cleared or restarted: its times start again) resets T and rebases the time.
``open_url`` opens a ``phyphox://`` URL (``imutrack.drivers.open_source``).
"""

from __future__ import annotations

import http.client
import json
import math
import threading
import time
import urllib.error
import urllib.request

from ..live import Link, live_status
from ..source import Sink, Source
from ..url import NameList, Option, SourceUrl
from .stream import MAX_AGE, SampleStream, check_address, real

__all__ = ["PhyphoxSource", "DEFAULT_BUFFERS", "URL_OPTIONS", "open_url"]

#: Buffer names per sensor kind: (x, y, z, time).
DEFAULT_BUFFERS = {
    "gyr": ("gyrX", "gyrY", "gyrZ", "gyr_time"),
    "acc": ("accX", "accY", "accZ", "acc_time"),
    "mag": ("magX", "magY", "magZ", "mag_time"),
}
_ORDER = {"acc": 0, "mag": 1, "gyr": 2}  # readings at one instant go before the gyro


class PhyphoxSource(Source):
    """Samples from phyphox remote access at ``host:port``; see the module docstring.

    gyro / acc / mag: buffer names (x, y, z, time) of each sensor; acc or mag None to skip it.
    max_age: s, see SensorMerger.
    """

    kind = "phyphox"
    POLL_PERIOD = 0.05  # s between requests
    TIMEOUT = 2.0  # s, bound of one request
    BACKOFF_MIN = 0.1  # s
    BACKOFF_MAX = 2.0  # s

    def __init__(self, host: str, port: int = 8080, *, gyro=DEFAULT_BUFFERS["gyr"], acc=DEFAULT_BUFFERS["acc"],
                 mag=DEFAULT_BUFFERS["mag"], max_age: float = 0.1) -> None:
        check_address(host, port)
        self.host = host
        self.port = port
        self.buffers: dict[str, tuple[str, str, str, str]] = {}
        for kind, names in (("gyr", gyro), ("acc", acc), ("mag", mag)):
            if names is None and kind != "gyr":
                continue
            names = tuple(names)
            if len(names) != 4 or not all(isinstance(n, str) and n and "&" not in n and "=" not in n for n in names):
                raise ValueError(f"{kind} buffers must be 4 names (x, y, z, time), got {names!r}")
            self.buffers[kind] = names
        self._stream = SampleStream(max_age)
        self._opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        self._after: dict[str, float | None] = dict.fromkeys(self.buffers)
        self.session: str | None = None
        self.measuring: bool | None = None
        self.link = Link(self.BACKOFF_MIN, self.BACKOFF_MAX, name=self.name)
        self.polls = 0
        self.malformed = 0
        self.sessions = 0

    @property
    def name(self) -> str:
        return f"phyphox://{self.host}:{self.port}"

    @property
    def sensors(self) -> frozenset[str]:
        return frozenset(self._stream.flow.seen) or frozenset(self.buffers)

    def request_url(self) -> str:
        """The /get URL of the next poll (T per group: the last time received, or full)."""
        query = []
        for kind, (x, y, z, t) in self.buffers.items():
            after = self._after[kind]
            mark = "full" if after is None else repr(after)
            query.append(f"{t}={mark}")
            query.extend(f"{name}={mark}|{t}" for name in (x, y, z))
        return f"http://{self.host}:{self.port}/get?" + "&".join(query)

    def run(self, sink: Sink, stop: threading.Event) -> None:
        while not stop.is_set():
            started = time.monotonic()
            body = self._fetch()
            if body is None:
                self.link.wait(stop)
                continue
            self._handle(body, sink)
            stop.wait(max(0.0, self.POLL_PERIOD - (time.monotonic() - started)))
        self.link.down()

    def status(self) -> dict:
        return {
            **live_status(self._stream.flow, self.link),
            "url": f"http://{self.host}:{self.port}/get",
            "session": self.session,
            "measuring": self.measuring,
            "polls": self.polls,
            "malformed": self.malformed,
            "sessions": self.sessions,
            **self._stream.stats(),
        }

    # -- polling -------------------------------------------------------------------------
    def _fetch(self) -> bytes | None:
        """The body of one /get, or None (disconnected, error recorded)."""
        link = self.link
        if not link.connected:
            link.attempt()
        try:
            with self._opener.open(self.request_url(), timeout=self.TIMEOUT) as response:
                body = response.read()
        except (urllib.error.URLError, http.client.HTTPException, OSError, ValueError) as exc:  # HTTPError: URLError
            link.fail(f"{self.host}:{self.port}: {getattr(exc, 'reason', None) or exc}")
            return None
        if not link.connected:
            link.up()
        self.polls += 1
        return body

    def _handle(self, body: bytes, sink: Sink) -> None:
        try:
            reply = json.loads(body)
        except (ValueError, RecursionError):
            self.malformed += 1
            return
        buffers = reply.get("buffer") if isinstance(reply, dict) else None
        if not isinstance(buffers, dict):
            self.malformed += 1
            return
        status = reply.get("status")
        if isinstance(status, dict) and self._new_session(status):
            return  # asked with the old session's times: ask again from the start
        events = []
        for kind, names in self.buffers.items():
            columns = [buffers[n].get("buffer") if isinstance(buffers.get(n), dict) else None for n in names]
            lists = [c for c in columns if isinstance(c, list)]
            if len(lists) != len(columns) or len({len(c) for c in lists}) != 1:
                self.malformed += 1
                continue
            xs, ys, zs, ts = lists
            if not ts:
                continue
            last = real(ts[-1])
            if last is None or not math.isfinite(last):
                self.malformed += 1
                continue
            for x, y, z, t in zip(xs, ys, zs, ts):
                xyz = (_number(x), _number(y), _number(z))
                t = _number(t)
                if None in xyz or t is None:
                    self.malformed += 1
                    continue
                events.append((t, _ORDER[kind], kind, xyz))
            after = self._after[kind]
            self._after[kind] = last if after is None else max(after, last)
        events.sort(key=lambda e: (e[0], e[1]))
        for t, _, kind, xyz in events:
            self._stream.event(kind, t, xyz, sink)

    def _new_session(self, status: dict) -> bool:
        """Note ``status``; True when its session replaces a known one (T and time are reset)."""
        measuring = status.get("measuring")
        if isinstance(measuring, bool):
            self.measuring = measuring
        session = status.get("session")
        if not isinstance(session, str) or session == self.session:
            return False
        known, self.session = self.session, session
        if known is None:
            return False
        self.sessions += 1
        self._after = dict.fromkeys(self.buffers)
        self._stream.restart()
        return True


def _number(value) -> float | None:
    """A buffer entry as a float: JSON null (phyphox's NaN) is NaN, a non-number None."""
    if value is None:
        return float("nan")
    return real(value)


#: The options of ``phyphox://`` URLs (see ``open_url``): each sensor's buffers, and max_age.
URL_OPTIONS = (
    Option("gyro", NameList("buffer names (x, y, z, time)", count=4, forbidden="&=")),
    Option("acc", NameList("buffer names (x, y, z, time)", count=4, forbidden="&=", none=True)),
    Option("mag", NameList("buffer names (x, y, z, time)", count=4, forbidden="&=", none=True)),
    MAX_AGE,
)


def open_url(url: SourceUrl) -> PhyphoxSource:
    """``phyphox://HOST[:PORT]?gyro=gyrX,gyrY,gyrZ,gyr_time&acc=none&max_age=0.1`` (port 8080;
    iOS serves on 80). Buffers not named are DEFAULT_BUFFERS."""
    host, port = url.host_port(8080)
    return PhyphoxSource(host, port, **url.options(URL_OPTIONS))
