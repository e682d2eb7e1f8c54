"""Generic text lines (column map, units) and imutrack's own $IMU line format."""

import functools
import math
import operator
import re

import pytest

from imutrack.drivers.protocols import imuline
from imutrack.drivers.protocols.imuline import ImuLineParser
from imutrack.drivers.protocols.text import TextParser
from imutrack.drivers.protocols.text import encode as text_encode
from imutrack.orientation.sample import Sample, Vec3

G = 9.80665
D = math.pi / 180


def test_columns_and_units():
    p = TextParser(columns="t,ax,ay,az,gx,gy,gz", gyro="deg/s", acc="g", time="ms")
    (s,) = p.feed(b"1500,0.00,0.50,1.00,90.00,-45.00,180.00\r\n", t_host=7.0)
    assert s.t == pytest.approx(1.5)
    assert s.acc == pytest.approx((0.0, 0.5 * G, G))
    assert s.gyr == pytest.approx((math.pi / 2, -math.pi / 4, math.pi))
    assert s.mag is None and p.has_device_time


def test_ignored_columns_other_order_and_host_time():
    p = TextParser(columns="gz,gy,gx,_,mx,my,mz", gyro="rad/s", mag="G", sep="space")
    (s,) = p.feed(b"3  2\t1 temp? 0.5 -0.25 0.1\n", t_host=4.5)
    assert s.t == 4.5 and not p.has_device_time
    assert s.gyr == (1.0, 2.0, 3.0)
    assert s.mag == pytest.approx((50.0, -25.0, 10.0))


def test_mpu6050_raw_counts():
    p = TextParser(columns="ax,ay,az,gx,gy,gz", gyro="mpu6050", acc="mpu6050")
    (s,) = p.feed(b"0,0,16384,131,0,-262\n", 0.0)
    assert s.acc == pytest.approx((0, 0, G))
    assert s.gyr == pytest.approx((D, 0, -2 * D))


def test_banners_headers_and_nonfinite_values_are_counted_not_decoded():
    p = TextParser(columns="t,ax,ay,az,gx,gy,gz")
    data = (b"\xff\x00garbage\r\nMPU6050 Found!\r\nSend any character to begin\r\n"
            b"t,ax,ay,az,gx,gy,gz\r\n# comment\r\n\r\n"
            b"10,0,0,1,nan,0,0\r\n20,0,0,1,inf,0,0\r\n30,0,0,ovf,0,0,0\r\n40,0,0,1,-inf,0,0\r\n"
            b"50,0,0,1\r\n60,0,0,1,0,0,0\r\n")
    out = p.feed(data, 0.0)
    assert [s.t for s in out] == [pytest.approx(0.06)]
    st = p.stats()
    assert st["lines_skipped"] == 4  # two banners, header, comment
    assert st["values_rejected"] == 4
    assert st["frames_bad"] == 2  # binary noise line, short line


def test_millis_wraparound_is_unwrapped():
    p = TextParser(columns="t,gx,gy,gz", time="ms")
    out = p.feed(b"4294967290,0,0,0\n4294967295,0,0,0\n4,0,0,0\n", 0.0)
    assert [s.t for s in out] == pytest.approx([4294967.290, 4294967.295, 4294967.300])


def test_option_errors():
    with pytest.raises(ValueError, match="column map"):
        TextParser()
    with pytest.raises(ValueError, match="no gyro"):
        TextParser(columns="ax,ay,az")
    with pytest.raises(ValueError, match="all of ax"):
        TextParser(columns="ax,gx,gy,gz")
    with pytest.raises(ValueError, match="unknown column"):
        TextParser(columns="gx,gy,gz,q")
    with pytest.raises(ValueError, match="gyro unit"):
        TextParser(columns="gx,gy,gz", gyro="rpm")


def test_text_round_trip():
    s = Sample(12.345, Vec3(0.1, -0.2, 0.3), Vec3(0.5, -0.25, 9.75), Vec3(20.0, -5.0, -40.0))
    for time in ("s", "ms", "us"):
        kw = dict(columns="t,ax,ay,az,gx,gy,gz,mx,my,mz", gyro="deg/s", acc="g", mag="uT", time=time)
        (got,) = TextParser(**kw).feed(text_encode(s, **kw), 0.0)
        assert got.t == pytest.approx(s.t, abs=1e-3)
        assert got.gyr == pytest.approx(s.gyr, rel=1e-6)
        assert got.acc == pytest.approx(s.acc, rel=1e-6)
        assert got.mag == pytest.approx(s.mag, rel=1e-6)


# -- imutrack $IMU lines ------------------------------------------------------------------

def doc_example() -> bytes:
    (line,) = re.findall(r"^\s+(\$IMU,\d\S+)$", imuline.__doc__, re.M)
    return line.encode()


def test_documented_example_is_valid_and_decodes_as_documented():
    line = doc_example()
    body, checksum = line[1:].split(b"*")
    assert functools.reduce(operator.xor, body) == int(checksum, 16)
    (s,) = ImuLineParser().feed(line + b"\r\n", 0.0)
    assert s.t == pytest.approx(1.0)
    assert s.gyr == (0.001, -0.002, 0.0005)
    assert s.acc == (0.03, -0.01, 9.81)
    assert s.mag == (21.5, -3.2, -40.1)


def imu_line(text: str) -> bytes:
    raw = text.encode()
    return b"$" + raw + b"*%02x\n" % functools.reduce(operator.xor, raw)


def test_optional_acc_and_mag_and_lowercase_checksum():
    out = ImuLineParser().feed(imu_line("IMU,5,1,2,3") + imu_line("IMU,6,1,2,3,4,5,6"), 0.0)
    assert [(s.acc, s.mag) for s in out] == [(None, None), ((4, 5, 6), None)]


def test_bad_checksum_wrong_field_count_and_debug_lines():
    good = imu_line("IMU,1000,0.1,0.2,0.3,0,0,9.8")
    bad = good.replace(b"0.1,", b"0.2,")
    p = ImuLineParser()
    out = p.feed(b"booting...\r\n" + bad + imu_line("IMU,7,1,2") + b"xx" + good + imu_line("IMU,-5,1,2,3"), 0.0)
    assert len(out) == 1 and out[0].gyr == (0.1, 0.2, 0.3)
    st = p.stats()
    assert st["frames_bad"] == 3 and st["lines_skipped"] == 1 and st["bytes_skipped"] == 2


def test_micros_wraparound_and_nan():
    p = ImuLineParser()
    out = p.feed(imu_line("IMU,4294967000,0,0,0") + imu_line("IMU,704,0,0,0") + imu_line("IMU,800,nan,0,0"), 0.0)
    assert out[1].t - out[0].t == pytest.approx(1e-3)
    assert p.stats()["values_rejected"] == 1


def test_imutrack_round_trip():
    s = Sample(4000.000123, Vec3(0.1, -0.2, 0.3), Vec3(0.5, -0.25, 9.75), Vec3(20.0, -5.0, -40.0))
    (got,) = ImuLineParser().feed(imuline.encode(s), 0.0)
    assert got.t == pytest.approx(s.t, abs=1e-6)  # below 2^32 us, no wrap
    assert got.gyr == pytest.approx(s.gyr, rel=1e-6)
    assert got.acc == pytest.approx(s.acc, rel=1e-6)
    assert got.mag == pytest.approx(s.mag, rel=1e-6)
