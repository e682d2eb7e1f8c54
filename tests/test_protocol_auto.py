"""protocol=auto and the registry: detection of every protocol, no bytes lost, bounded look-ahead."""

import math

import pytest

from imutrack.drivers.protocols import PROTOCOLS, encoder, make_parser
from imutrack.orientation.sample import Sample, Vec3

#: protocol -> (parser options, encoder options) making every sample field survive
OPTIONS = {
    "witmotion": ({"mag_scale": "0.1"}, {"mag_scale": 0.1}),
    "xsens": ({"mag_scale": "50"}, {"mag_scale": 50.0}),
    "ximu3": ({"mag_scale": "1"}, {"mag_scale": 1.0}),
    "text": ({"columns": "t,ax,ay,az,gx,gy,gz,mx,my,mz"}, {}),
}
CONCRETE = [name for name in PROTOCOLS if name != "auto"]
BOOT_NOISE = b"\x00\xf0\xfe\r\nESP-ROM:esp32s3-20210327\r\nMPU6050 Found!\r\n"


def stream(name, n=12):
    enc = encoder(name)
    samples = [Sample(1.0 + 0.01 * k, Vec3(0.1 * k, -0.2, 0.3), Vec3(0.0, 0.5, 9.8), Vec3(20.0, -5.0, -40.0))
               for k in range(n)]
    q = (math.cos(0.1), 0.0, 0.0, math.sin(0.1))
    return samples, b"".join(enc(s, q, **OPTIONS.get(name, ({}, {}))[1]) for s in samples)


@pytest.mark.parametrize("name", CONCRETE)
def test_auto_detects_every_protocol_and_loses_nothing(name):
    samples, data = stream(name)
    direct = make_parser(name, **OPTIONS.get(name, ({}, {}))[0]).feed(data, 0.0)
    auto = make_parser("auto", **OPTIONS.get(name, ({}, {}))[0])
    out = []
    for i in range(0, len(data), 5):  # small chunks, as a slow port delivers them
        out += auto.feed(data[i:i + 5], float(i))
    assert auto.detected == name and auto.stats()["detected"] == name
    assert [s.gyr for s in out] == [s.gyr for s in direct]
    assert len(out) >= len(samples) - 1  # WitMotion's last group closes one period late


@pytest.mark.parametrize("name", ["imutrack", "xsens", "vectornav"])
def test_detection_after_boot_noise_and_long_garbage(name):
    samples, data = stream(name)
    auto = make_parser("auto", **OPTIONS.get(name, ({}, {}))[0])
    garbage = bytes(range(256)) * 8  # 2 KB, more than the look-ahead
    out = auto.feed(BOOT_NOISE, 0.0) + auto.feed(garbage, 0.1)
    assert out == [] and auto.detected is None
    assert auto.stats()["bytes_skipped"] >= len(garbage) + len(BOOT_NOISE) - auto.LOOKAHEAD
    out = auto.feed(data, 0.2)
    assert auto.detected == name and len(out) == len(samples)


def test_held_chunks_keep_their_arrival_times():
    _, data = stream("vectornav", 3)
    auto = make_parser("auto")
    first, rest = data[: len(data) // 3 + 5], data[len(data) // 3 + 5:]
    out = auto.feed(first, 1.0) + auto.feed(rest, 2.0)
    assert [s.t for s in out] == [1.0, 2.0, 2.0]


def test_nothing_is_detected_in_noise_and_text_needs_columns():
    auto = make_parser("auto")
    assert auto.feed(b"1.0,2.0,3.0,4.0\r\n" * 40, 0.0) == [] and auto.detected is None
    assert "text" not in auto.stats()["candidates"]


def test_registry_errors_are_clear():
    with pytest.raises(ValueError, match="unknown protocol 'nmea'"):
        make_parser("nmea")
    with pytest.raises(ValueError, match="takes no option 'mag_scale'"):
        make_parser("vectornav", mag_scale=1)
    with pytest.raises(ValueError, match="mag_scale"):
        make_parser("auto", mag_scale="abc")
    with pytest.raises(ValueError, match="no encoder"):
        encoder("auto")


def test_every_protocol_has_name_flags_and_encoder():
    for name in CONCRETE:
        p = make_parser(name, **OPTIONS.get(name, ({}, {}))[0])
        assert p.name == name and isinstance(p.has_device_time, bool)
        assert {"frames_good", "frames_bad", "bytes_skipped", "values_rejected", "packets_lost"} <= set(p.stats())
        assert callable(PROTOCOLS[name].encode)
