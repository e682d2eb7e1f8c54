"""x-io Technologies x-IMU3 ASCII messages.

Lines ending in ``\\n`` (a ``\\r`` before it is ignored), fields comma separated, the
second field the device time in microseconds (unsigned, 64-bit: it does not wrap):

    I,timestamp_us,gx,gy,gz,ax,ay,az      inertial: deg/s and g -> one Sample
    M,timestamp_us,mx,my,mz               magnetometer, arbitrary units
    Q,..., A,..., T,..., and others       not needed: ``lines_skipped``
    {...}                                 JSON command reply: ``lines_skipped``

The magnetometer runs slower than the inertial sensors and on its own messages: the
latest ``M`` reading (times ``mag_scale``, uT per a.u.; dropped without it, counted
in ``mag_dropped``) is attached to the next ``I`` sample, once. Samples carry the
device time (t = timestamp / 1e6 s). No checksum.
"""

from __future__ import annotations

from math import hypot

from imutrack.orientation.sample import Sample, Vec3

from .base import VALUE_LIMIT, LineParser, new_vec3, parse_mag_scale
from .units import DEG, G

__all__ = ["XImu3Parser", "encode", "OPTIONS"]

OPTIONS = ("mag_scale",)


class XImu3Parser(LineParser):
    """Parser of x-IMU3 ASCII ``I`` and ``M`` messages (see the module docstring)."""

    name = "ximu3"
    has_device_time = True

    def __init__(self, mag_scale=None) -> None:
        super().__init__()
        self._mag_scale = parse_mag_scale(mag_scale)
        if self._mag_scale is not None:
            self.sensors = frozenset({"gyr", "acc", "mag"})
        self._mag: Vec3 | None = None

    def _reset_stream(self) -> None:
        self._mag = None

    def _parse_lines(self, text: bytes, lines: list[bytes], t_host: float, out: list[Sample]) -> None:
        good = 0
        for line in lines:
            kind = line[:2]
            if kind == b"I,":
                fields = line[2:].split(b",")
                if len(fields) != 7 or not fields[0].isdigit():
                    self.frames_bad += 1
                    continue
                try:
                    v = list(map(float, fields[1:]))
                except ValueError:
                    self._skip_line(line[2:])
                    continue
                if not hypot(*v) < VALUE_LIMIT:  # nan, inf, or beyond any unit conversion
                    self.values_rejected += 1
                    continue
                out.append(Sample(
                    int(fields[0]) * 1e-6,
                    new_vec3(Vec3, (v[0] * DEG, v[1] * DEG, v[2] * DEG)),
                    new_vec3(Vec3, (v[3] * G, v[4] * G, v[5] * G)),
                    self._mag,
                ))
                self._mag = None
                good += 1
            elif kind == b"M,":
                self._magnetometer(line)
            elif line.strip():
                if kind[:1] == b"{" or kind[1:2] == b",":
                    self.lines_skipped += 1
                else:
                    self._skip_line(line)
        self.frames_good += good

    def _magnetometer(self, line: bytes) -> None:
        fields = line[2:].split(b",")
        if len(fields) != 4 or not fields[0].isdigit():
            self.frames_bad += 1
            return
        try:
            v = list(map(float, fields[1:]))
        except ValueError:
            self._skip_line(line[2:])
            return
        if not hypot(*v) < VALUE_LIMIT:  # nan, inf, or beyond any unit conversion
            self.values_rejected += 1
            return
        scale = self._mag_scale
        if scale is None:
            self.mag_dropped += 1
            return
        self._mag = new_vec3(Vec3, (v[0] * scale, v[1] * scale, v[2] * scale))


def encode(sample: Sample, quaternion=None, *, mag_scale: float = 1.0) -> bytes:
    """``M`` (if mag), ``I`` and ``Q`` (if quaternion) lines for ``sample``, timestamps round(t * 1e6).

    The sample must have acc. Magnetometer values are written as multiples of
    ``mag_scale`` uT. Times before 0 are not representable and raise ValueError.
    """
    if sample.acc is None:
        raise ValueError("x-IMU3 inertial messages always carry acc; the sample lacks it")
    ts = round(sample.t * 1e6)
    if ts < 0:
        raise ValueError(f"x-IMU3 timestamps are unsigned; t = {sample.t} s")
    lines = []
    if sample.mag is not None:
        lines.append(f"M,{ts},{sample.mag[0] / mag_scale:.4f},{sample.mag[1] / mag_scale:.4f},"
                     f"{sample.mag[2] / mag_scale:.4f}\r\n")
    g = [x / DEG for x in sample.gyr]
    a = [x / G for x in sample.acc]
    lines.append(f"I,{ts},{g[0]:.4f},{g[1]:.4f},{g[2]:.4f},{a[0]:.4f},{a[1]:.4f},{a[2]:.4f}\r\n")
    if quaternion is not None:
        w, x, y, z = (float(c) for c in quaternion)
        lines.append(f"Q,{ts},{w:.4f},{x:.4f},{y:.4f},{z:.4f}\r\n")
    return "".join(lines).encode("ascii")
