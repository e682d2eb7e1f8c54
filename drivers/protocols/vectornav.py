"""VectorNav ASCII asynchronous outputs: ``$VNYMR``, ``$VNQMR`` and ``$VNIMU`` lines.

    $VNYMR,yaw,pitch,roll,magX,magY,magZ,accX,accY,accZ,gyrX,gyrY,gyrZ*HH\\r\\n
    $VNQMR,qx,qy,qz,qw,magX,magY,magZ,accX,accY,accZ,gyrX,gyrY,gyrZ*HH\\r\\n
    $VNIMU,magX,magY,magZ,accX,accY,accZ,gyrX,gyrY,gyrZ,temp,pressure*HH\\r\\n

Units on the wire: magnetometer Gauss (converted: 1 G = 100 uT), acceleration m/s^2
(specific force), angular rate rad/s, all in the sensor's body frame (x forward, y
right, z down: a VN-100 lying flat reads acc z = -9.8, which is the specific force in
that frame). The attitude fields (yaw/pitch/roll, quaternion) are not decoded.

Checksum after ``*``: two hex digits are the XOR of every byte between ``$`` and ``*``;
four hex digits are the CRC-16 (polynomial 0x1021, initial 0) of the same bytes; the
literal ``XX`` means none. A failing line counts in ``frames_bad``. Fields appended
after the documented ones (e.g. ``,T0000000543``) are ignored. Other ``$VN`` lines
(register replies ``$VNRRG``, errors ``$VNERR``) count in ``lines_skipped``; bytes
before the ``$`` of a line are skipped (``bytes_skipped``). No device time: samples
carry the host arrival time.
"""

from __future__ import annotations

from math import hypot

from imutrack.orientation.quaternion import to_euler_zyx
from imutrack.orientation.sample import Sample, Vec3

from .base import VALUE_LIMIT, LineParser, new_vec3
from .checksum import HEX_BYTE, crc16_xmodem, parse_hex, xor8, xor_prefix
from .units import DEG, GAUSS

__all__ = ["VectorNavParser", "encode", "OPTIONS"]

OPTIONS = ()
#: message name -> (index of magX in the comma-separated fields, minimum field count)
LAYOUTS = {b"VNYMR": (4, 13), b"VNQMR": (5, 14), b"VNIMU": (1, 12)}


class VectorNavParser(LineParser):
    """Parser of VectorNav ASCII output lines (see the module docstring)."""

    name = "vectornav"
    sensors = frozenset({"gyr", "acc", "mag"})

    def _parse_lines(self, text: bytes, lines: list[bytes], t_host: float, out: list[Sample]) -> None:
        layouts = LAYOUTS
        prefix = xor_prefix(text)
        good = 0
        pos = -1  # offset in text of the current line, minus one
        for line in lines:
            base = pos
            pos += len(line) + 1
            start = line.find(b"$VN")
            if start != 0:
                if start < 0:
                    if line.strip():
                        self.lines_skipped += 1
                    continue
                self.bytes_skipped += start
            star = line.find(b"*", start)
            if star < 0:
                self.frames_bad += 1
                continue
            body = line[start + 1:star]
            checksum = line[star + 1:].rstrip()
            if checksum != b"XX":
                xor = HEX_BYTE.get(checksum)
                if xor is not None:
                    # XOR of the bytes between "$" (at base + 1 + start) and "*" (at base + 1 + star)
                    valid = prefix[base + star] ^ prefix[base + 1 + start] == xor
                else:
                    valid = len(checksum) == 4 and parse_hex(checksum) == crc16_xmodem(body)
                if not valid:
                    self.frames_bad += 1
                    continue
            fields = body.split(b",")
            layout = layouts.get(fields[0])
            if layout is None:
                self.lines_skipped += 1
                continue
            first, needed = layout
            if len(fields) < needed:
                self.frames_bad += 1
                continue
            try:
                v = list(map(float, fields[first:first + 9]))
            except ValueError:
                self._skip_line(line)
                continue
            if not hypot(*v) < VALUE_LIMIT:  # nan, inf, or beyond any unit conversion
                self.values_rejected += 1
                continue
            mag = new_vec3(Vec3, (v[0] * GAUSS, v[1] * GAUSS, v[2] * GAUSS))
            acc = new_vec3(Vec3, (v[3], v[4], v[5]))
            gyr = new_vec3(Vec3, (v[6], v[7], v[8]))
            out.append(Sample(t_host, gyr, acc, mag))
            good += 1
        self.frames_good += good


def encode(sample: Sample, quaternion=None, *, message: str | None = None, checksum: str = "xor") -> bytes:
    """One line as a VN-100 prints it; ``message`` defaults to VNYMR with a quaternion, else VNIMU.

    ``checksum``: ``xor`` (2 hex digits), ``crc`` (4) or ``none`` (``XX``). The
    sample must have acc and mag (a VectorNav always reports both). VNYMR/VNQMR need
    ``quaternion`` (w, x, y, z); its yaw/pitch/roll are those of the Z-Y-X sequence.
    """
    if sample.acc is None or sample.mag is None:
        raise ValueError("VectorNav lines always carry acc and mag; the sample lacks one")
    message = message or ("VNYMR" if quaternion is not None else "VNIMU")
    sensors = "".join(f",{m / GAUSS:+08.4f}" for m in sample.mag)
    sensors += "".join(f",{a:+07.3f}" for a in sample.acc)
    sensors += "".join(f",{g:+010.6f}" for g in sample.gyr)
    if message == "VNIMU":
        body = "VNIMU" + sensors + ",+25.0,+101.325"
    elif quaternion is None:
        raise ValueError(f"{message} carries an attitude: give the quaternion")
    elif message == "VNYMR":
        yaw, pitch, roll = (float(x) / DEG for x in to_euler_zyx(quaternion))
        body = f"VNYMR,{yaw:+08.3f},{pitch:+08.3f},{roll:+08.3f}" + sensors
    elif message == "VNQMR":
        w, x, y, z = (float(c) for c in quaternion)
        body = f"VNQMR,{x:+09.6f},{y:+09.6f},{z:+09.6f},{w:+09.6f}" + sensors
    else:
        raise ValueError(f"unknown VectorNav message {message!r}; expected VNYMR, VNQMR or VNIMU")
    raw = body.encode("ascii")
    if checksum == "xor":
        tail = b"*%02X\r\n" % xor8(raw)
    elif checksum == "crc":
        tail = b"*%04X\r\n" % crc16_xmodem(raw)
    elif checksum == "none":
        tail = b"*XX\r\n"
    else:
        raise ValueError(f"unknown checksum {checksum!r}; expected xor, crc or none")
    return b"$" + raw + tail
