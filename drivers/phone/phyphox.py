"""phyphox (Android / iOS app) as a live Source: polls the phone's remote-access REST API.

With "Allow remote access" on, the phone serves HTTP (port 8080 on Android, 80 on iOS).
Every ``POLL_PERIOD`` seconds this source asks for what is new in each sensor group:

    GET /get?gyr_time=T&gyrX=T%7Cgyr_time&gyrY=T%7Cgyr_time&gyrZ=T%7Cgyr_time&acc_time=T&...

where T is the last time received of that group, and ``full`` (alone: the app accepts no
``full|...``) for all four buffers of a group before any; the ``|`` separator is sent
percent-encoded, as the app's own web interface does (Android parses the request with
``java.net.URI``, which refuses a raw ``|``). It reads

    {"buffer": {"gyrX": {"size": 0, "updateMode": "partial", "buffer": [...]}, ...},
     "status": {"session": "...", "measuring": true, ...}}

Buffer names depend on the experiment; the defaults (gyrX/gyrY/gyrZ/gyr_time,
accX/accY/accZ/acc_time, magX/magY/magZ/mag_time) are those of phyphox's built-in sensor
experiments (a custom experiment with all three gives marg mode; the built-in
"Gyroscope" experiment gyro mode); pass ``gyro=("x", "y", "z", "t")``-style tuples for others.
A group whose buffers the experiment lacks is left out of the app's replies: it is
reported in ``absent`` (not an error). Times are seconds of experiment time. Units:
phyphox reports gyro rad/s, "acceleration with g" m/s^2 (gravity included) and
magnetometer uT, so nothing is converted. Android writes 8 significant digits
(``1.2345678E3``: times are quantised by about 1e-7 t), iOS full precision; ``null`` is
phyphox's NaN (dropped by the merger as non-finite). On iOS phyphox is understood to
convert Core Motion's g and sign to Android's m/s^2 convention (a phone lying flat reads
+9.81 on z); that is not verified on a device here: check the sign once with the phone
flat. An experiment built on "linear acceleration" gives acc without gravity: do not use
one for fusion.

The phone measures only once started (the play button; ``start=True`` asks it with
``/control?cmd=start`` whenever a reply says it is not measuring, at most every
``START_RETRY`` s); ``measuring`` in the status says which. A clear on the phone stops the
measurement, empties the buffers and restarts experiment time at 0 under the SAME
session id. Android then answers the next /get in full (``updateMode`` "full" to a
request with times); iOS does not, so when the phone measures but nothing new has come
for ``PROBE_AFTER`` s the source asks the gyroscope time buffer's last value: below T (or
none) means the time restarted. Either way (``clears``) T is reset and the time rebased, so
the samples after the clear are delivered from their start. A new ``status.session`` (an
experiment opened anew) does the same (``sessions``).

Robustness: a response that is not JSON, lacks ``buffer``, or has a group whose buffers are
not lists or of unequal length counts as ``malformed`` (the group's T does not advance,
so nothing is lost; nor does T ever move back); an entry that is neither a number nor
null too. A connection error, HTTP error, garbled HTTP reply or timeout (each request
bounded by ``TIMEOUT``) disconnects; polling resumes with exponential backoff and
continues from T, so data recorded meanwhile is fetched on return. ``open_url`` opens a
``phyphox://`` URL (``imutrack.drivers.open_source``).
"""

from __future__ import annotations

import http.client
import json
import math
import threading
import time
import urllib.error
import urllib.request
from urllib.parse import quote

from ..live import Link, live_status
from ..source import Sink, Source
from ..url import BOOLEAN, NameList, Option, SourceUrl
from .stream import MAX_AGE, SampleStream, check_address, real

__all__ = ["PhyphoxSource", "DEFAULT_BUFFERS", "URL_OPTIONS", "open_url"]

#: Buffer names per sensor kind: (x, y, z, time), as phyphox's built-in experiments name them.
DEFAULT_BUFFERS = {
    "gyr": ("gyrX", "gyrY", "gyrZ", "gyr_time"),
    "acc": ("accX", "accY", "accZ", "acc_time"),
    "mag": ("magX", "magY", "magZ", "mag_time"),
}
_ORDER = {"acc": 0, "mag": 1, "gyr": 2}  # readings at one instant go before the gyro
_NAMES = {"gyr": "gyroscope", "acc": "accelerometer", "mag": "magnetometer"}
_ERROR_EXCERPT = 120  # characters of an HTTP error body kept in last_error


class PhyphoxSource(Source):
    """Samples from phyphox remote access at ``host:port``; see the module docstring.

    gyro / acc / mag: buffer names (x, y, z, time) of each sensor; acc or mag None to skip it.
    start: ask the phone to measure whenever it is not. max_age: s, see SensorMerger.
    """

    kind = "phyphox"
    POLL_PERIOD = 0.05  # s between requests
    TIMEOUT = 2.0  # s, bound of one request
    BACKOFF_MIN = 0.1  # s
    BACKOFF_MAX = 2.0  # s
    PROBE_AFTER = 0.5  # s measuring without new gyroscope data before the experiment time is checked
    START_RETRY = 1.0  # s between /control?cmd=start requests

    def __init__(self, host: str, port: int = 8080, *, gyro=DEFAULT_BUFFERS["gyr"], acc=DEFAULT_BUFFERS["acc"],
                 mag=DEFAULT_BUFFERS["mag"], start: bool = False, max_age: float = 0.1) -> None:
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
        self.start = bool(start)
        self._base = f"http://{host}:{port}"
        self._stream = SampleStream(max_age)
        self._opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        self._after: dict[str, float | None] = dict.fromkeys(self.buffers)
        self.session: str | None = None
        self.measuring: bool | None = None
        self.absent: set[str] = set()  # groups the experiment lacks (left out of the replies)
        self.link = Link(self.BACKOFF_MIN, self.BACKOFF_MAX, name=self.name)
        self.polls = 0
        self.malformed = 0
        self.sessions = 0
        self.clears = 0
        self.probes = 0
        self.start_requests = 0
        self._fresh = time.monotonic()  # host time of the last new gyroscope data (or probe)
        self._asked_start = -math.inf  # host time of the last start request

    @property
    def name(self) -> str:
        return f"phyphox://{self.host}:{self.port}"

    @property
    def sensors(self) -> frozenset[str]:
        return frozenset(self._stream.flow.seen) or frozenset(self.buffers) - self.absent

    def request_url(self) -> str:
        """The /get URL of the next poll (per group: after the last time received, or full)."""
        query: list[str] = []
        for kind, (x, y, z, t) in self.buffers.items():
            after = self._after[kind]
            if after is None:
                query.extend(f"{quote(name, safe='')}=full" for name in (t, x, y, z))
                continue
            mark = repr(after)
            query.append(f"{quote(t, safe='')}={mark}")
            query.extend(f"{quote(name, safe='')}={mark}%7C{quote(t, safe='')}" for name in (x, y, z))
        return f"{self._base}/get?" + "&".join(query)

    def run(self, sink: Sink, stop: threading.Event) -> None:
        while not stop.is_set():
            started = time.monotonic()
            body = self._fetch(self.request_url())
            if body is None:
                self.link.wait(stop)
                continue
            self.polls += 1
            self._handle(body, sink)
            now = time.monotonic()
            self._keep_measuring(now)
            self._probe(now)
            stop.wait(max(0.0, self.POLL_PERIOD - (time.monotonic() - started)))
        self.link.down()

    def status(self) -> dict:
        return {
            **live_status(self._stream.flow, self.link),
            "url": f"{self._base}/get",
            "session": self.session,
            "measuring": self.measuring,
            "start": self.start,
            "absent": sorted(self.absent),
            "polls": self.polls,
            "malformed": self.malformed,
            "sessions": self.sessions,
            "clears": self.clears,
            "probes": self.probes,
            "start_requests": self.start_requests,
            **self._stream.stats(),
            "warnings": self.warnings(),
        }

    def warnings(self) -> list[str]:
        """What the user should know or change on the phone, one sentence each."""
        out = []
        if self.measuring is False:
            out.append("the phone is not measuring: press play in phyphox"
                       + (" (asking it to start)" if self.start else ", or add start=true to the source URL"))
        for kind in sorted(self.absent, key=list(self.buffers).index):
            names = ", ".join(self.buffers[kind])
            if kind == "gyr":
                out.append(f"the experiment has no buffers {names}: nothing to track; open an experiment with the "
                           "gyroscope, or name its buffers with gyro=X,Y,Z,TIME")
            else:
                out.append(f"the experiment has no buffers {names}: tracking without the {_NAMES[kind]}")
        return out

    # -- requests ------------------------------------------------------------------------
    def _fetch(self, url: str) -> bytes | None:
        """The body of one GET, or None (disconnected, error recorded)."""
        link = self.link
        if not link.connected:
            link.attempt()
        try:
            with self._opener.open(url, timeout=self.TIMEOUT) as response:
                body = response.read()
        except urllib.error.HTTPError as exc:
            excerpt = exc.read()[:_ERROR_EXCERPT].decode("utf-8", "replace")
            link.fail(f"{self.host}:{self.port}: HTTP {exc.code} {exc.reason}: {excerpt!r}")
            return None
        except (urllib.error.URLError, http.client.HTTPException, OSError, ValueError) as exc:
            link.fail(f"{self.host}:{self.port}: {getattr(exc, 'reason', None) or exc}")
            return None
        if not link.connected:
            link.up()
        return body

    def _keep_measuring(self, now: float) -> None:
        """With ``start``: ask a phone that is not measuring to start (/control?cmd=start)."""
        if self.start and self.measuring is False and now - self._asked_start >= self.START_RETRY:
            self._asked_start = now
            self.start_requests += 1
            self._fetch(f"{self._base}/control?cmd=start")

    def _probe(self, now: float) -> None:
        """Measuring, with nothing new for PROBE_AFTER s: has the experiment time restarted (a clear)?"""
        after = self._after.get("gyr")
        if after is None or not self.measuring or now - self._fresh < self.PROBE_AFTER:
            return
        self._fresh = now
        self.probes += 1
        time_buffer = self.buffers["gyr"][3]
        body = self._fetch(f"{self._base}/get?{quote(time_buffer, safe='')}=")
        if body is None:
            return
        try:
            entry = json.loads(body)["buffer"][time_buffer]["buffer"]
        except (ValueError, RecursionError, KeyError, TypeError):
            return
        last = real(entry[-1]) if isinstance(entry, list) and entry else None
        if last is None or last < after:  # emptied, or the time started again below T
            self.clears += 1
            self._restart()

    def _restart(self) -> None:
        """The experiment's time starts again: ask for everything, rebase the time."""
        self._after = dict.fromkeys(self.buffers)
        self._stream.restart()

    # -- replies -------------------------------------------------------------------------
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
        if any(self._after[kind] is not None and _mode(buffers, names) == "full"
               for kind, names in self.buffers.items()):
            self.clears += 1  # Android's forced full update after a clear: this reply is the new start
            self._restart()
        events = []
        for kind, names in self.buffers.items():
            entries = [buffers.get(n) for n in names]
            if all(e is None for e in entries):
                self.absent.add(kind)
                continue
            self.absent.discard(kind)
            columns: list[list] = [c for c in (e.get("buffer") if isinstance(e, dict) else None for e in entries)
                                   if isinstance(c, list)]
            if len(columns) != len(entries) or len({len(c) for c in columns}) != 1:
                self.malformed += 1
                continue
            last = None
            for x, y, z, t in zip(*columns):
                xyz, t = (_number(x), _number(y), _number(z)), _number(t)
                if None in xyz or t is None:
                    self.malformed += 1
                    continue
                events.append((t, _ORDER[kind], kind, xyz))
                if math.isfinite(t) and (last is None or t > last):
                    last = t
            if last is None:
                continue
            after = self._after[kind]
            self._after[kind] = last if after is None else max(after, last)
            if kind == "gyr" and (after is None or last > after):
                self._fresh = time.monotonic()
        events.sort(key=lambda e: (e[0], e[1]))
        for t, _, kind, xyz in events:
            self._stream.event(kind, t, xyz, sink)

    def _new_session(self, status: dict) -> bool:
        """Note ``status``; True when its session replaces a known one (T and time are reset)."""
        measuring = status.get("measuring")
        if isinstance(measuring, bool):
            self.measuring = measuring
        session = status.get("session")
        if not isinstance(session, (str, int)) or isinstance(session, bool):
            return False
        session = str(session)
        if session == self.session:
            return False
        known, self.session = self.session, session
        if known is None:
            return False
        self.sessions += 1
        self.absent.clear()
        self._restart()
        return True


def _mode(buffers: dict, names) -> str | None:
    """The updateMode the reply gives a group (that of its first buffer present), or None."""
    for name in names:
        entry = buffers.get(name)
        if isinstance(entry, dict):
            return entry.get("updateMode")
    return None


def _number(value) -> float | None:
    """A buffer entry as a float: JSON null (phyphox's NaN) is NaN, a non-number None."""
    if value is None:
        return math.nan
    return real(value)


#: The options of ``phyphox://`` URLs (see ``open_url``): each sensor's buffers, start, and max_age.
URL_OPTIONS = (
    Option("gyro", NameList("buffer names (x, y, z, time)", count=4, forbidden="&=")),
    Option("acc", NameList("buffer names (x, y, z, time)", count=4, forbidden="&=", none=True)),
    Option("mag", NameList("buffer names (x, y, z, time)", count=4, forbidden="&=", none=True)),
    Option("start", BOOLEAN),
    MAX_AGE,
)


def open_url(url: SourceUrl) -> PhyphoxSource:
    """``phyphox://HOST[:PORT]?start=true&gyro=gyrX,gyrY,gyrZ,gyr_time&acc=none&max_age=0.1`` (port
    8080; iOS serves on 80). Buffers not named are DEFAULT_BUFFERS; start: ask the phone to measure."""
    host, port = url.host_port(8080)
    return PhyphoxSource(host, port, **url.options(URL_OPTIONS))
