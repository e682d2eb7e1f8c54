"""WitMotion binary frames (WT901, JY901, HWT901B, HWT905, BWT901CL, WT61).

Frame (11 bytes): ``55 TT w0 w1 w2 w3 CS``: type TT, four int16 little-endian words,
CS = (sum of the first 10 bytes) & 0xFF. Types decoded: 0x51 accelerometer
(raw/32768*16 g), 0x52 gyro (raw/32768*2000 deg/s), 0x54 magnetometer (raw counts),
and, for ``decode_frame`` only, 0x50 time, 0x53 angle and 0x59 quaternion (they are
not part of a Sample). The 4th word of 0x51/0x52 is temperature (raw/100 degC) on
most models.

Resynchronisation, as WitMotion specifies it: when byte 0 is not 0x55 or byte 1 is not
a known type, one byte is dropped; when the checksum fails (``frames_bad``), one byte
is dropped and the scan goes on (0x55 also occurs inside payloads).

Grouping: one Sample is made from the frames of one output period. A device sends
a period's frames in ascending type order (0x50 time, 0x51 accel, ... 0x59
quaternion), so frames are collected in a group until either

* a frame arrives whose type is not above the previous frame's (the next period has
  begun): the group is closed and a new one started with that frame; or
* the group holds every type of the expected set: it is closed at once.

The expected set is the ``frames`` option (e.g. ``"51,52,54"``) or, without it, the
set of types learned from the stream: that of two consecutive groups closed by the
order rule with the same types (so one period corrupted by noise at start-up is not
learned). Until it is known, a group is emitted one period late, when the next
period's first frame arrives. Once the set is known, frames of other types (such as
0x5F register replies) are checked and counted but not grouped. A group that lost a frame to noise still gives a
Sample (without that reading) when it has the gyro; a closed group without a gyro
frame gives none (``groups_without_gyro``). The Sample is stamped with the host
arrival time of the chunk that closed the group.

Magnetometer counts have no fixed unit (it depends on the model's MAGTYPE register):
give ``mag_scale`` in uT per count (e.g. from the datasheet, or the local field
strength divided by the count magnitude); without it the magnetometer is dropped
(``mag_dropped``).
"""

from __future__ import annotations

import struct
from datetime import datetime

import numpy as np

from imutrack.orientation.quaternion import to_euler_zyx
from imutrack.orientation.sample import Sample, Vec3

from .base import Parser, new_vec3, parse_mag_scale
from .units import DEG, G

__all__ = ["WitMotionParser", "encode", "decode_frame", "OPTIONS"]

OPTIONS = ("mag_scale", "frames")
ACC_SCALE = 16.0 / 32768.0 * G  # m/s^2 per count
GYRO_SCALE = 2000.0 / 32768.0 * DEG  # rad/s per count
ANGLE_SCALE = 180.0 / 32768.0 * DEG  # rad per count
QUAT_SCALE = 1.0 / 32768.0
TIME, ACC, GYRO, ANGLE, MAG, QUAT = 0x50, 0x51, 0x52, 0x53, 0x54, 0x59
KNOWN_TYPES = frozenset((*range(0x50, 0x5B), 0x5F))
FRAME = struct.Struct("<BBhhhhB")
FRAME_SIZE = 11
_KNOWN_MASK = np.zeros(256, dtype=bool)
_KNOWN_MASK[list(KNOWN_TYPES)] = True
_NUMPY_RUN = 8  # frames from which a run is checked with numpy


def _parse_frames_option(frames) -> frozenset | None:
    if frames is None:
        return None
    items = frames if isinstance(frames, (list, tuple, set, frozenset)) else str(frames).split(",")
    try:
        types = frozenset(int(str(x).strip().removeprefix("0x"), 16) for x in items)
    except ValueError:
        raise ValueError(f"frames must be hex frame types like '51,52,54', got {frames!r}") from None
    if not types <= KNOWN_TYPES or GYRO not in types:
        raise ValueError(f"frames={frames!r} must be known WitMotion types (50..5A, 5F) including 52 (gyro)")
    return types


def _valid_run(buf: bytes, i: int) -> int:
    """How many valid frames follow each other from buf[i] (a 0x55): 0 if the first is not one.

    The first frame is checked in Python; a longer run (the normal case: a chunk of
    back-to-back frames) is then checked in one numpy pass instead of frame by frame.
    """
    if buf[i + 1] not in KNOWN_TYPES or sum(buf[i:i + 10]) & 0xFF != buf[i + 10]:
        return 0
    m = (len(buf) - i) // FRAME_SIZE
    if m < _NUMPY_RUN:
        return 1
    rows = np.frombuffer(buf, dtype=np.uint8, count=m * FRAME_SIZE, offset=i).reshape(m, FRAME_SIZE)
    valid = (rows[:, 0] == 0x55) & _KNOWN_MASK[rows[:, 1]] & (
        (rows[:, :10].sum(axis=1, dtype=np.uint32) & 0xFF) == rows[:, 10])
    return m if valid.all() else int(valid.argmin())


class WitMotionParser(Parser):
    """Parser of WitMotion 0x55 frames into one Sample per output period (see module docstring)."""

    name = "witmotion"

    def __init__(self, mag_scale=None, frames=None) -> None:
        super().__init__()
        self._mag_scale = parse_mag_scale(mag_scale)
        if self._mag_scale is not None:
            self.sensors = frozenset({"gyr", "acc", "mag"})
        self._configured = _parse_frames_option(frames)
        self.groups_without_gyro = 0
        self._reset_stream()

    def _reset_stream(self) -> None:
        self._group: dict[int, tuple] = {}
        self._last_type = 0  # type of the last frame added to the group
        self._expected = self._configured
        self._candidate: frozenset | None = None  # frame set of the last group closed by the order rule

    def _extra_stats(self) -> dict:
        expected = None if self._expected is None else sorted(f"{t:02X}" for t in self._expected)
        return {"groups_without_gyro": self.groups_without_gyro, "frame_set": expected}

    def _parse(self, buf: bytes, t_host: float, out: list[Sample]) -> int:
        iter_unpack = FRAME.iter_unpack
        group = self._group
        expected = self._expected
        last_type = self._last_type
        n = len(buf)
        i = 0
        skipped = bad = good = 0
        while i + FRAME_SIZE <= n:
            if buf[i] != 0x55:
                j = buf.find(b"\x55", i + 1)
                j = n if j < 0 else j
                skipped += j - i
                i = j
                continue
            run = _valid_run(buf, i)
            if not run:
                if buf[i + 1] in KNOWN_TYPES:
                    bad += 1  # checksum failure
                skipped += 1
                i += 1
                continue
            good += run
            end = i + run * FRAME_SIZE
            for frame in iter_unpack(buf[i:end]):
                typ = frame[1]
                if expected is not None and typ not in expected:
                    continue  # a type outside the set (e.g. a 0x5F register reply)
                if typ <= last_type and group:
                    if expected is None:
                        types = frozenset(group)
                        if types == self._candidate:
                            expected = self._expected = types
                        self._candidate = types
                    self._emit(group, t_host, out)
                    group = {}
                group[typ] = frame
                last_type = typ
                if expected is not None and len(group) >= len(expected) and expected <= group.keys():
                    self._emit(group, t_host, out)
                    group = {}
                    last_type = 0
            i = end
        self._group = group
        self._last_type = last_type
        self.bytes_skipped += skipped
        self.frames_bad += bad
        self.frames_good += good
        return i

    def _emit(self, group: dict, t_host: float, out: list[Sample]) -> None:
        g = group.get(GYRO)
        if g is None:
            self.groups_without_gyro += 1
            return
        gyr = new_vec3(Vec3, (g[2] * GYRO_SCALE, g[3] * GYRO_SCALE, g[4] * GYRO_SCALE))
        a = group.get(ACC)
        acc = None if a is None else new_vec3(Vec3, (a[2] * ACC_SCALE, a[3] * ACC_SCALE, a[4] * ACC_SCALE))
        m = group.get(MAG)
        mag = None
        if m is not None:
            scale = self._mag_scale
            if scale is None:
                self.mag_dropped += 1
            else:
                mag = new_vec3(Vec3, (m[2] * scale, m[3] * scale, m[4] * scale))
        out.append(Sample(t_host, gyr, acc, mag))


def decode_frame(frame: bytes):
    """``(type, values)`` of one 11-byte frame in SI units, or None if it is not a valid frame.

    0x50: a datetime; 0x51: (ax, ay, az m/s^2, degC); 0x52: (gx, gy, gz rad/s, degC);
    0x53: (roll, pitch, yaw rad, raw word); 0x54: (mx, my, mz counts, degC);
    0x59: (w, x, y, z); other types: the four raw int16 words.
    """
    frame = bytes(frame)
    if len(frame) != FRAME_SIZE or frame[0] != 0x55 or frame[1] not in KNOWN_TYPES:
        return None
    if sum(frame[:10]) & 0xFF != frame[10]:
        return None
    _, typ, a, b, c, d, _ = FRAME.unpack_from(frame)
    if typ == TIME:
        yy, mm, dd, hh, mi, ss = frame[2:8]
        ms = int.from_bytes(frame[8:10], "little")
        try:
            return typ, datetime(2000 + yy, mm, dd, hh, mi, ss, ms * 1000)
        except ValueError:
            return None
    if typ == ACC:
        return typ, (a * ACC_SCALE, b * ACC_SCALE, c * ACC_SCALE, d / 100.0)
    if typ == GYRO:
        return typ, (a * GYRO_SCALE, b * GYRO_SCALE, c * GYRO_SCALE, d / 100.0)
    if typ == ANGLE:
        return typ, (a * ANGLE_SCALE, b * ANGLE_SCALE, c * ANGLE_SCALE, d)
    if typ == MAG:
        return typ, (a, b, c, d / 100.0)
    if typ == QUAT:
        return typ, (a * QUAT_SCALE, b * QUAT_SCALE, c * QUAT_SCALE, d * QUAT_SCALE)
    return typ, (a, b, c, d)


def _counts(values, scale: float) -> list[int]:
    return [max(-32768, min(32767, round(v / scale))) for v in values]


def _frame(typ: int, words) -> bytes:
    body = struct.pack("<BBhhhh", 0x55, typ, *words)
    return body + bytes((sum(body) & 0xFF,))


def encode(sample: Sample, quaternion=None, *, mag_scale: float = 0.1, temperature: float = 25.0) -> bytes:
    """The frames of one output period: 0x51 (if acc), 0x52, 0x53 (if quaternion), 0x54 (if mag), 0x59 (if quaternion).

    ``quaternion`` (w, x, y, z) sensor-to-earth gives the angle frame (roll, pitch,
    yaw of the Z-Y-X sequence) and the quaternion frame. Magnetometer values are
    written as counts of ``mag_scale`` uT. Values beyond a frame's range saturate.
    """
    temp = round(temperature * 100)
    out = []
    if sample.acc is not None:
        out.append(_frame(ACC, _counts(sample.acc, ACC_SCALE) + [temp]))
    out.append(_frame(GYRO, _counts(sample.gyr, GYRO_SCALE) + [temp]))
    if quaternion is not None:
        yaw, pitch, roll = (float(x) for x in to_euler_zyx(quaternion))
        out.append(_frame(ANGLE, _counts((roll, pitch, yaw), ANGLE_SCALE) + [0]))
    if sample.mag is not None:
        out.append(_frame(MAG, _counts(sample.mag, mag_scale) + [temp]))
    if quaternion is not None:
        out.append(_frame(QUAT, _counts(quaternion, QUAT_SCALE)))
    return b"".join(out)
