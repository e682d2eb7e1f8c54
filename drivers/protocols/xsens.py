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

Other items are skipped by their size. (A payload layout, i.e. its sequence of item
ids and sizes, is compiled once into one ``struct`` call and reused while the
device keeps it.) Messages with another MID (acknowledgements,
wake-up, errors) count in ``messages_other``; an MTData2 without rate of turn counts
in ``messages_without_gyro``; a payload with a nan or inf anywhere counts in
``values_rejected``; a payload whose items overrun it counts in
``frames_bad``. Resync: a message that fails its checksum counts in ``frames_bad`` and
the scan resumes one byte after its preamble. A declared length above
``MAX_PAYLOAD`` is taken as a corrupt header, and so is a header whose message is
still incomplete while a complete valid message already follows it (a corrupted
length must not hold up the messages behind it until its end arrives). A message without SampleTimeFine is
stamped with the host arrival time.
"""

from __future__ import annotations

import struct
from math import hypot
from operator import itemgetter

from imutrack.orientation.sample import Sample, Vec3

from ..timestamps import CounterUnwrapper
from .base import VALUE_LIMIT, Parser, new_vec3, parse_mag_scale

__all__ = ["XsensParser", "encode", "build_message", "OPTIONS"]

OPTIONS = ("mag_scale",)
MTDATA2 = 0x36
PACKET_COUNTER, SAMPLE_TIME_FINE = 0x1020, 0x1060
QUATERNION, ACCELERATION, RATE_OF_TURN, MAGNETIC_FIELD = 0x2010, 0x4020, 0x8020, 0xC020
MAX_PAYLOAD = 2048
TICKS_PER_S = 10000.0
_FLOAT3 = struct.Struct(">3f")
#: number format code -> (struct codes of a 3-vector, its size in bytes)
_VECTOR_CODES = {0: ("3f", 12), 1: ("3i", 12), 2: ("IhIhIh", 18), 3: ("3d", 24)}
_VECTOR_KINDS = {RATE_OF_TURN: "gyr", ACCELERATION: "acc", MAGNETIC_FIELD: "mag"}


def _vector(v: tuple, k: int, fmt: int) -> tuple:
    """The 3-vector starting at v[k] of an unpacked payload, in format ``fmt`` (0..3)."""
    if fmt == 0 or fmt == 3:
        return v[k:k + 3]
    if fmt == 1:  # 12.20 fixed point
        return (v[k] / 1048576.0, v[k + 1] / 1048576.0, v[k + 2] / 1048576.0)
    # 16.32 fixed point: 32-bit fraction then signed 16-bit integer part, value = int48 / 2^32.
    return tuple((v[k + 2 * a + 1] * 4294967296 + v[k + 2 * a]) / 4294967296.0 for a in range(3))


class _Layout:
    """How to unpack one MTData2 payload layout (its item ids and sizes) with a single struct call.

    ``gyr``, ``acc``, ``mag``: (index in the unpacked tuple, format code) or None;
    ``ticks_at``, ``counter_at``: an index or -1. A payload has this layout when its
    length is ``size`` and its unpacked item headers equal ``headers``.
    """

    __slots__ = ("size", "unpack_from", "pick_headers", "headers", "gyr", "acc", "mag", "ticks_at", "counter_at")

    def __init__(self, buf: bytes, j: int, stop: int) -> None:
        """Compile the layout of buf[j:stop]; raises ValueError when the items do not tile it."""
        codes = [">"]
        header_at: list[int] = []
        headers: list[int] = []
        vectors: dict[str, tuple[int, int]] = {}  # kind -> (index, format code)
        ticks_at = counter_at = -1
        count = 0  # values unpacked so far
        start = j
        while j + 3 <= stop:
            did = (buf[j] << 8) | buf[j + 1]
            size = buf[j + 2]
            j += 3
            if j + size > stop:
                raise ValueError("an item overruns the payload")
            header_at += [count, count + 1]
            headers += [did, size]
            codes.append("HB")
            count += 2
            kind = _VECTOR_KINDS.get(did & 0xFFF0)
            if kind is not None:
                code, expected = _VECTOR_CODES[did & 0x3]
                if size != expected:
                    raise ValueError(f"item {did:#06x} has {size} bytes, expected {expected}")
                vectors[kind] = (count, did & 0x3)
                codes.append(code)
                count += len(struct.Struct(">" + code).unpack(bytes(expected)))
            elif did == SAMPLE_TIME_FINE and size == 4:
                ticks_at = count
                codes.append("I")
                count += 1
            elif did == PACKET_COUNTER and size == 2:
                counter_at = count
                codes.append("H")
                count += 1
            elif size:
                codes.append(f"{size}x")
            j += size
        if j != stop:
            raise ValueError("trailing bytes after the last item")
        self.size = stop - start
        self.unpack_from = struct.Struct("".join(codes)).unpack_from
        self.pick_headers = itemgetter(*header_at) if header_at else (lambda v: ())
        self.headers = tuple(headers)
        self.gyr, self.acc, self.mag = vectors.get("gyr"), vectors.get("acc"), vectors.get("mag")
        self.ticks_at, self.counter_at = ticks_at, counter_at


def _complete_message_in(buf: bytes, start: int) -> bool:
    """Whether a complete message with a valid checksum begins in buf[start:]."""
    n = len(buf)
    i = buf.find(b"\xfa\xff", start)
    while i >= 0 and i + 4 <= n:
        length, head = buf[i + 3], 4
        if length == 0xFF and i + 6 <= n:
            length, head = (buf[i + 4] << 8) | buf[i + 5], 6
        end = i + head + length + 1
        if end <= n and not sum(buf[i + 1:end]) & 0xFF:
            return True
        i = buf.find(b"\xfa\xff", i + 1)
    return False


class XsensParser(Parser):
    """Parser of Xsens MTData2 messages (see the module docstring)."""

    name = "xsens"
    has_device_time = True

    def __init__(self, mag_scale=None) -> None:
        super().__init__()
        self._mag_scale = parse_mag_scale(mag_scale)
        if self._mag_scale is not None:
            self.sensors = frozenset({"gyr", "acc", "mag"})
        self.messages_other = 0
        self.messages_without_gyro = 0
        self._ticks = CounterUnwrapper(2**32)
        self._reset_stream()

    def _reset_stream(self) -> None:
        self._ticks.reset()
        self._last_counter = None
        self._layout: _Layout | None = None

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
            if (length > MAX_PAYLOAD or (end <= n and sum(buf[i + 1:end]) & 0xFF)
                    or (end > n and _complete_message_in(buf, i + 2))):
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
        layout = self._layout
        v = None
        if layout is not None and layout.size == stop - j:
            v = layout.unpack_from(buf, j)
            if layout.pick_headers(v) != layout.headers:
                v = None
        if layout is None or v is None:  # first message, or the device changed its output configuration
            try:
                layout = self._layout = _Layout(buf, j, stop)
            except ValueError:
                self.frames_bad += 1
                return
            v = layout.unpack_from(buf, j)
        k = layout.counter_at
        if k >= 0:
            counter = v[k]
            last = self._last_counter
            if last is not None and counter != last:
                self.packets_lost += ((counter - last) & 0xFFFF) - 1
            self._last_counter = counter
        if layout.gyr is None:
            self.messages_without_gyro += 1
            return
        if not hypot(*v) < VALUE_LIMIT:  # nan, inf, or beyond any unit conversion
            self.values_rejected += 1
            return
        gyr = _vector(v, *layout.gyr)
        acc = None if layout.acc is None else new_vec3(Vec3, _vector(v, *layout.acc))
        mag = None
        if layout.mag is not None:
            scale = self._mag_scale
            if scale is None:
                self.mag_dropped += 1
            else:
                m = _vector(v, *layout.mag)
                mag = new_vec3(Vec3, (m[0] * scale, m[1] * scale, m[2] * scale))
        k = layout.ticks_at
        t = t_host if k < 0 else self._ticks.unwrap(v[k]) / TICKS_PER_S
        out.append(Sample(t, new_vec3(Vec3, gyr), acc, mag))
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
