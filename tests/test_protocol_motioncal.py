"""Adafruit MotionCal Raw:/Uni: records."""

import math

import pytest

from imutrack.drivers.protocols.motioncal import MotionCalParser, encode
from imutrack.orientation.sample import Sample, Vec3

G = 9.80665


def test_raw_record_scales():
    (s,) = MotionCalParser().feed(b"Raw:0,-8192,16384,16,-32,0,100,-250,5\r", 1.0)
    assert s.acc == pytest.approx((0, -G, 2 * G))
    assert s.gyr == pytest.approx((math.radians(1), math.radians(-2), 0))
    assert s.mag == pytest.approx((10.0, -25.0, 0.5))
    assert s.t == 1.0


def test_uni_record_is_si_and_lf_is_ignored_anywhere():
    p = MotionCalParser()
    out = p.feed(b"\nUni:0.1,0.2,9.8,0.01,0.02,0.03,20.5,-3.0,40.0\r\nUni:1,2,3,4,5,6,7,8,9\r", 0.0)
    assert [s.gyr for s in out] == [(0.01, 0.02, 0.03), (4, 5, 6)]
    assert out[0].acc == (0.1, 0.2, 9.8) and out[0].mag == (20.5, -3.0, 40.0)


def test_other_records_and_bad_ones_are_counted():
    p = MotionCalParser()
    out = p.feed(b"Ori: 1.0,2.0,3.0\r\nRaw:1,2,3\r\nRaw:1,2,3,4,5,6,7,8,nan\r\nRaw:1,2,3,4,5,6,7,8,x\r", 0.0)
    assert out == []
    st = p.stats()
    assert st["lines_skipped"] == 1 and st["frames_bad"] == 2 and st["values_rejected"] == 1


def test_a_record_waits_for_its_cr():
    p = MotionCalParser()
    assert p.feed(b"Raw:0,0,8192,0,0,0,0,0", 0.0) == []
    assert len(p.feed(b",0\r", 0.0)) == 1


@pytest.mark.parametrize("record", ["Raw", "Uni"])
def test_round_trip(record):
    s = Sample(0.0, Vec3(0.5, -0.25, 1.0), Vec3(1.0, -2.0, 9.5), Vec3(25.0, -10.0, 40.0))
    (got,) = MotionCalParser().feed(encode(s, record=record), 0.0)
    tol = {"Raw": (0.5 * math.radians(1 / 16), 0.5 * G / 8192, 0.05), "Uni": (1e-5, 1e-5, 1e-4)}[record]
    assert got.gyr == pytest.approx(s.gyr, abs=tol[0])
    assert got.acc == pytest.approx(s.acc, abs=tol[1])
    assert got.mag == pytest.approx(s.mag, abs=tol[2])
