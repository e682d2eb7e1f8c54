"""Xsens MT (MTi-1/10/100/600) binary messages, MTData2 (MID 0x36).

Message: ``FA FF MID LEN [EXTLEN_hi EXTLEN_lo if LEN = 0xFF] payload CS``, where
(sum of all bytes from the bus id 0xFF through CS) & 0xFF == 0. An MTData2 payload is
a list of items ``data id (u16 BE), size (u8), data (big-endian)``. The low nibble of a
data id gives the number format in bits 0-1 (0 float32, 1 fixed-point 12.20, 2
fixed-point 16.32, 3 float64) and the coordinate system in bits 2-3 (not needed for
sensor-frame data). Decoded items:

* 0x1020 packet counter (u16): gaps count in ``packets_lost``;
* 0x1060 SampleTimeFine (u32, 10 kHz ticks): the device time, unwrapped over the u32
  rollover (every 119.3 h), t = ticks / 10000 s;
* 0x4020 acceleration (m/s^2), 0x8020 rate of turn (rad/s);
* 0xC020 magnetic field, in arbitrary units normalised to the field at calibration:
  multiplied by ``mag_scale`` (uT per unit, e.g. the local field strength ~50), and
  dropped (``mag_dropped``) without it.

Other items are skipped by their size. Messages with another MID (acknowledgements,
wake-up, errors) count in ``messages_other``; an MTData2 without rate of turn counts
in ``messages_without_gyro``; a payload whose items overrun it counts in
``frames_bad``. Resync: a message that fails its checksum counts in ``frames_bad`` and
the scan resumes one byte after its preamble. A declared length above
``MAX_PAYLOAD`` is taken as a corrupt header. A message without SampleTimeFine is
stamped with the host arrival time.
"""

from __future__ import annotations

import struct

from orientation.sample import Sample, Vec3

from ..timestamps import CounterUnwrapper
from .base import Parser, new_vec3, parse_mag_scale

__all__ = ["XsensParser", "encode", "build_message", "OPTIONS"]

OPTIONS = ("mag_scale",)
MTDATA2 = 0x36
PACKET_COUNTER, SAMPLE_TIME_FINE = 0x1020, 0x1060
QUATERNION, ACCELERATION, RATE_OF_TURN, MAGNETIC_FIELD = 0x2010, 0x4020, 0x8020, 0xC020
MAX_PAYLOAD = 2048
TICKS_PER_S = 10000.0
_FLOAT3 = struct.Struct(">3f")
_FIX1220_3 = struct.Struct(">3i")
_FIX1632_3 = struct.Struct(">IhIhIh")
_DOUBLE3 = struct.Struct(">3d")
_VEC_SIZES = (12, 12, 18, 24)  # bytes of a 3-vector per format code


def _vector(buf: bytes, j: int, fmt: int) -> tuple:
    """The 3-vector at buf[j:] in format ``fmt`` (0..3, see the module docstring)."""
    if fmt == 0:
        return _FLOAT3.unpack_from(buf, j)
    if fmt == 1:
        a, b, c = _FIX1220_3.unpack_from(buf, j)
        return (a / 1048576.0, b / 1048576.0, c / 1048576.0)
    if fmt == 3:
        return _DOUBLE3.unpack_from(buf, j)
    # 16.32 fixed point: 32-bit fraction then signed 16-bit integer part, value = int48 / 2^32.
    f0, i0, f1, i1, f2, i2 = _FIX1632_3.unpack_from(buf, j)
    return tuple((i * 4294967296 + f) / 4294967296.0 for f, i in ((f0, i0), (f1, i1), (f2, i2)))


class XsensParser(Parser):
    """Parser of Xsens MTData2 messages (see the module docstring)."""

    name = "xsens"
    has_device_time = True

    def __init__(self, mag_scale=None) -> None:
        super().__init__()
        self._mag_scale = parse_mag_scale(mag_scale)
        self.messages_other = 0
        self.messages_without_gyro = 0
        self._ticks = CounterUnwrapper(2**32)
        self._last_counter: int | None = None

    def _reset_stream(self) -> None:
        self._ticks.reset()
        self._last_counter = None

    def _extra_stats(self) -> dict:
        return {"messages_other": self.messages_other, "messages_without_gyro": self.messages_without_gyro}

    def _parse(self, buf: bytes, t_host: float, out: list[Sample]) -> int:
        n = len(buf)
        i = 0
        while True:
            start = buf.find(b"\xfa\xff", i)
            if start < 0:
                # keep a trailing 0xFA: it may be the first byte of the next preamble
                keep = n - 1 if n and buf[-1] == 0xFA else n
                self.bytes_skipped += keep - i
                return keep
            self.bytes_skipped += start - i
            i = start
            if i + 4 > n:
                return i
            length = buf[i + 3]
            head = 4
            if length == 0xFF:
                if i + 6 > n:
                    return i
                length = (buf[i + 4] << 8) | buf[i + 5]
                head = 6
            end = i + head + length + 1
            if length > MAX_PAYLOAD or (end <= n and sum(buf[i + 1:end]) & 0xFF):
                self.frames_bad += 1
                self.bytes_skipped += 1
                i += 1
                continue
            if end > n:
                return i
            if buf[i + 2] == MTDATA2:
                self._decode(buf, i + head, end - 1, t_host, out)
            else:
                self.messages_other += 1
            i = end

    def _decode(self, buf: bytes, j: int, stop: int, t_host: float, out: list[Sample]) -> None:
        gyr = acc = mag = None
        ticks = counter = None
        while j + 3 <= stop:
            did = (buf[j] << 8) | buf[j + 1]
            size = buf[j + 2]
            j += 3
            if j + size > stop:
                self.frames_bad += 1
                return
            kind = did & 0xFFF0
            if kind in (RATE_OF_TURN, ACCELERATION, MAGNETIC_FIELD):
                fmt = did & 0x3
                if size != _VEC_SIZES[fmt]:
                    self.frames_bad += 1
                    return
                v = _vector(buf, j, fmt)
                if kind == RATE_OF_TURN:
                    gyr = v
                elif kind == ACCELERATION:
                    acc = v
                else:
                    mag = v
            elif did == SAMPLE_TIME_FINE and size == 4:
                ticks = int.from_bytes(buf[j:j + 4], "big")
            elif did == PACKET_COUNTER and size == 2:
                counter = (buf[j] << 8) | buf[j + 1]
            j += size
        if j != stop:
            self.frames_bad += 1
            return
        if counter is not None:
            last = self._last_counter
            if last is not None:
                self.packets_lost += ((counter - last) & 0xFFFF) - 1 if counter != last else 0
            self._last_counter = counter
        if gyr is None:
            self.messages_without_gyro += 1
            return
        values = gyr + (acc or ()) + (mag or ())
        total = sum(values)
        if total - total != 0.0:
            self.values_rejected += 1
            return
        if mag is not None:
            scale = self._mag_scale
            if scale is None:
                self.mag_dropped += 1
                mag = None
            else:
                mag = new_vec3(Vec3, (mag[0] * scale, mag[1] * scale, mag[2] * scale))
        t = t_host if ticks is None else self._ticks.unwrap(ticks) / TICKS_PER_S
        out.append(Sample(t, new_vec3(Vec3, gyr), None if acc is None else new_vec3(Vec3, acc), mag))
        self.frames_good += 1


def build_message(mid: int, payload: bytes) -> bytes:
    """A complete Xsens message: preamble, bus id, MID, (extended) length, payload, checksum."""
    if len(payload) >= 0xFF:
        head = bytes((0xFF, mid, 0xFF)) + len(payload).to_bytes(2, "big")
    else:
        head = bytes((0xFF, mid, len(payload)))
    body = head + payload
    return b"\xfa" + body + bytes(((-sum(body)) & 0xFF,))


def _item(did: int, data: bytes) -> bytes:
    return struct.pack(">HB", did, len(data)) + data


def encode(sample: Sample, quaternion=None, *, counter: int | None = None, mag_scale: float = 50.0) -> bytes:
    """An MTData2 message of ``sample`` (float32 items, as an MTi sends by default).

    Items, in order: packet counter (if ``counter`` is given, taken modulo 2^16),
    SampleTimeFine (round(t * 10000) modulo 2^32), quaternion (w, x, y, z; if given),
    acceleration, rate of turn, magnetic field (as multiples of ``mag_scale`` uT).
    """
    items = []
    if counter is not None:
        items.append(_item(PACKET_COUNTER, struct.pack(">H", counter % 65536)))
    items.append(_item(SAMPLE_TIME_FINE, struct.pack(">I", round(sample.t * TICKS_PER_S) % 2**32)))
    if quaternion is not None:
        items.append(_item(QUATERNION, struct.pack(">4f", *(float(c) for c in quaternion))))
    if sample.acc is not None:
        items.append(_item(ACCELERATION, _FLOAT3.pack(*sample.acc)))
    items.append(_item(RATE_OF_TURN, _FLOAT3.pack(*sample.gyr)))
    if sample.mag is not None:
        items.append(_item(MAGNETIC_FIELD, _FLOAT3.pack(*(m / mag_scale for m in sample.mag))))
    return build_message(MTDATA2, b"".join(items))
