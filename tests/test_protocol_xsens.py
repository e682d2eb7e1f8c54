"""Xsens MTData2: messages built by hand from the spec, counters, time wrap, formats, resync."""

import struct

import pytest

from imutrack.drivers.protocols.xsens import XsensParser, build_message, encode
from imutrack.orientation.sample import Sample, Vec3


def item(did, fmt, *values):
    data = struct.pack(">" + fmt, *values)
    return struct.pack(">HB", did, len(data)) + data


def message(payload, mid=0x36):
    """FA FF MID LEN payload CS, written from the spec (not with the module's helper)."""
    if len(payload) < 255:
        body = bytes((0xFF, mid, len(payload))) + payload
    else:
        body = bytes((0xFF, mid, 0xFF)) + struct.pack(">H", len(payload)) + payload
    cs = (-sum(body)) & 0xFF
    assert (sum(body) + cs) & 0xFF == 0
    return b"\xfa" + body + bytes((cs,))


def standard(counter, ticks, gyr=(0.1, -0.2, 0.3), acc=(0.0, 0.5, 9.8), mag=(0.4, -0.1, -0.9)):
    return message(item(0x1020, "H", counter) + item(0x1060, "I", ticks)
                   + item(0x2010, "4f", 1, 0, 0, 0) + item(0x4020, "3f", *acc)
                   + item(0x8020, "3f", *gyr) + item(0xC020, "3f", *mag))


def test_decodes_items_and_device_time():
    p = XsensParser(mag_scale=50)
    (s,) = p.feed(standard(7, 123456), t_host=99.0)
    assert s.t == pytest.approx(12.3456)
    assert s.gyr == pytest.approx((0.1, -0.2, 0.3), rel=1e-6)
    assert s.acc == pytest.approx((0.0, 0.5, 9.8), rel=1e-6)
    assert s.mag == pytest.approx((20.0, -5.0, -45.0), rel=1e-6)


def test_mag_without_scale_is_dropped_and_counted():
    p = XsensParser()
    (s,) = p.feed(standard(1, 0), 0.0)
    assert s.mag is None and p.stats()["mag_dropped"] == 1


def test_sample_time_fine_unwraps_over_u32():
    p = XsensParser()
    ticks = [2**32 - 200, 2**32 - 100, 0, 100]
    out = [s for k, t in enumerate(ticks) for s in p.feed(standard(k, t), 0.0)]
    dts = [b.t - a.t for a, b in zip(out, out[1:])]
    assert dts == pytest.approx([0.01, 0.01, 0.01])


def test_packet_counter_gaps_and_wrap():
    p = XsensParser()
    for c in (65534, 65535, 0, 3):  # wrap without loss, then two lost (1, 2)
        p.feed(standard(c, c), 0.0)
    assert p.stats()["packets_lost"] == 2


def test_unknown_items_are_skipped_by_size_and_extended_length_works():
    filler = b"".join(item(0x7FF0 + k, "250s", bytes(250)) for k in range(2))
    payload = filler + item(0x8020, "3f", 1.0, 2.0, 3.0) + item(0x1060, "I", 10)
    msg = message(payload)
    assert msg[3] == 0xFF and struct.unpack(">H", msg[4:6])[0] == len(payload) > 255
    (s,) = XsensParser().feed(msg, 0.0)
    assert s.gyr == (1.0, 2.0, 3.0) and s.acc is None and s.t == pytest.approx(1e-3)


def test_fixed_point_and_double_formats():
    payload = (item(0x8021, "3i", 1 << 20, -(1 << 19), 3 << 18)  # 12.20: 1, -0.5, 0.75
               + item(0x4023, "3d", 0.1, 0.2, 9.75)
               + item(0xC022, "IhIhIh", 1 << 31, 1, 0, -2, 1 << 30, 0))  # 16.32: 1.5, -2, 0.25
    (s,) = XsensParser(mag_scale=1).feed(message(payload), 0.0)
    assert s.gyr == (1.0, -0.5, 0.75)
    assert s.acc == (0.1, 0.2, 9.75)
    assert s.mag == (1.5, -2.0, 0.25)


def test_bad_checksum_resyncs_to_next_message_and_other_mids_are_counted():
    good = standard(1, 1)
    broken = bytearray(standard(2, 2))
    broken[20] ^= 0x40
    wakeup = message(b"", mid=0x3E)
    p = XsensParser()
    out = p.feed(b"\xfa\x00\xfa" + bytes(broken) + wakeup + good, 0.0)
    assert len(out) == 1 and out[0].t == pytest.approx(1e-4)
    st = p.stats()
    assert st["frames_bad"] >= 1 and st["messages_other"] == 1


def test_overrunning_item_is_bad_and_missing_gyro_counted():
    p = XsensParser()
    assert p.feed(message(struct.pack(">HB", 0x8020, 12) + bytes(5)), 0.0) == []
    assert p.feed(message(item(0x4020, "3f", 0, 0, 9.8)), 0.0) == []
    st = p.stats()
    assert st["frames_bad"] == 1 and st["messages_without_gyro"] == 1


def test_nan_is_rejected():
    p = XsensParser()
    assert p.feed(standard(1, 1, gyr=(float("nan"), 0, 0)), 0.0) == []
    assert p.stats()["values_rejected"] == 1


def test_layout_change_is_followed():
    p = XsensParser()
    a = message(item(0x8020, "3f", 1, 2, 3) + item(0x1060, "I", 5))
    b = message(item(0x1060, "I", 6) + item(0x8020, "3f", 4, 5, 6))  # same length, other order
    out = p.feed(a + b + a, 0.0)
    assert [s.gyr for s in out] == [(1, 2, 3), (4, 5, 6), (1, 2, 3)]


def test_round_trip_and_build_message_matches_spec():
    s = Sample(3.25, Vec3(0.5, -1.0, 2.0), Vec3(0.1, 0.2, 9.7), Vec3(20.0, -10.0, -40.0))
    data = encode(s, (1.0, 0.0, 0.0, 0.0), counter=9, mag_scale=50.0)
    assert build_message(0x36, data[4:-1]) == data == message(data[4:-1])
    (got,) = XsensParser(mag_scale=50.0).feed(data, 0.0)
    assert got.t == pytest.approx(3.25)
    assert got.gyr == pytest.approx(s.gyr, rel=1e-6)
    assert got.acc == pytest.approx(s.acc, rel=1e-6)
    assert got.mag == pytest.approx(s.mag, rel=1e-6)
