"""The MQTT parts that need no broker: URLs, topic filters and device names, partitions, payloads."""

import itertools
import json
import math
import zlib

import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from imutrack.drivers.mqtt.payload import PayloadDecoder
from imutrack.drivers.mqtt.topics import Partition, TopicFilter, partition_of
from imutrack.drivers.phone.sensorlogger import SensorLoggerPushSource
from imutrack.drivers.protocols.imuline import encode
from imutrack.drivers.url import SourceUrl
from imutrack.orientation.sample import Sample, Vec3
from support import url_problem

paho_client = pytest.importorskip("paho.mqtt.client", reason="paho-mqtt (imutrack[mqtt]) is not installed")


# -- URLs ---------------------------------------------------------------------------------------


def test_the_endpoint_splits_credentials_before_decoding_them():
    url = SourceUrl.parse("mqtts://us%40er:p%3Aa%2Fss%40@[::1]:8884/lab/+/imu/#?qos=1")
    endpoint = url.endpoint(8883, "mqtts://broker/lab")
    assert (endpoint.host, endpoint.port, endpoint.path) == ("::1", 8884, "lab/+/imu/#")
    assert (endpoint.username, endpoint.password) == ("us@er", "p:a/ss@")
    bare = SourceUrl.parse("mqtt://broker/lab/imu1").endpoint(1883, "x")
    assert (bare.host, bare.port, bare.username, bare.password) == ("broker", 1883, None, None)
    user_only = SourceUrl.parse("mqtt://me@broker:1/t").endpoint(1883, "x")
    assert (user_only.username, user_only.password, user_only.port) == ("me", None, 1)


@pytest.mark.parametrize(("url", "problem"), [
    ("mqtt://127.0.0.1:1883", "no topic"),
    ("mqtt://127.0.0.1:1883/lab/im+u", "+ must be a whole level"),
    ("mqtt://127.0.0.1:1883/lab/#/imu", "# must be the whole last level"),
    ("mqtt://127.0.0.1:1883/$share/g/lab/+", "shared subscriptions would split one device's samples"),
    ("mqtt://127.0.0.1:1883/lab/imu1?partition=0/2", "this topic is one device"),
    ("mqtt://127.0.0.1:1883/lab/+?partition=2/2", "partition must be K/N with integers 0 <= K < N"),
    ("mqtt://127.0.0.1:1883/lab/+?partition=half", "partition must be K/N"),
    ("mqtt://127.0.0.1:1883/lab/+?qos=3", "qos must be an integer in 0..2"),
    ("mqtt://127.0.0.1:1883/lab/+?speed=2", "unknown option 'speed'"),
    ("mqtt://127.0.0.1:1883/lab/+?ca=/etc/hostname", "ca need TLS: use mqtts://"),
    ("mqtts://127.0.0.1/lab/+?ca=/no/such/ca.pem", "ca=/no/such/ca.pem: no such file"),
    ("mqtts://127.0.0.1/lab/+?cert=/etc/hostname", "needs both cert=FILE and key=FILE"),
    ("mqtt://:secret@127.0.0.1/lab/+", "a password needs a user name"),
    ("mqtt://127.0.0.1:0/lab/+", "the port must be an integer in 1..65535"),
    ("mqtt://127.0.0.1/lab/+?client_id=a/b", "client_id must be 1 to 64 letters"),
    ("mqtt://127.0.0.1/lab/+?keepalive=1", "keepalive must be a number in 5..3600"),
])
def test_bad_mqtt_urls_say_what_is_wrong(url, problem, monkeypatch):
    monkeypatch.delenv("IMUTRACK_MQTT_USERNAME", raising=False)
    monkeypatch.delenv("IMUTRACK_MQTT_PASSWORD", raising=False)
    monkeypatch.delenv("IMUTRACK_MQTT_CA", raising=False)
    assert problem in url_problem(url)


# -- topic filters and device names -----------------------------------------------------------


@pytest.mark.parametrize(("topic_filter", "topic", "name"), [
    ("lab/imu1", "lab/imu1", ""),
    ("lab/imu1", "lab/imu2", None),
    ("lab/+/imu", "lab/left/imu", "left"),
    ("lab/+/imu", "lab/left/gps", None),
    ("lab/+/imu", "lab/left/imu/x", None),
    ("+/+/imu", "rig1/knee/imu", "rig1.knee"),
    ("fleet/#", "fleet/rig1/knee", "rig1.knee"),
    ("fleet/#", "fleet", ""),
    ("lab/+/imu", "lab//imu", ""),
    ("+/imu", "$SYS/imu", None),
    ("#", "$SYS/broker/uptime", None),
])
def test_the_device_is_what_the_wildcards_matched(topic_filter, topic, name):
    assert TopicFilter(topic_filter).device_name(topic) == name


_LEVEL = st.sampled_from(["a", "b", "", "$x"])
_FILTER_LEVEL = st.sampled_from(["a", "b", "", "+"])


@given(st.lists(_FILTER_LEVEL, min_size=1, max_size=4), st.booleans(), st.lists(_LEVEL, min_size=1, max_size=5))
def test_matching_agrees_with_the_paho_client(levels, hash_tail, topic_levels):
    """Which topics a filter takes is the MQTT rule: the same answer as paho's own topic_matches_sub."""
    text = "/".join([*levels, "#"] if hash_tail else levels)
    topic = "/".join(topic_levels)
    assume(text and topic)  # neither may be empty
    assert TopicFilter(text).matches(topic) == paho_client.topic_matches_sub(text, topic)


@given(st.lists(_FILTER_LEVEL, min_size=1, max_size=3), st.booleans(), st.lists(_FILTER_LEVEL, min_size=1, max_size=3),
       st.booleans())
def test_two_filters_overlap_when_a_topic_matches_both(a, a_hash, b, b_hash):
    """Checked against every topic of up to four levels over the filters' own words."""
    first, second = ("/".join([*levels, "#"] if tail else levels) for levels, tail in ((a, a_hash), (b, b_hash)))
    assume(first and second)
    words = ["a", "b", "", "z"]
    topics = ["/".join(t) for n in range(1, 5) for t in itertools.product(words, repeat=n)]
    both = any(paho_client.topic_matches_sub(first, t) and paho_client.topic_matches_sub(second, t) for t in topics)
    assert TopicFilter(first).overlaps(second) == both


def test_the_partition_is_the_standard_crc32_of_the_name():
    # The CRC-32 (IEEE 802.3) check value: any language's crc32 gives it, so instances agree.
    assert partition_of("123456789", 2**32) == 0xCBF43926
    names = [f"imu{k}" for k in range(64)]
    for count in (2, 3, 5):
        assert [partition_of(n, count) for n in names] == [zlib.crc32(n.encode()) % count for n in names]
    assert Partition()("1/3") == (1, 3)


# -- payloads ---------------------------------------------------------------------------------


def _collect(decoder, *payloads):
    out = []
    for payload in payloads:
        decoder.decode(payload if isinstance(payload, bytes) else payload.encode(), 0.0, out.append)
    return out


def _sample(t, g=(0.1, -0.2, 0.3), a=(0.0, 0.5, 9.8), m=(20.0, -3.0, -40.0)):
    return Sample(t, Vec3(*g), None if a is None else Vec3(*a), None if m is None else Vec3(*m))


def test_imu_lines_one_or_many_per_message():
    decoder = PayloadDecoder()
    many = b"".join(encode(_sample(k * 0.005)) for k in range(1, 4))
    one = encode(_sample(0.02)).rstrip(b"\r\n")  # the last line may omit its newline
    samples = _collect(decoder, many, one)
    assert [s.t for s in samples] == pytest.approx([0.005, 0.010, 0.015, 0.020])
    assert samples[0].gyr == pytest.approx((0.1, -0.2, 0.3)) and samples[0].mag == pytest.approx((20, -3, -40))
    assert decoder.formats == {"imuline": 2, "json": 0, "sensorlogger": 0} and decoder.malformed == 0


def test_json_samples_and_batches():
    decoder = PayloadDecoder()
    samples = _collect(
        decoder,
        '{"t": 1.0, "gyr": [0.1, 0.2, 0.3], "acc": [0, 0, 9.8], "mag": [20, 0, -40]}',
        '[{"t": 1.01, "gyr": [0, 0, 1]}, {"t": 1.02, "gyr": [0, 0, 2], "acc": [0, 0, 9.8]}]',
        '{"samples": [{"t": 1.03, "gyr": [0, 0, 3]}, {"t": 1.04, "gyr": [0, 0, "x"]}], "device": "ignored"}',
    )
    assert [s.t for s in samples] == pytest.approx([1.0, 1.01, 1.02, 1.03])
    assert samples[0].acc == (0.0, 0.0, 9.8) and samples[1].acc is None and samples[2].mag is None
    assert decoder.formats["json"] == 3 and decoder.rejected == 1 and "gyr" in decoder.last_error


def test_json_microseconds_unwrap_a_32_bit_counter():
    decoder = PayloadDecoder()
    near_wrap = 2**32 - 5000
    samples = _collect(decoder, *(json.dumps({"t_us": (near_wrap + 5000 * k) % 2**32, "gyr": [0, 0, 0]})
                                  for k in range(3)))
    assert [s.t for s in samples] == pytest.approx([near_wrap * 1e-6, near_wrap * 1e-6 + 0.005,
                                                    near_wrap * 1e-6 + 0.010])


def test_bad_messages_are_counted_and_the_next_one_is_read():
    decoder = PayloadDecoder(max_bytes=200)
    samples = _collect(
        decoder,
        "{not json",
        '{"hello": "world"}',
        "plain text",
        "$IMU,1000,0.1,0.2,0.3*00\n",  # bad checksum
        '[{"t": "soon", "gyr": [0, 0, 0]}]',
        '{"t": 1.0, "gyr": [0, 0, NaN]}',
        '{"t": 1.0, "t_us": 5, "gyr": [0, 0, 0]}',
        b"{\xff\xfe",
        "[" + " " * 300 + "]",
        '{"t": 2.0, "gyr": [0, 0, 1]}',
    )
    assert [s.t for s in samples] == [2.0]
    assert decoder.unknown == 2 and decoder.oversized == 1 and decoder.malformed == 6
    assert decoder.messages == 10 and all(math.isfinite(v) for v in samples[0].gyr)


def test_sensor_logger_bodies_are_read_as_the_http_push_reads_them():
    """The same body gives the same samples as the Sensor Logger push source (the one reader of it)."""
    body = {"messageId": 0, "sessionId": "s1", "deviceId": "phone", "payload": []}
    for k in range(20):
        ns = 1_700_000_000_000_000_000 + k * 10_000_000
        body["payload"] += [
            {"name": "totalacceleration", "time": ns, "values": {"x": 0.1, "y": 0.2, "z": 9.8}},
            {"name": "magnetometer", "time": ns, "values": {"x": 20.0, "y": -3.0, "z": -40.0}},
            {"name": "gyroscope", "time": ns, "values": {"x": 0.01 * k, "y": 0.0, "z": -0.02}},
        ]
    text = json.dumps(body)
    decoder = PayloadDecoder(platform="ios")
    via_mqtt = _collect(decoder, text)
    reference = SensorLoggerPushSource(platform="ios")
    assert reference.accept(text)["ok"]
    via_http = []
    reference.drain(lambda s: via_http.append(s) or True)
    assert len(via_mqtt) == 20 and via_mqtt == via_http
    assert via_mqtt[0].acc == pytest.approx((-0.1, -0.2, -9.8))  # iOS: acceleration's sign is the app's
    assert decoder.formats["sensorlogger"] == 1
    assert _collect(decoder, '{"payload": 5}') == [] and decoder.malformed == 1
