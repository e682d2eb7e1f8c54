"""phyphox's remote access emulated, as the Android and the iOS app serve it.

An experiment records the phone's sensors into buffers named as phyphox's built-in
experiments name them (``gyroscope.phyphox``, ``accelerometer.phyphox``,
``magnetometer.phyphox`` of phyphox-experiments: ``gyrX gyrY gyrZ gyr gyr_time``,
``accX accY accZ acc acc_time``, ``magX magY magZ mag mag_time``; ``experiment`` picks the
sensors it has, so a built-in single-sensor experiment is ``experiment=("gyr",)``).

Experiment time (phyphox-android ``ExperimentTimeReference.java``): it runs only while
measuring; a stop pauses it and a start resumes it where it stopped; a clear stops the
measurement, empties the buffers and resets it, so the next start begins again at 0. The
app does not measure until started (``start_measuring()``: the play button, or
``/control?cmd=start``).

Android (phyphox-android ``RemoteServer.java`` on JLHTTP 2.5, ``net.freeutils.httpserver``;
the app links JLHTTP 3.1, whose source is not in the stored copies: 2.5's request handling
is followed):

* the request target is parsed with ``java.net.URI``: a character outside RFC 2396 (a raw
  ``|``, a space, ``"``, ...) or a bad ``%`` escape is a 400 "Invalid request: invalid URI"
  (``HTTPServer.Request.readRequestLine``), answered with ``Connection: close``;
* the query's pairs are split at ``&`` and the first ``=``, each URL-decoded and trimmed
  (``HTTPServer.parseParamsList``), kept in order, duplicates included;
* ``/get``, ``parseBufferRequest``: an empty value asks for the last value (``single``);
  exactly ``full`` (or any value after a clear, see below) for the whole buffer; anything
  else is ``T`` or ``T|REF`` parsed with ``Double.valueOf`` (so ``full|REF`` throws:
  the handler's exception is a 500 "Error processing request", and the forced full update
  is not consumed), then nudged up by ``10^floor(log10(T / 1e7))`` ("We only offer 8-digit
  precision"); the reply holds the values whose REF value is not <= the threshold;
* a buffer the experiment lacks is left out of the reply (``if (db == null) continue``);
* numbers are written by ``DecimalFormat("0.#######E0")`` in English: 8 significant
  digits, e.g. ``1.2345678E3`` (Android's DecimalFormat is ICU's, which rounds the shortest
  decimal form half-even: ``android_number``); NaN and infinities are ``null``;
* after ``clearData()`` (``Experiment.java``) ``forceFullUpdate`` makes the next /get
  with parameters answer every buffer in full (the session id does not change);
* ``status``: ``session`` (6 hex digits, kept for the app's lifetime), ``measuring``,
  ``timedRun``, ``countDown``;
* ``/control?cmd=start|stop|clear`` -> ``{"result": true}``.

iOS (phyphox-ios ``ExperimentWebServer.swift`` on GCDWebServer, ``Constants.swift``'s
``queryDictionary``; default port 80, 8080 when 80 is taken):

* a target ``CFHTTPMessageCopyRequestURL`` cannot parse gives a 500
  (``GCDWebServerConnection.m``; CFURL's character rules are taken to be RFC 2396's, not
  verified on a device); no query, or one whose percent-decoding fails, a 400;
* the WHOLE query is percent-decoded first, then split at ``&`` and ``=`` into a
  dictionary (the last duplicate wins, the order is lost);
* ``full`` gives the whole buffer; otherwise the part before ``|`` is read with Swift's
  ``Double()`` (a word such as ``full`` reads as -inf: everything), nudged as on Android;
  a REF the experiment lacks is a 400;
* a clear sets ``forceFullUpdate``, which only changes a request whose value is the word
  ``partial``: a client asking with a time gets no full update after a clear;
* numbers are JSONSerialization's (full double precision), NaN ``null``; ``session`` is a
  decimal number, new each time the web server starts.
"""

from __future__ import annotations

import json
import math
import re
import secrets
import threading
from decimal import ROUND_HALF_EVEN, Decimal
from urllib.parse import unquote, unquote_to_bytes, urlsplit

import numpy as np

from .http import HttpServer, Reply
from .sensors import KINDS, PhoneSensors

__all__ = ["PhyphoxEmulator", "PLATFORMS", "buffer_names", "android_number", "strict_uri"]

PLATFORMS = ("android", "ios")
_PREFIX = {"gyr": "gyr", "acc": "acc", "mag": "mag"}
# RFC 2396 as java.net.URI applies it: unreserved, reserved (with [ ]) and escapes; "other"
# (non-ASCII, not a control or space) is allowed too.
_URI_CHARS = frozenset("abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ0123456789-_.!~*'();/?:@&=+$,[]#")
_ESCAPE = re.compile(r"%(?![0-9A-Fa-f]{2})")
_JAVA_DOUBLE = re.compile(r"[+-]?(NaN|Infinity|(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?)[fFdD]?")
_SWIFT_DOUBLE = re.compile(r"[+-]?(inf|infinity|nan|(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?)", re.IGNORECASE)


def buffer_names(kind: str) -> tuple[str, str, str, str, str]:
    """The buffers of sensor ``kind`` in phyphox's built-in experiments: x, y, z, abs, time."""
    p = _PREFIX[kind]
    return f"{p}X", f"{p}Y", f"{p}Z", p, f"{p}_time"


def strict_uri(target: str) -> bool:
    """True when ``java.net.URI`` parses ``target`` (RFC 2396 characters, well-formed escapes)."""
    return not _ESCAPE.search(target) and all(c in _URI_CHARS or c == "%" or ord(c) > 127 for c in target)


def android_number(value: float) -> str:
    """``value`` as phyphox-android writes it: DecimalFormat "0.#######E0" (ICU: the shortest
    decimal form rounded half-even to 8 significant digits), e.g. 1234.56789 -> "1.2345679E3"."""
    if value == 0.0:
        return "-0E0" if math.copysign(1.0, value) < 0 else "0E0"
    d = Decimal(repr(value))
    _, digits, exponent = d.as_tuple()
    e = len(digits) + int(exponent) - 1
    mantissa = d.scaleb(-e).quantize(Decimal("1.0000000"), ROUND_HALF_EVEN)
    if abs(mantissa) >= 10:  # 9.99999999 rounded up
        mantissa, e = (mantissa / 10).quantize(Decimal("1.0000000"), ROUND_HALF_EVEN), e + 1
    text = format(mantissa, "f").rstrip("0").rstrip(".")
    return f"{text}E{e}"


def _nudged(threshold: float) -> float:
    """threshold + 10^floor(log10(threshold / 1e7)) with Java's / Swift's IEEE semantics."""
    x = threshold / 1e7
    if math.isnan(x) or x < 0:
        return math.nan  # log10 of a negative number is NaN, and so is the sum
    if x == 0:
        return threshold  # log10(0) = -inf, 10^-inf = 0
    if math.isinf(x):
        return threshold
    return threshold + 10.0 ** math.floor(math.log10(x))


class PhyphoxEmulator:
    """phyphox's remote access for an experiment recording ``sensors``; see the module docstring.

    platform: "android" or "ios". experiment: the sensors the experiment records.
    measuring: start measuring at once (the user pressed play before anything else).
    ``inject(body)`` makes the next /get answer ``body`` (bytes, status 200) instead.
    """

    def __init__(self, sensors: PhoneSensors | None = None, host: str = "127.0.0.1", port: int = 0, *,
                 platform: str = "android", experiment=KINDS, measuring: bool = False) -> None:
        if platform not in PLATFORMS:
            raise ValueError(f"platform must be 'android' or 'ios', got {platform!r}")
        if not experiment or not set(experiment) <= set(KINDS):
            raise ValueError(f"experiment sensors must come from {KINDS}, got {experiment!r}")
        self.sensors = sensors or PhoneSensors()
        self.platform = platform
        self.requests = 0
        self.refused: list[tuple[int, str]] = []  # (status, target) of error replies
        self.controls: list[str] = []  # /control commands received
        self._lock = threading.Lock()  # the app's dataLock
        self._injected: list[bytes] = []
        self._http = HttpServer(self._respond, host, port)
        self.open_experiment(experiment)
        if measuring:
            self.start_measuring()

    # -- the phone -------------------------------------------------------------------------
    @property
    def port(self) -> int:
        return self._http.port

    def start(self) -> PhyphoxEmulator:
        """Start serving (remote access on; again after ``stop``: the phone came back)."""
        self._http.start()
        return self

    def stop(self) -> None:
        """Stop serving (the phone left the network; the experiment goes on)."""
        self._http.stop()

    def open_experiment(self, experiment=KINDS) -> None:
        """Open an experiment (a new remote session: new session id, empty buffers, not measuring)."""
        with self._lock:
            self.experiment = tuple(experiment)
            # RemoteServer(...): String.format("%06x", System.nanoTime() & 0xffffff);
            # ExperimentWebServer.start(): String(Int64(CFAbsoluteTimeGetCurrent()*1e9) & 0xffffff)
            bits = secrets.randbits(24)
            self.session = f"{bits:06x}" if self.platform == "android" else str(bits)
            self._runs: list[list] = []  # [phone time of start, phone time of stop or None, experiment time at start]
            self.force_full = False

    @property
    def measuring(self) -> bool:
        return bool(self._runs) and self._runs[-1][1] is None

    def start_measuring(self) -> None:
        """The play button: experiment time resumes where it stopped (0 after a clear)."""
        with self._lock:
            if not self.measuring:
                self._runs.append([self.sensors.now(), None, self._experiment_time()])

    def stop_measuring(self) -> None:
        """The pause button: experiment time stops."""
        with self._lock:
            if self.measuring:
                self._runs[-1][1] = self.sensors.now()

    def clear(self) -> None:
        """The clear button (``clearData``): stop, empty the buffers, restart time at 0, force a full update."""
        with self._lock:
            if self.measuring:
                self._runs[-1][1] = self.sensors.now()
            self._runs = []
            self.force_full = True

    def experiment_time(self) -> float:
        """The experiment time (s) now."""
        with self._lock:
            return self._experiment_time()

    def _experiment_time(self, now: float | None = None) -> float:
        if not self._runs:
            return 0.0
        s0, s1, e0 = self._runs[-1]
        end = (self.sensors.now() if now is None else now) if s1 is None else s1
        return e0 + (end - s0)

    def buffers(self, now: float | None = None) -> dict[str, np.ndarray]:
        """Every buffer of the experiment at phone time ``now`` (default: now): name -> values."""
        now = self.sensors.now() if now is None else now
        out = {}
        for kind in self.experiment:
            times, values = [np.empty(0)], [np.empty((0, 3))]
            for s0, s1, e0 in self._runs:
                t, v, _ = self.sensors.series(kind, s0, now if s1 is None else s1)
                times.append(e0 + (t - s0))
                values.append(v)
            t, v = np.concatenate(times), np.concatenate(values)
            x, y, z, magnitude, time_name = buffer_names(kind)
            out.update({x: v[:, 0], y: v[:, 1], z: v[:, 2], magnitude: np.linalg.norm(v, axis=1), time_name: t})
        return out

    def inject(self, body: bytes) -> None:
        with self._lock:
            self._injected.append(body)

    @property
    def pending(self) -> int:
        """Injected replies not served yet."""
        with self._lock:
            return len(self._injected)

    # -- HTTP --------------------------------------------------------------------------------
    def _respond(self, method: str, target: str, body: bytes) -> Reply:
        self.requests += 1
        reply = self._android(target) if self.platform == "android" else self._ios(target)
        if reply[0] != 200:
            self.refused.append((reply[0], target))
        return reply

    def _take_injected(self) -> bytes | None:
        with self._lock:
            return self._injected.pop(0) if self._injected else None

    # Android: JLHTTP + RemoteServer.java
    def _android(self, target: str) -> Reply:
        if not strict_uri(target):
            return _jlhttp_error(400, f"Invalid request: invalid URI: Illegal character in {target}")
        parts = urlsplit(target)
        params = [(unquote(n.replace("+", " ")).strip(), unquote(v.replace("+", " ")).strip())
                  for n, _, v in (p.partition("=") for p in parts.query.split("&") if parts.query)]
        params = [(n, v) for n, v in params if n]
        path = parts.path.rstrip("/")
        if path == "/get":
            injected = self._take_injected()
            if injected is not None:
                return 200, "application/json", injected, {}
            try:
                return 200, "application/json", self._android_get(params).encode(), {}
            except ValueError as exc:  # NumberFormatException, NullPointerException
                return _jlhttp_error(500, f"Error processing request: {exc}")
        if path == "/control":
            return 200, "application/json", self._control(dict(reversed(params)).get("cmd"), '{"result": %s}'), {}
        return 200, "text/html", b"<!DOCTYPE html><html><title>phyphox</title></html>", {}

    def _android_get(self, params: list[tuple[str, str]]) -> str:
        requests = []
        for name, value in params:  # parseBufferRequest
            reference = ""
            if not value:
                threshold = math.nan
            elif value == "full" or self.force_full:
                threshold = -math.inf
            else:
                number, bar, reference = value.partition("|")
                threshold = _nudged(_java_double(number))
            requests.append((name, threshold, reference))
        if params:
            self.force_full = False
        with self._lock:
            data = self.buffers()
            texts = []
            for name, threshold, reference in requests:
                values = data.get(name)
                if values is None:
                    continue  # a buffer the experiment lacks is left out
                mode = "single" if math.isnan(threshold) else ("full" if math.isinf(threshold) else "partial")
                if mode == "single":
                    shown = values[-1:] if len(values) else np.array([math.nan])
                else:
                    ref = values if not reference else data.get(reference)
                    if ref is None:
                        raise ValueError("null")  # buildBuffer: NullPointerException
                    n = min(len(values), len(ref))
                    shown = values[:n][~(ref[:n] <= threshold)]
                numbers = ",".join(android_number(float(v)) if math.isfinite(v) else "null" for v in shown)
                texts.append(f'"{name}":{{"size":0,"updateMode":"{mode}", "buffer":[{numbers}]}}')
            measuring = "true" if self.measuring else "false"
        return ('{"buffer":{\n' + ",\n".join(texts) + '\n},\n"status":{\n"session":"' + self.session
                + '", "measuring":' + measuring + ', "timedRun":false, "countDown":0\n}\n}\n')

    # iOS: GCDWebServer + ExperimentWebServer.swift
    def _ios(self, target: str) -> Reply:
        if "[" in target or "]" in target or not strict_uri(target):
            return 500, "text/html", b"", {}  # CFURL: no URL, GCDWebServerConnection aborts with 500
        parts = urlsplit(target)
        if parts.path == "/get":
            injected = self._take_injected()
            if injected is not None:
                return 200, "application/json", injected, {}
            if "?" not in target:
                return 400, "text/html", b"", {}
            try:
                query = unquote_to_bytes(parts.query).decode("utf-8")
            except UnicodeDecodeError:
                return 400, "text/html", b"", {}
            answer = self._ios_get(_query_dictionary(query))
            if answer is None:
                return 400, "text/html", b"", {}
            return 200, "application/json", answer.encode(), {}
        if parts.path == "/control":
            cmd = _query_dictionary(unquote(parts.query)).get("cmd")
            return 200, "application/json", self._control(cmd, '{"result":%s}'), {}
        return 200, "text/html", b"<!DOCTYPE html><html><title>phyphox</title></html>", {}

    def _ios_get(self, query: dict[str, str]) -> str | None:
        with self._lock:
            data = self.buffers()
            buffers = {}
            for name, value in query.items():
                raw = data.get(name)
                if raw is None:
                    continue
                entry: dict = {"size": 0}
                if value:
                    if value == "full" or (value == "partial" and self.force_full):
                        entry["updateMode"], shown = "full", raw
                    else:
                        components = value.split("|")
                        given = _swift_double(components[0])
                        threshold = _nudged(given) if math.isfinite(given) else -math.inf
                        if len(components) > 1:
                            extra = data.get(components[-1])
                            if extra is None:
                                return None  # 400
                            n = min(len(extra), len(raw))
                            shown = raw[:n][extra[:n] > threshold]
                        else:
                            shown = raw[raw > threshold]
                        entry["updateMode"] = "partial"
                    entry["buffer"] = [_ios_number(v) for v in shown.tolist()]
                else:
                    entry["updateMode"] = "single"
                    entry["buffer"] = [_ios_number(float(raw[-1])) if len(raw) else None]
                buffers[name] = entry
            status = {"session": self.session, "measuring": self.measuring, "timedRun": False, "countDown": 0}
            self.force_full = False
        return json.dumps({"buffer": buffers, "status": status}, separators=(",", ":"))

    def _control(self, cmd: str | None, template: str) -> bytes:
        self.controls.append(str(cmd))
        actions = {"start": self.start_measuring, "stop": self.stop_measuring, "clear": self.clear}
        action = actions.get(cmd or "")
        if action is not None:
            action()
        return (template % ("true" if action is not None else "false")).encode()


def _jlhttp_error(status: int, text: str) -> Reply:
    """JLHTTP's ``Response.sendError``: a small HTML page, and the connection closed."""
    title = {400: "Bad Request", 500: "Internal Server Error"}[status]
    page = f"<!DOCTYPE html>\n<html>\n<head><title>{status} {title}</title></head>\n<body><h1>{status} {title}</h1>\n"
    page += f"<p>{text.replace('&', '&amp;').replace('<', '&lt;')}</p>\n</body></html>"
    return status, "text/html; charset=utf-8", page.encode(), {"Connection": "close"}


def _java_double(text: str) -> float:
    """Double.valueOf (white space trimmed; decimal, NaN, Infinity, an f/d suffix); ValueError
    (NumberFormatException) otherwise. Hexadecimal floats are not emulated."""
    word = text.strip()
    if not _JAVA_DOUBLE.fullmatch(word):
        raise ValueError(f'For input string: "{text}"')
    word = word.rstrip("fFdD").replace("Infinity", "inf")
    return float(word)


def _swift_double(text: str) -> float:
    """Swift's Double(String); -inf (the ``?? -Double.infinity`` of the caller) when it is not one."""
    return float(text) if _SWIFT_DOUBLE.fullmatch(text) else -math.inf


def _ios_number(value: float) -> float | int | None:
    """A Double as JSONSerialization writes it (integral values without a fraction), NaN/inf as null."""
    if not math.isfinite(value):
        return None
    return int(value) if value.is_integer() and abs(value) < 1e15 else value


def _query_dictionary(query: str) -> dict[str, str]:
    """Constants.swift's queryDictionary: split at & then =, the last component the value."""
    out = {}
    for item in query.split("&"):
        c = item.split("=")
        out[c[0]] = c[-1] if len(c) > 1 else ""
    return out
