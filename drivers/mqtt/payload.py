"""What an MQTT message carries, recognised message by message, and one device's decoding into Samples.

Each message is one of (the first byte that is not white space tells which):

``$``: imutrack's ``$IMU`` lines (drivers.protocols.imuline: device time in us, checksummed),
    one or many in a message, each ended by a newline (the last one may omit it).

``{`` or ``[``: JSON, either

* imutrack's JSON sample, an object, or a batch of them, a list or ``{"samples": [...]}``::

      {"t": 12.345, "gyr": [0.01, -0.02, 0.005], "acc": [0.1, -0.2, 9.81], "mag": [21.5, -3.2, -40.1]}

  ``t``: the sample time in seconds on the device's clock (any origin, increasing), or
  instead ``t_us``, an unsigned integer of microseconds (a 32-bit counter such as Arduino's
  ``micros()`` may wrap: it is unwrapped; a 64-bit one works too); ``gyr`` angular rate,
  rad/s, required; ``acc`` specific force, m/s^2 (flat and still reads about 0, 0, +9.81),
  optional; ``mag`` magnetic field, uT, optional; all in the sensor frame. Other keys are
  ignored. A sample whose values are missing, not numbers, not finite or beyond any unit
  (|v| >= 1e18) is rejected (counted), the others of its batch are kept;

* Sensor Logger's body, an object with a ``payload`` list: the same JSON the app pushes over
  HTTP, read by drivers.phone.sensorlogger (its order, sessions, gravity and platform rules;
  ``platform``, ``standardised`` and ``max_age`` are the URL options of that source).

Anything else (other bytes, JSON of another shape) is ``unknown``; a message that is of a known
kind but yields nothing (JSON that does not parse, no good ``$IMU`` line, no good sample, a
Sensor Logger body it refuses) is ``malformed``; one longer than ``max_bytes`` is ``oversized``
and not read. Each is counted, and the next message is read as usual: nothing a device sends
stops its source. Sample times of ``$IMU`` lines and JSON samples pass a
``drivers.timestamps.TimeGuard`` (a device that restarts its clock is rebased, not integrated
backwards); Sensor Logger's pass its own.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from math import hypot

from imutrack.orientation.sample import Sample, Vec3

from ..phone.sensorlogger import SensorLoggerPushSource
from ..phone.stream import real, vector3
from ..protocols.base import VALUE_LIMIT, new_vec3
from ..protocols.imuline import ImuLineParser
from ..timestamps import CounterUnwrapper, TimeGuard

__all__ = ["FORMATS", "PayloadDecoder"]

#: The kinds of message recognised, as counted in ``formats``.
FORMATS = ("imuline", "json", "sensorlogger")

Deliver = Callable[[Sample], bool]


class PayloadDecoder:
    """One device's messages -> Samples handed to ``deliver`` (see the module docstring).

    max_bytes: longest message read. rate_hz: the nominal sample rate, if known (seeds the
    time guard's period). platform, standardised, max_age: Sensor Logger's options.
    """

    def __init__(self, *, max_bytes: int = 1 << 20, rate_hz: float | None = None, platform: str = "android",
                 standardised: bool = False, max_age: float = 0.1) -> None:
        self.max_bytes = max_bytes
        self.lines = ImuLineParser()
        self.guard = TimeGuard(nominal_period=None if rate_hz is None else 1.0 / rate_hz)
        self._sensorlogger_options = (platform, standardised, max_age)
        self._new_sensor_logger()  # bad options fail here, not at the first message
        self.sensorlogger: SensorLoggerPushSource | None = None  # made at the first Sensor Logger message
        self._us = CounterUnwrapper(2**32)
        self.messages = 0
        self.formats = dict.fromkeys(FORMATS, 0)
        self.malformed = 0
        self.unknown = 0
        self.oversized = 0
        self.rejected = 0  # JSON samples rejected within messages that gave others
        self.last_error: str | None = None
        self._format: str | None = None

    def decode(self, payload: bytes, t_host: float, deliver: Deliver) -> None:
        """Read one message (its bytes, arrived at host time ``t_host``, s); never raises for bad input."""
        self.messages += 1
        if len(payload) > self.max_bytes:
            self.oversized += 1
            self.last_error = f"a message of {len(payload)} bytes; at most {self.max_bytes} are read"
            return
        first = payload.lstrip()[:1]
        if first == b"$":
            self._switch("imuline")
            self._lines(payload, t_host, deliver)
        elif first == b"{" or first == b"[":
            try:
                document = json.loads(payload)
            except (ValueError, RecursionError) as exc:  # UnicodeDecodeError is a ValueError
                self._malformed(f"not JSON: {exc}")
                return
            if isinstance(document, dict) and "payload" in document:
                self._switch("sensorlogger")
                self._sensor_logger(document, deliver)
            elif isinstance(document, list) or (isinstance(document, dict) and (
                    "samples" in document or "t" in document or "t_us" in document)):
                self._switch("json")
                self._json(document, deliver)
            else:
                self.unknown += 1
                self.last_error = "JSON that is neither an imutrack sample or batch nor a Sensor Logger body"
        else:
            self.unknown += 1
            self.last_error = f"a message that starts with {payload[:16]!r}: not $IMU lines nor JSON"

    def _switch(self, kind: str) -> None:
        """Count a message of ``kind``; a device that changes kind starts its time afresh."""
        self.formats[kind] += 1
        if kind != self._format:
            if self._format is not None:
                self.guard.rebase_next()
            self._format = kind

    def _malformed(self, reason: str) -> None:
        self.malformed += 1
        self.last_error = reason

    def _lines(self, payload: bytes, t_host: float, deliver: Deliver) -> None:
        parser = self.lines
        bad_before = parser.frames_bad + parser.values_rejected
        samples = parser.feed(payload if payload.endswith(b"\n") else payload + b"\n", t_host)
        if not samples:
            bad = parser.frames_bad + parser.values_rejected - bad_before
            self._malformed(f"no good $IMU line ({bad} bad)" if bad else "no $IMU line")
            return
        self._guarded(samples, deliver)

    def _json(self, document, deliver: Deliver) -> None:
        entries = document if isinstance(document, list) else document.get("samples", [document])
        if not isinstance(entries, list):
            self._malformed("samples is not a list")
            return
        samples: list[Sample] = []
        reason = None
        for entry in entries:
            sample = self._sample(entry)
            if isinstance(sample, str):
                reason = reason or sample
            else:
                samples.append(sample)
        if not samples:
            self._malformed(reason or "an empty batch")
            return
        if reason is not None:
            self.rejected += len(entries) - len(samples)
            self.last_error = reason
        self._guarded(samples, deliver)

    def _sample(self, entry) -> Sample | str:
        """The Sample of one JSON sample, or why it is rejected."""
        if not isinstance(entry, dict):
            return "a sample is not a JSON object"
        t, t_us = entry.get("t"), entry.get("t_us")
        if (t is None) == (t_us is None):
            return "a sample needs t (s) or t_us (us), one of them"
        if t_us is not None:
            if isinstance(t_us, bool) or not isinstance(t_us, int) or t_us < 0:
                return "t_us is not an unsigned integer"
            seconds = self._us.unwrap(t_us % 2**32) * 1e-6
        else:
            value = real(t)
            if value is None or not hypot(value) < VALUE_LIMIT:
                return "t is not a finite number"
            seconds = value
        vectors: list[Vec3 | None] = []
        for key in ("gyr", "acc", "mag"):
            raw = entry.get(key)
            if raw is None and key != "gyr":
                vectors.append(None)
                continue
            xyz = vector3(raw)
            if xyz is None:
                return f"{key} is not a list of three numbers"
            if not hypot(*xyz) < VALUE_LIMIT:  # nan, inf or beyond any unit
                return f"{key} is not finite"
            vectors.append(new_vec3(Vec3, xyz))
        gyr, acc, mag = vectors
        return Sample(seconds, gyr, acc, mag)  # type: ignore[arg-type]  # gyr is never None here

    def _guarded(self, samples: list[Sample], deliver: Deliver) -> None:
        check = self.guard.check
        for sample in samples:
            t = check(sample.t)
            if t is None:
                continue
            if t != sample.t:
                sample = Sample(t, sample.gyr, sample.acc, sample.mag)
            deliver(sample)

    def _sensor_logger(self, document: dict, deliver: Deliver) -> None:
        if self.sensorlogger is None:
            self.sensorlogger = self._new_sensor_logger()
        result = self.sensorlogger.accept(document)
        if not result["ok"]:
            self._malformed(f"Sensor Logger body: {result['reason']}")
            return
        self.sensorlogger.drain(deliver)

    def _new_sensor_logger(self) -> SensorLoggerPushSource:
        platform, standardised, max_age = self._sensorlogger_options
        return SensorLoggerPushSource(platform=platform, standardised=standardised, max_age=max_age)

    def stats(self) -> dict:
        """The message counts (``messages``, ``formats``, ``malformed``, ``unknown``, ``oversized``,
        ``rejected`` samples, ``last_error``), the ``$IMU`` parser's, the time guard's, and Sensor
        Logger's status once such a message came."""
        return {
            "messages": self.messages,
            "formats": dict(self.formats),
            "malformed": self.malformed,
            "unknown": self.unknown,
            "oversized": self.oversized,
            "rejected": self.rejected,
            "last_error": self.last_error,
            "imuline": self.lines.stats(),
            "time": self.guard.stats(),
            "sensorlogger": None if self.sensorlogger is None else self.sensorlogger.status(),
        }
