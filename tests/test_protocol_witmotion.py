"""WitMotion 0x55 frames: the spec's real frames, grouping, resync, mag scale, round trip."""

import math
import struct
from datetime import datetime

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from imutrack.drivers.protocols.witmotion import WitMotionParser, decode_frame, encode
from imutrack.orientation.sample import Sample, Vec3

G = 9.80665
REAL_ACC = bytes.fromhex("5551440593FEF0F96D11E7")
REAL_TIME = bytes.fromhex("55500f0101000014dc00a6")


def frame(typ, words):
    body = struct.pack("<BBhhhh", 0x55, typ, *words)
    return body + bytes((sum(body) & 0xFF,))


def test_real_accel_frame_decodes_to_the_documented_values():
    assert sum(REAL_ACC[:10]) == 0x4E7
    typ, (ax, ay, az, temp) = decode_frame(REAL_ACC)
    assert typ == 0x51
    assert (ax / G, ay / G, az / G) == pytest.approx((0.658, -0.178, -0.758), abs=5e-4)
    assert temp == pytest.approx(44.61)


def test_real_time_frame_decodes_to_the_documented_date():
    assert decode_frame(REAL_TIME) == (0x50, datetime(2015, 1, 1, 0, 0, 20, 220000))


def test_bad_checksum_is_not_decoded():
    broken = REAL_ACC[:-1] + bytes(((REAL_ACC[-1] + 1) & 0xFF,))
    assert decode_frame(broken) is None


def test_parser_groups_the_real_accel_frame_with_a_gyro_frame():
    gyro = frame(0x52, (1000, -2000, 32767, 2500))
    p = WitMotionParser(frames="51,52")
    (s,) = p.feed(REAL_ACC + gyro, t_host=5.0)
    assert s.t == 5.0
    assert np.array(s.acc) / G == pytest.approx([0.658, -0.178, -0.758], abs=5e-4)
    expected = np.radians(np.array([1000, -2000, 32767]) / 32768 * 2000)
    assert np.array(s.gyr) == pytest.approx(expected, rel=1e-12)
    assert s.mag is None
    assert p.stats()["frames_good"] == 2


def period(k):
    return (frame(0x51, (k, 0, 2048, 0)) + frame(0x52, (k, 1, 2, 0))
            + frame(0x53, (0, 0, k, 0)) + frame(0x54, (100, -200, k, 0)))


def test_the_frame_set_is_learned_from_two_agreeing_periods_then_groups_close_at_once():
    unit = 2000 / 32768 * math.pi / 180
    p = WitMotionParser()

    def gx(chunk):
        return [round(s.gyr.x / unit) for s in p.feed(chunk, 0.0)]

    assert gx(period(1)) == []  # the set is unknown: period 1 might go on
    assert gx(period(2)) == [1]  # closed by the repeat of 0x51
    assert gx(period(3)) == [2, 3]  # second agreeing period: set learned, period 3 closes at once
    assert gx(period(4)) == [4]
    assert p.stats()["frame_set"] == ["51", "52", "53", "54"]


def test_mag_is_dropped_without_a_scale_and_scaled_with_one():
    p = WitMotionParser(frames="51,52,53,54")
    (s,) = p.feed(period(1), 0.0)
    assert s.mag is None and p.stats()["mag_dropped"] == 1
    p = WitMotionParser(frames="51,52,53,54", mag_scale="0.15")
    (s,) = p.feed(period(1), 0.0)
    assert s.mag == pytest.approx((15.0, -30.0, 0.15))


def test_frames_outside_the_configured_set_are_not_grouped():
    p = WitMotionParser(frames="51,52")
    reply = frame(0x5F, (1, 2, 3, 4))
    out = p.feed(period(1) + reply + period(2), 0.0)
    assert len(out) == 2 and all(s.mag is None for s in out)
    st = p.stats()
    assert st["groups_without_gyro"] == 0 and st["frames_good"] == 9


def test_group_without_gyro_is_counted_not_emitted():
    p = WitMotionParser(frames="51,52")
    out = p.feed(frame(0x51, (1, 2, 3, 0)) + frame(0x51, (1, 2, 3, 0)) + frame(0x52, (5, 5, 5, 0)), 0.0)
    assert len(out) == 1  # the first 0x51 alone was closed by the repeat, without gyro
    assert out[0].gyr.x == pytest.approx(5 * 2000 / 32768 * math.pi / 180)
    assert p.stats()["groups_without_gyro"] == 1


def test_resync_drops_one_byte_at_a_time_including_false_0x55_starts():
    good = period(7)
    # 0x55 0x51 with a wrong checksum, then noise with 0x55 and unknown types
    noise = b"\x55\x51" + bytes(9) + b"\x00\x55\x99\x55\x55\x01"
    p = WitMotionParser(frames="51,52,53,54")
    out = p.feed(noise + good + noise[:5] + good, 1.0)
    assert len(out) == 2
    assert all(round(s.gyr.x / (2000 / 32768 * math.pi / 180)) == 7 for s in out)
    st = p.stats()
    assert st["frames_bad"] >= 1 and st["bytes_skipped"] >= len(noise) + 5


def test_frames_split_across_chunks():
    data = period(1) + period(2)
    p = WitMotionParser(frames="51,52,53,54")
    out = [s for i in range(0, len(data), 3) for s in p.feed(data[i:i + 3], float(i))]
    assert len(out) == 2


def test_round_trip_within_quantisation():
    s = Sample(0.0, Vec3(0.5, -1.25, 3.0), Vec3(0.3, -9.7, 1.2), Vec3(25.0, -12.0, -41.0))
    q = Rotation.from_euler("ZYX", [0.7, -0.3, 1.1]).as_quat()  # x, y, z, w
    q = (q[3], q[0], q[1], q[2])
    data = encode(s, q, mag_scale=0.1)
    (got,) = WitMotionParser(frames="51,52,53,54,59", mag_scale=0.1).feed(data, 2.5)
    assert got.t == 2.5
    assert got.gyr == pytest.approx(s.gyr, abs=0.5 * 2000 / 32768 * math.pi / 180)
    assert got.acc == pytest.approx(s.acc, abs=0.5 * 16 / 32768 * G)
    assert got.mag == pytest.approx(s.mag, abs=0.05)
    frames = [data[i:i + 11] for i in range(0, len(data), 11)]
    decoded = dict(decode_frame(f) for f in frames)
    roll, pitch, yaw, _ = decoded[0x53]
    assert (yaw, pitch, roll) == pytest.approx((0.7, -0.3, 1.1), abs=math.pi / 32768)
    assert decoded[0x59] == pytest.approx(q, abs=1 / 32768)


def test_encoder_saturates_beyond_range():
    data = encode(Sample(0.0, Vec3(100.0, -100.0, 0.0), Vec3(0.0, 0.0, 1000.0)))
    _, (gx, gy, gz, _) = decode_frame(data[11:22])
    assert gx == pytest.approx(32767 / 32768 * 2000 * math.pi / 180)
    assert gy == pytest.approx(-2000 * math.pi / 180)


def test_bad_options_raise_clear_errors():
    with pytest.raises(ValueError, match="mag_scale"):
        WitMotionParser(mag_scale="-1")
    with pytest.raises(ValueError, match="including 52"):
        WitMotionParser(frames="51,54")
    with pytest.raises(ValueError, match="hex"):
        WitMotionParser(frames="zz")
