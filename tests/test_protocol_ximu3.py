"""x-IMU3 ASCII: I and M messages, device timestamps, JSON replies."""

import math

import pytest

from imutrack.drivers.protocols.ximu3 import XImu3Parser, encode
from imutrack.orientation.sample import Sample, Vec3

G = 9.80665


def test_inertial_message_units_and_device_time():
    p = XImu3Parser()
    (s,) = p.feed(b"I,1234567,90.0,-180.0,0.5,0.0,0.0,1.0\r\n", t_host=99.0)
    assert s.t == pytest.approx(1.234567)
    assert s.gyr == pytest.approx((math.pi / 2, -math.pi, math.radians(0.5)))
    assert s.acc == pytest.approx((0, 0, G))
    assert s.mag is None


def test_latest_mag_goes_with_next_inertial_sample_once():
    p = XImu3Parser(mag_scale=2.0)
    out = p.feed(b"M,10,1.0,-2.0,3.0\nI,20,0,0,0,0,0,1\nI,30,0,0,0,0,0,1\n", 0.0)
    assert [s.mag for s in out] == [(2.0, -4.0, 6.0), None]


def test_mag_without_scale_is_dropped_and_counted():
    p = XImu3Parser()
    (s,) = p.feed(b"M,10,1,2,3\nI,20,0,0,0,0,0,1\n", 0.0)
    assert s.mag is None and p.stats()["mag_dropped"] == 1


def test_json_replies_and_other_messages_are_skipped():
    p = XImu3Parser()
    data = (b'{"ping":{"interface":"USB","deviceName":"x-IMU3"}}\n'
            b"Q,40,1.0,0.0,0.0,0.0\nT,40,25.0\nI,50,1,2,3,0,0,1\nI,5x,1,2,3,0,0,1\nI,60,1,2,3,nan,0,1\n")
    out = p.feed(data, 0.0)
    assert len(out) == 1
    st = p.stats()
    assert st["lines_skipped"] == 3 and st["frames_bad"] == 1 and st["values_rejected"] == 1


def test_round_trip():
    s = Sample(12.5, Vec3(0.5, -0.25, 1.0), Vec3(1.0, -2.0, 9.5), Vec3(25.0, -10.0, 40.0))
    (got,) = XImu3Parser(mag_scale=1.0).feed(encode(s, (1, 0, 0, 0)), 0.0)
    assert got.t == 12.5
    assert got.gyr == pytest.approx(s.gyr, abs=math.radians(1e-4))
    assert got.acc == pytest.approx(s.acc, abs=1e-4 * G)
    assert got.mag == pytest.approx(s.mag, abs=1e-4)
