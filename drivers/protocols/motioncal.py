"""Adafruit MotionCal / AHRS calibration sketch output: ``Raw:`` and ``Uni:`` records.

    Raw:ax,ay,az,gx,gy,gz,mx,my,mz\\r     integers: accel 8192 counts per g, gyro 16 counts
                                          per deg/s, mag 10 counts per uT
    Uni:ax,ay,az,gx,gy,gz,mx,my,mz\\r     floats: m/s^2, rad/s, uT

Records end with CR; LF characters are ignored wherever they are (``println`` sends
CR LF). Other records (``Cal1:``, ``Ori:``, banners) count in ``lines_skipped``. No
checksum and no device time: samples carry the host arrival time.
"""

from __future__ import annotations

from math import hypot

from imutrack.orientation.sample import Sample, Vec3

from .base import VALUE_LIMIT, LineParser, new_vec3
from .units import DEG, G

__all__ = ["MotionCalParser", "encode", "OPTIONS"]

OPTIONS = ()
#: record tag -> (acc, gyro, mag) scales to m/s^2, rad/s, uT
SCALES = {b"Raw:": (G / 8192.0, DEG / 16.0, 0.1), b"Uni:": (1.0, 1.0, 1.0)}


class MotionCalParser(LineParser):
    """Parser of MotionCal ``Raw:``/``Uni:`` records (see the module docstring)."""

    name = "motioncal"
    sensors = frozenset({"gyr", "acc", "mag"})
    TERMINATOR = b"\r"

    def _parse_lines(self, text: bytes, lines: list[bytes], t_host: float, out: list[Sample]) -> None:
        scales = SCALES
        good = 0
        for line in lines:
            if line[:1] == b"\n":
                line = line.lstrip(b"\n")
            scale = scales.get(line[:4])
            if scale is None:
                self._skip_line(line)
                continue
            fields = line[4:].split(b",")
            if len(fields) != 9:
                self.frames_bad += 1
                continue
            try:
                v = list(map(float, fields))
            except ValueError:
                self._skip_line(line[4:])
                continue
            if not hypot(*v) < VALUE_LIMIT:  # nan, inf, or beyond any unit conversion
                self.values_rejected += 1
                continue
            sa, sg, sm = scale
            out.append(Sample(
                t_host,
                new_vec3(Vec3, (v[3] * sg, v[4] * sg, v[5] * sg)),
                new_vec3(Vec3, (v[0] * sa, v[1] * sa, v[2] * sa)),
                new_vec3(Vec3, (v[6] * sm, v[7] * sm, v[8] * sm)),
            ))
            good += 1
        self.frames_good += good


def encode(sample: Sample, quaternion=None, *, record: str = "Raw") -> bytes:
    """One ``Raw:`` (integer counts, rounded) or ``Uni:`` record ending in CR LF (quaternion unused).

    The sample must have acc and mag (the calibration sketch always prints both).
    """
    if sample.acc is None or sample.mag is None:
        raise ValueError("MotionCal records always carry acc and mag; the sample lacks one")
    tag = f"{record}:".encode("ascii")
    if tag not in SCALES:
        raise ValueError(f"unknown MotionCal record {record!r}; expected Raw or Uni")
    sa, sg, sm = SCALES[tag]
    values = [a / sa for a in sample.acc] + [g / sg for g in sample.gyr] + [m / sm for m in sample.mag]
    if tag == b"Raw:":
        text = ",".join(str(round(x)) for x in values)
    else:
        text = ",".join(f"{x:.6g}" for x in values)
    return tag + text.encode("ascii") + b"\r\n"
