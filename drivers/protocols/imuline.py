"""imutrack's own line format, for firmware authors: one checksummed ASCII line per sample.

    $IMU,<t_us>,<gx>,<gy>,<gz>[,<ax>,<ay>,<az>[,<mx>,<my>,<mz>]]*<HH>\\r\\n

* ``t_us``: the device's sample time in microseconds, an unsigned decimal integer.
  It may wrap modulo 2^32, so Arduino's ``micros()`` can be printed as it is; the
  parser unwraps it. Use the time the sample was taken, not the time it is printed.
* ``gx gy gz``: angular rate in the sensor frame, rad/s (required).
* ``ax ay az``: specific force in the sensor frame, m/s^2 (a board lying flat and
  still reads about 0, 0, +9.81) (optional).
* ``mx my mz``: magnetic flux density in the sensor frame, uT (optional; only
  together with the accelerometer).
* Values are decimal numbers in any C ``printf`` notation (``%f``, ``%g``, ``%e``);
  ``nan``/``inf`` lines are rejected and counted, so never print them on purpose.
* ``HH``: two hex digits (upper or lower case), the XOR of every byte between ``$``
  and ``*`` (both excluded), as in NMEA 0183. The checksum is mandatory.
* The line ends with ``\\n``; a ``\\r`` before it is allowed. No spaces anywhere.
* Lines that do not start with ``$IMU,`` are ignored (counted in ``lines_skipped``),
  so a sketch can print its own messages on the same port; bytes before a ``$IMU,``
  on the same line are skipped and counted in ``bytes_skipped``.

Example (t = 1.000000 s, at rest, flat; checksum 0x48):

    $IMU,1000000,0.001,-0.002,0.0005,0.03,-0.01,9.81,21.5,-3.2,-40.1*48

A C snippet that prints it::

    char body[160];
    int n = snprintf(body, sizeof body, "IMU,%lu,%.6f,%.6f,%.6f,%.5f,%.5f,%.5f",
                     (unsigned long)t_us, gx, gy, gz, ax, ay, az);
    unsigned char cs = 0;
    for (int i = 0; i < n; i++) cs ^= body[i];
    Serial.printf("$%s*%02X\\r\\n", body, cs);
"""

from __future__ import annotations

from math import hypot

from imutrack.orientation.sample import Sample, Vec3

from ..timestamps import CounterUnwrapper
from .base import VALUE_LIMIT, LineParser, new_vec3
from .checksum import HEX_BYTE, xor8, xor_prefix

__all__ = ["ImuLineParser", "encode", "OPTIONS"]

OPTIONS = ()
_TAG = b"$IMU,"


class ImuLineParser(LineParser):
    """Parser of ``$IMU`` lines (see the module docstring)."""

    name = "imutrack"
    has_device_time = True

    def __init__(self) -> None:
        super().__init__()
        self._unwrap = CounterUnwrapper(2**32)

    def _reset_stream(self) -> None:
        self._unwrap.reset()

    def _parse_lines(self, text: bytes, lines: list[bytes], t_host: float, out: list[Sample]) -> None:
        unwrap = self._unwrap.unwrap
        prefix = xor_prefix(text)
        hex_byte = HEX_BYTE
        good = 0
        pos = -1  # offset in text of the current line, minus one
        for line in lines:
            base = pos
            pos += len(line) + 1
            if not line.startswith(_TAG):
                start = line.find(_TAG)
                if start < 0:
                    if line.strip():
                        self.lines_skipped += 1
                    continue
                self.bytes_skipped += start
                line = line[start:]
                base += start
            star = line.rfind(b"*")
            checksum = hex_byte.get(line[star + 1:star + 3])
            # XOR of the bytes between "$" (at base + 1) and "*" (at base + 1 + star)
            if (star < 0 or checksum is None or line[star + 3:].strip()
                    or prefix[base + star] ^ prefix[base + 1] != checksum):
                self.frames_bad += 1
                continue
            fields = line[5:star].split(b",")
            n = len(fields)
            if n not in (4, 7, 10) or not fields[0].isdigit():
                self.frames_bad += 1
                continue
            try:
                v = list(map(float, fields[1:]))
            except ValueError:
                self.values_rejected += 1
                continue
            if not hypot(*v) < VALUE_LIMIT:  # nan, inf, or beyond any unit conversion
                self.values_rejected += 1
                continue
            t_us = int(fields[0])
            if t_us >= 2**32:
                self.frames_bad += 1
                continue
            gyr = new_vec3(Vec3, (v[0], v[1], v[2]))
            acc = new_vec3(Vec3, (v[3], v[4], v[5])) if n > 4 else None
            mag = new_vec3(Vec3, (v[6], v[7], v[8])) if n > 7 else None
            out.append(Sample(unwrap(t_us) * 1e-6, gyr, acc, mag))
            good += 1
        self.frames_good += good


def encode(sample: Sample, quaternion=None) -> bytes:
    """The ``$IMU`` line of ``sample`` (quaternion unused); t is printed modulo 2^32 us."""
    values = list(sample.gyr)
    if sample.acc is not None:
        values += list(sample.acc)
        if sample.mag is not None:
            values += list(sample.mag)
    body = f"IMU,{round(sample.t * 1e6) % 2**32}," + ",".join(f"{x:.7g}" for x in values)
    raw = body.encode("ascii")
    return b"$" + raw + b"*%02X\r\n" % xor8(raw)
