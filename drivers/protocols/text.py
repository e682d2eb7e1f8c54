"""Generic text lines: one sample per line of separated numbers, described by a column map.

Options (all strings are accepted, as they come from a URL):

* ``columns``: names of the columns in order, comma separated, from ``t`` (device
  time), ``ax ay az`` (accelerometer), ``gx gy gz`` (gyro), ``mx my mz``
  (magnetometer) and ``_`` (a column to ignore, any number of times). The gyro is
  required; acc and mag are all three or none. Example: ``t,ax,ay,az,gx,gy,gz``.
* ``gyro``: ``rad/s``, ``deg/s`` (default) or ``mpu6050`` (raw counts, 131 per deg/s).
* ``acc``: ``m/s^2``, ``g`` (default), ``mg`` or ``mpu6050`` (raw counts, 16384 per g).
* ``mag``: ``uT`` (default), ``nT``, ``mT``, ``G`` (gauss) or ``mG``.
* ``time``: unit of ``t``: ``s``, ``ms`` (default, Arduino ``millis()``) or ``us``
  (``micros()``). In ms and us the value is taken as an unsigned 32-bit counter and
  unwrapped (``millis()`` wraps after 49.7 days, ``micros()`` after 71.6 minutes).
* ``sep``: ``,`` (default), ``;``, ``tab`` or ``space`` (any run of whitespace).

Lines end with ``\\n``; a ``\\r`` before it and blanks around values are ignored. A line
must have exactly as many fields as ``columns`` names. Lines that are not numbers
are counted in ``lines_skipped`` when they start with a letter or ``#`` (headers,
boot banners such as ``MPU6050 Found!``), in ``values_rejected`` when a value reads
``nan``, ``inf`` or ``ovf``, and in ``frames_bad`` otherwise (a partial line, noise).
Without a ``t`` column, samples are stamped with the host arrival time.
"""

from __future__ import annotations

from math import hypot
from operator import itemgetter

from imutrack.orientation.sample import Sample, Vec3

from ..timestamps import CounterUnwrapper
from .base import VALUE_LIMIT, LineParser, new_vec3
from .units import DEG, GAUSS, G

__all__ = ["TextParser", "encode", "OPTIONS"]

GYRO_UNITS = {"rad/s": 1.0, "deg/s": DEG, "mpu6050": DEG / 131.0}
ACC_UNITS = {"m/s^2": 1.0, "m/s2": 1.0, "g": G, "mg": G / 1000.0, "mpu6050": G / 16384.0}
MAG_UNITS = {"uT": 1.0, "nT": 1e-3, "mT": 1e3, "G": GAUSS, "mG": GAUSS / 1000.0}
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6}
SEPARATORS = {",": b",", ";": b";", "tab": b"\t", "space": None}
OPTIONS = ("columns", "gyro", "acc", "mag", "time", "sep")
_AXES = {"g": ("gx", "gy", "gz"), "a": ("ax", "ay", "az"), "m": ("mx", "my", "mz")}


def _unit(table: dict, value: str, what: str) -> float:
    """The factor of unit ``value`` (case-insensitive) in ``table``; ValueError naming the choices."""
    folded = {name.lower(): factor for name, factor in table.items()}
    key = str(value).strip().lower()
    if key not in folded:
        raise ValueError(f"unknown {what} unit {value!r}; expected one of {', '.join(table)}")
    return folded[key]


class TextParser(LineParser):
    """Parser of separated-number lines described by a column map (see the module docstring)."""

    name = "text"

    def __init__(self, columns: str | None = None, gyro: str = "deg/s", acc: str = "g", mag: str = "uT",
                 time: str = "ms", sep: str = ",") -> None:
        super().__init__()
        if not columns:
            raise ValueError("the text protocol needs a column map, e.g. columns=t,ax,ay,az,gx,gy,gz")
        names = [c.strip() for c in str(columns).split(",")]
        known = {"t", "_", *_AXES["g"], *_AXES["a"], *_AXES["m"]}
        for c in names:
            if c not in known:
                raise ValueError(f"unknown column {c!r} in columns={columns!r}; use t, ax..az, gx..gz, mx..mz or _")
            if c != "_" and names.count(c) > 1:
                raise ValueError(f"column {c!r} appears twice in columns={columns!r}")
        groups = {}
        for key, axes in _AXES.items():
            present = [a in names for a in axes]
            if any(present) and not all(present):
                raise ValueError(f"columns={columns!r} must name all of {', '.join(axes)} or none")
            groups[key] = all(present)
        if not groups["g"]:
            raise ValueError(f"columns={columns!r} has no gyro (gx, gy, gz): a sample needs angular rate")
        if sep not in SEPARATORS:
            raise ValueError(f"unknown sep {sep!r}; expected one of {', '.join(SEPARATORS)}")
        self._sep = SEPARATORS[sep]
        self._n_fields = len(names)
        self._has_acc, self._has_mag = groups["a"], groups["m"]
        self.has_device_time = "t" in names
        self.sensors = frozenset(s for s, on in (("gyr", True), ("acc", groups["a"]), ("mag", groups["m"])) if on)
        order = list(_AXES["g"]) + (list(_AXES["a"]) if self._has_acc else []) + (
            list(_AXES["m"]) if self._has_mag else []) + (["t"] if self.has_device_time else [])
        self._pick = itemgetter(*(names.index(c) for c in order))
        self._gyro_scale = _unit(GYRO_UNITS, gyro, "gyro")
        self._acc_scale = _unit(ACC_UNITS, acc, "acc")
        self._mag_scale = _unit(MAG_UNITS, mag, "mag")
        self._time_scale = _unit(TIME_UNITS, time, "time")
        self._unwrap = CounterUnwrapper(2**32) if self._time_scale < 1.0 else None  # ms, us counters

    def _reset_stream(self) -> None:
        if self._unwrap is not None:
            self._unwrap.reset()

    def _parse_lines(self, text: bytes, lines: list[bytes], t_host: float, out: list[Sample]) -> None:
        sep, n_fields, pick = self._sep, self._n_fields, self._pick
        gs, as_, ms, ts = self._gyro_scale, self._acc_scale, self._mag_scale, self._time_scale
        has_acc, has_mag, has_t = self._has_acc, self._has_mag, self.has_device_time
        unwrap = None if self._unwrap is None else self._unwrap.unwrap
        good = 0
        for line in lines:
            fields = line.split(sep)
            if len(fields) != n_fields:
                self._skip_line(line)
                continue
            try:
                v = list(map(float, pick(fields)))
            except ValueError:
                self._skip_line(line)
                continue
            if not hypot(*v) < VALUE_LIMIT:  # nan, inf, or beyond any unit conversion
                self.values_rejected += 1
                continue
            gyr = new_vec3(Vec3, (v[0] * gs, v[1] * gs, v[2] * gs))
            acc = new_vec3(Vec3, (v[3] * as_, v[4] * as_, v[5] * as_)) if has_acc else None
            if has_mag:
                j = 6 if has_acc else 3
                mag = new_vec3(Vec3, (v[j] * ms, v[j + 1] * ms, v[j + 2] * ms))
            else:
                mag = None
            if has_t:
                t = v[-1]
                if unwrap is not None:
                    if t < 0.0:
                        self.frames_bad += 1
                        continue
                    t = unwrap(t)
                t *= ts
            else:
                t = t_host
            out.append(Sample(t, gyr, acc, mag))
            good += 1
        self.frames_good += good


def encode(sample: Sample, quaternion=None, *, columns: str = "t,ax,ay,az,gx,gy,gz,mx,my,mz",
           gyro: str = "deg/s", acc: str = "g", mag: str = "uT", time: str = "ms", sep: str = ",") -> bytes:
    """One line ``\\r\\n``-terminated, as an Arduino sketch would print it (quaternion unused).

    Missing acc/mag readings are printed as ``nan`` (the parser rejects such lines).
    Time in ms/us is printed as an unsigned 32-bit integer counter, in s with 6 decimals.
    """
    gs = _unit(GYRO_UNITS, gyro, "gyro")
    as_ = _unit(ACC_UNITS, acc, "acc")
    ms = _unit(MAG_UNITS, mag, "mag")
    ts = _unit(TIME_UNITS, time, "time")
    nan3 = (float("nan"),) * 3
    a = sample.acc or nan3
    m = sample.mag or nan3
    values = {
        "gx": sample.gyr[0] / gs, "gy": sample.gyr[1] / gs, "gz": sample.gyr[2] / gs,
        "ax": a[0] / as_, "ay": a[1] / as_, "az": a[2] / as_,
        "mx": m[0] / ms, "my": m[1] / ms, "mz": m[2] / ms,
    }
    fields = []
    for c in str(columns).split(","):
        c = c.strip()
        if c == "t":
            fields.append(f"{sample.t:.6f}" if ts == 1.0 else str(round(sample.t / ts) % 2**32))
        elif c == "_":
            fields.append("0")
        else:
            fields.append(f"{values[c]:.7g}")
    joiner = {"tab": "\t", "space": " "}.get(sep, sep)
    return (joiner.join(fields) + "\r\n").encode("ascii")
