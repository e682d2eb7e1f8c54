"""VectorNav ASCII: the spec's real $VNYMR line, XOR/CRC16/XX checksums, appended fields."""

import functools
import operator

import pytest

from imutrack.drivers.protocols.vectornav import VectorNavParser, encode
from imutrack.orientation.sample import Sample, Vec3

REAL = (b"$VNYMR,-095.878,+008.933,-009.419,+00.1785,+00.1474,+00.5479,+00.252,-03.706,-03.874,"
        b"-01.012502,-00.234810,+00.247165*66")


def vectornav_crc(data: bytes) -> int:
    """CRC16 exactly as VectorNav's user manual writes it (an independent oracle)."""
    crc = 0
    for b in data:
        crc = ((crc >> 8) | (crc << 8)) & 0xFFFF
        crc ^= b
        crc ^= (crc & 0xFF) >> 4
        crc ^= (crc << 12) & 0xFFFF
        crc ^= ((crc & 0xFF) << 5) & 0xFFFF
    return crc


def body(line: bytes) -> bytes:
    return line[1:line.index(b"*")]


def test_real_line_checksum_is_the_xor_between_dollar_and_star():
    assert functools.reduce(operator.xor, body(REAL)) == 0x66


def test_real_line_decodes_to_the_documented_values():
    p = VectorNavParser()
    (s,) = p.feed(REAL + b"\r\n", t_host=3.0)
    assert s.t == 3.0
    assert s.mag == pytest.approx((17.85, 14.74, 54.79))  # gauss * 100
    assert s.acc == pytest.approx((0.252, -3.706, -3.874))
    assert s.gyr == pytest.approx((-1.012502, -0.234810, 0.247165))
    assert p.stats()["frames_good"] == 1


def test_crc16_and_no_checksum_are_accepted_and_a_wrong_checksum_is_not():
    crc_line = b"$" + body(REAL) + b"*%04X\r\n" % vectornav_crc(body(REAL))
    none_line = b"$" + body(REAL) + b"*XX\r\n"
    bad_xor = REAL.replace(b"*66", b"*67") + b"\r\n"
    bad_crc = b"$" + body(REAL) + b"*%04X\r\n" % (vectornav_crc(body(REAL)) ^ 1)
    p = VectorNavParser()
    out = p.feed(crc_line + none_line + bad_xor + bad_crc, 0.0)
    assert len(out) == 2
    assert p.stats()["frames_bad"] == 2


def test_appended_fields_are_ignored():
    line_body = body(REAL) + b",T0000000543"
    line = b"$" + line_body + b"*%02X\r\n" % functools.reduce(operator.xor, line_body)
    (s,) = VectorNavParser().feed(line, 0.0)
    assert s.gyr == pytest.approx((-1.012502, -0.234810, 0.247165))


def test_garbage_before_dollar_is_skipped_and_other_messages_counted():
    rrg = b"$VNRRG,01,VN-100*XX\r\n"
    p = VectorNavParser()
    out = p.feed(b"\x00\xffjunk" + REAL + b"\r\n" + rrg + b"$VNYMR,1,2*XX\r\n", 0.0)
    assert len(out) == 1
    st = p.stats()
    assert st["bytes_skipped"] == 6 and st["lines_skipped"] == 1 and st["frames_bad"] == 1


def test_nan_is_rejected():
    line_body = body(REAL).replace(b"+00.252", b"nan")
    line = b"$" + line_body + b"*%02X\r\n" % functools.reduce(operator.xor, line_body)
    p = VectorNavParser()
    assert p.feed(line, 0.0) == [] and p.stats()["values_rejected"] == 1


@pytest.mark.parametrize("message", ["VNYMR", "VNQMR", "VNIMU"])
@pytest.mark.parametrize("checksum", ["xor", "crc", "none"])
def test_round_trip(message, checksum):
    s = Sample(0.0, Vec3(0.123456, -1.5, 2.25), Vec3(0.5, -9.81, 0.125), Vec3(21.5, -4.25, -43.0))
    q = (0.9, 0.1, -0.3, 0.2)
    q = tuple(c / sum(x * x for x in q) ** 0.5 for c in q)
    line = encode(s, q, message=message, checksum=checksum)
    assert line.startswith(b"$" + message.encode())
    (got,) = VectorNavParser().feed(line, 1.0)
    assert got.gyr == pytest.approx(s.gyr, abs=1e-6)
    assert got.acc == pytest.approx(s.acc, abs=1e-3)
    assert got.mag == pytest.approx(s.mag, abs=0.01)


def test_encoder_crc_matches_vectornav_algorithm():
    line = encode(Sample(0.0, Vec3(0, 0, 0), Vec3(0, 0, -9.8), Vec3(20, 0, 40)), checksum="crc")
    assert int(line[line.index(b"*") + 1:].strip(), 16) == vectornav_crc(body(line))


def test_encoder_needs_acc_and_mag():
    with pytest.raises(ValueError, match="acc and mag"):
        encode(Sample(0.0, Vec3(0, 0, 0)))
