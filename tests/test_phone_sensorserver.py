"""SensorServerSource against the SensorServer emulator over real WebSockets on 127.0.0.1."""

import itertools
import json
import math
from urllib.parse import parse_qs, unquote, urlsplit

import pytest

from imutrack.drivers.phone.sensorserver import SensorServerSource, sensorserver_path
from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, SensorServerEmulator
from support import Running, wait_for
from support.phone import (
    FreezingProxy,
    Truth,
    check_against_truth,
    integration_error,
)


@pytest.fixture
def emulator():
    phone = PhoneSensors("random", spec=ImuSpec.ideal(), seed=7, speed=2.0)
    emu = SensorServerEmulator(phone).start()
    yield emu
    emu.stop()


def test_samples_equal_the_simulator_and_integrate_to_its_truth(emulator):
    source = SensorServerSource("127.0.0.1", emulator.port)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 600, "600 samples")
    samples = list(run.samples)
    truth = Truth(emulator.sensors, emulator.sensors.now() + 1.0)
    k0 = check_against_truth(samples, truth, max_age=0.1, settle=0.1)
    assert integration_error(samples, truth, k0) < 1e-9
    status = source.status()
    assert status["malformed"] == 0 and status["merge"]["out_of_order"] == 0
    assert status["samples"] == len(samples) and source.sensors == {"gyr", "acc", "mag"}
    json.dumps(status)
    assert status["merge"]["events"]["acc"] > 0.4 * status["merge"]["events"]["gyr"]  # 100 Hz vs 200 Hz


def test_the_phone_going_away_disconnects_retries_and_resumes(emulator):
    source = SensorServerSource("127.0.0.1", emulator.port)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 50 and source.status()["live"], "first samples")
        emulator.stop()
        wait_for(lambda: not source.status()["connected"], "disconnected")
        wait_for(lambda: source.status()["reconnect_attempts"] >= 2, "reconnect attempts")
        assert "lost" in source.status()["last_error"] or "connect" in source.status()["last_error"]
        before = len(run.samples)
        emulator.start()
        wait_for(lambda: len(run.samples) >= before + 100, "samples after the phone returned")
    status = source.status()
    assert status["reconnects"] == 1 and status["time"]["jump"] == 0
    t = [s.t for s in run.samples]
    assert all(b > a for a, b in itertools.pairwise(t))  # the time guard rebased the reconnect
    assert t[before] - t[before - 1] < 0.1  # no gap of the outage in the delivered time


def test_malformed_messages_are_counted_and_never_raise(emulator):
    source = SensorServerSource("127.0.0.1", emulator.port)
    gyro = "android.sensor.gyroscope"
    bad = [
        "not json",
        "[1, 2, 3]",
        "[" * 100_000,  # deeper than the JSON parser recurses
        b"\xff\xfe\x00binary",
        json.dumps({"values": [1, 2], "timestamp": 1, "type": gyro}),
        json.dumps({"values": [1, "2", 3], "timestamp": 1, "type": gyro}),
        json.dumps({"values": [1, 2, 3], "timestamp": "1", "type": gyro}),
        json.dumps({"values": [1, 2, 3], "timestamp": 1.5, "type": gyro}),
        json.dumps({"values": [1, 2, 3], "timestamp": 2**70, "type": gyro}),
        json.dumps({"values": [1, 2, 3], "timestamp": 1, "type": 5}),
        json.dumps({"values": [1, 2, 3], "timestamp": 1}),  # no type on the multi-sensor endpoint
        json.dumps({"timestamp": 1, "type": gyro}),
        json.dumps({"values": [True, 2, 3], "timestamp": 1, "type": gyro}),
    ]
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 20, "first samples")
        for message in bad:
            emulator.inject(message)
        emulator.inject('{"values": [1, 2, 3], "timestamp": 1, "type": "android.sensor.light"}')
        nan = {"values": [math.nan, 0, 0], "timestamp": emulator.timestamp_ns(10**4), "type": gyro}
        emulator.inject(json.dumps(nan))
        emulator.inject(json.dumps({"values": [0, 0, 0], "timestamp": 0, "type": gyro}))  # far in the past
        wait_for(lambda: emulator.pending == 0 and source.status()["merge"]["out_of_order"] >= 1, "injected")
        count = len(run.samples)
        wait_for(lambda: len(run.samples) >= count + 50, "samples after the bad messages")
    status = source.status()
    assert status["malformed"] == len(bad)
    assert status["ignored"] == 1 and status["merge"]["nonfinite"] == 1
    assert status["merge"]["out_of_order"] == 1 and status["merge"]["restarts"] == 0
    assert all(s.gyr.x == s.gyr.x for s in run.samples)  # no NaN delivered
    t = [s.t for s in run.samples]
    assert all(b > a for a, b in itertools.pairwise(t))


def test_subscription_url_and_options():
    path = sensorserver_path(["android.sensor.gyroscope", "android.sensor.accelerometer"])
    parts = urlsplit(path)
    assert parts.path == "/sensors/connect"
    assert json.loads(parse_qs(parts.query)["types"][0]) == ["android.sensor.gyroscope", "android.sensor.accelerometer"]
    assert '"' not in path and "[" not in path  # encoded
    source = SensorServerSource("phone.local", 8080, sensors=("gyr", "acc"))
    assert source.name == "sensorserver://phone.local:8080"
    types = json.loads(unquote(source.url.split("types=")[1]))
    assert types == ["android.sensor.gyroscope", "android.sensor.accelerometer"]
    assert source.sensors == {"gyr", "acc"}
    for bad in ({"port": 0}, {"port": 70000}, {"port": "8080"}, {"sensors": ("acc",)}, {"sensors": ("gyr", "light")}):
        with pytest.raises(ValueError):
            SensorServerSource("127.0.0.1", **{"port": 8080, **bad})


def test_gyro_only_subscription(emulator):
    source = SensorServerSource("127.0.0.1", emulator.port, sensors=("gyr",))
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 100, "samples")
    assert all(s.acc is None and s.mag is None for s in run.samples)
    assert source.status()["merge"]["events"]["acc"] == 0


def test_a_phone_gone_silent_is_found_by_keepalive_and_resumes(emulator):
    proxy = FreezingProxy(emulator.port)
    source = SensorServerSource("127.0.0.1", proxy.port)
    source.PING_INTERVAL = 0.2  # s, short for the test
    source.PING_TIMEOUT = 0.5
    try:
        with Running(source) as run:
            wait_for(lambda: len(run.samples) >= 50, "first samples")
            proxy.frozen = True  # the phone left the Wi-Fi: no FIN, no data, no pong
            wait_for(lambda: not source.status()["connected"], "keepalive noticed")
            assert "lost" in source.status()["last_error"]
            proxy.frozen = False
            count = len(run.samples)
            wait_for(lambda: len(run.samples) >= count + 100 and source.status()["reconnects"] >= 1, "resumed")
    finally:
        proxy.close()
