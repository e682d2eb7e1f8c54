"""PhyphoxSource against the phyphox emulator over real HTTP on 127.0.0.1."""

import itertools
import json
from urllib.parse import parse_qsl, urlsplit

import pytest

from imutrack.drivers.phone.phyphox import PhyphoxSource
from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, PhyphoxEmulator
from support import Running, wait_for
from support.phone import (
    FreezingProxy,
    Truth,
    check_against_truth,
    integration_error,
)


@pytest.fixture
def emulator():
    phone = PhoneSensors("random", spec=ImuSpec.ideal(), seed=5, speed=2.0)
    emu = PhyphoxEmulator(phone).start()
    yield emu
    emu.stop()


def test_samples_equal_the_simulator_and_integrate_to_its_truth(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 600, "600 samples")
    samples = list(run.samples)
    truth = Truth(emulator.sensors, emulator.sensors.now() + 1.0)
    k0 = check_against_truth(samples, truth, max_age=0.1)
    assert k0 == 0  # "full" the first time: from the experiment's start
    assert integration_error(samples, truth, k0) < 1e-9
    status = source.status()
    assert status["malformed"] == 0 and status["measuring"] is True and status["session"] == emulator.session
    assert status["polls"] >= 2 and source.sensors == {"gyr", "acc", "mag"}
    json.dumps(status)


def test_polls_ask_for_what_is_newer_than_the_last_time(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    first = dict(parse_qsl(urlsplit(source.request_url()).query))
    assert first["gyr_time"] == "full" and first["gyrX"] == "full|gyr_time" and first["magZ"] == "full|mag_time"
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 20, "samples")
    query = dict(parse_qsl(urlsplit(source.request_url()).query))
    t_gyr = float(query["gyr_time"])
    assert query["gyrY"] == f"{query['gyr_time']}|gyr_time"
    assert t_gyr >= max(s.t for s in run.samples)  # origin 0: phyphox times are the sample times


def test_the_phone_going_away_disconnects_retries_and_catches_up(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 50 and source.status()["live"], "first samples")
        emulator.stop()
        wait_for(lambda: not source.status()["connected"], "disconnected")
        wait_for(lambda: source.status()["reconnect_attempts"] >= 2, "reconnect attempts")
        before = len(run.samples)
        emulator.start()
        wait_for(lambda: len(run.samples) >= before + 200, "samples after the phone returned")
        status = source.status()
        assert status["reconnects"] == 1 and status["connected"] and status["live"]
    assert not source.status()["connected"]  # run() returned
    # phyphox keeps its buffers: what was measured during the outage is fetched, nothing is lost
    truth = Truth(emulator.sensors, emulator.sensors.now() + 1.0)
    check_against_truth(list(run.samples), truth)


def test_malformed_replies_are_counted_and_lose_nothing(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    unequal = {"buffer": {"gyrX": {"buffer": [1, 2]}, "gyrY": {"buffer": [1]}, "gyrZ": {"buffer": [1, 2]},
                          "gyr_time": {"buffer": [0.001, 0.002]}}}
    wrong = {"buffer": {"gyrX": {"buffer": ["a"]}, "gyrY": {"buffer": [0]}, "gyrZ": {"buffer": [0]},
                        "gyr_time": {"buffer": [0.001]}}}
    bad_time = {"buffer": {"gyrX": {"buffer": [0]}, "gyrY": {"buffer": [0]}, "gyrZ": {"buffer": [0]},
                           "gyr_time": {"buffer": [None]}}}
    bad = [b"not json", b"[]", b'{"buffer": 5}', b'{"status": {}}', b"[" * 100_000, b"\xff\xfe",
           json.dumps(unequal).encode(), json.dumps(wrong).encode(), json.dumps(bad_time).encode()]
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 20, "first samples")
        for body in bad:
            emulator.inject(body)
        wait_for(lambda: emulator.pending == 0, "injected replies served")
        count = len(run.samples)
        wait_for(lambda: len(run.samples) >= count + 100, "samples after the bad replies")
    status = source.status()
    # every reply lacking the buffers of acc and mag counts those groups as malformed too
    assert status["malformed"] >= len(bad)
    assert status["merge"]["out_of_order"] == 0  # a reply with old times does not move T back
    assert all(s.gyr.x == s.gyr.x for s in run.samples)
    truth = Truth(emulator.sensors, emulator.sensors.now() + 1.0)
    check_against_truth(list(run.samples), truth)  # T did not advance on the bad replies: no gap


def test_null_values_are_dropped_as_non_finite(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port, acc=None, mag=None)
    reply = {"buffer": {"gyrX": {"buffer": [None, 0.5]}, "gyrY": {"buffer": [0.0, 0.0]}, "gyrZ": {"buffer": [0.0, 0.0]},
                        "gyr_time": {"buffer": [1000.0, 1000.01]}}, "status": {"session": emulator.session}}
    emulator.inject(json.dumps(reply).encode())
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 1, "a sample")
    assert run.samples[0].gyr.x == 0.5
    assert source.status()["merge"]["nonfinite"] == 1


def test_a_new_session_restarts_from_full(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 100, "samples")
        emulator.sensors = PhoneSensors("random", spec=ImuSpec.ideal(), seed=6, speed=2.0)  # cleared: new data
        emulator.session = "cleared"
        wait_for(lambda: source.status()["sessions"] == 1, "new session seen")
        count = len(run.samples)
        wait_for(lambda: len(run.samples) >= count + 100, "samples of the new session")
    new = [s for s in run.samples[count:]]
    truth = Truth(emulator.sensors, emulator.sensors.now() + 1.0)
    assert check_against_truth(new, truth) == 0  # from the new experiment's start
    t = [s.t for s in run.samples]
    assert all(b > a for a, b in itertools.pairwise(t))


def test_buffer_names_and_options():
    custom = PhyphoxSource("phone", 80, gyro=("wx", "wy", "wz", "tw"), acc=None, mag=None)
    assert custom.name == "phyphox://phone:80" and custom.sensors == {"gyr"}
    assert dict(parse_qsl(urlsplit(custom.request_url()).query)) == {
        "tw": "full", "wx": "full|tw", "wy": "full|tw", "wz": "full|tw"}
    for bad in ({"port": 0}, {"gyro": None}, {"gyro": ("a", "b", "c")}, {"acc": ("a", "b", "c", "d&e")}):
        with pytest.raises((ValueError, TypeError)):
            PhyphoxSource("127.0.0.1", **{"port": 8080, **bad})


def test_a_phone_gone_silent_times_out_and_resumes(emulator):
    proxy = FreezingProxy(emulator.port)
    source = PhyphoxSource("127.0.0.1", proxy.port)
    source.TIMEOUT = 0.3  # s, short for the test
    try:
        with Running(source) as run:
            wait_for(lambda: len(run.samples) >= 50, "first samples")
            proxy.frozen = True
            wait_for(lambda: not source.status()["connected"], "timeout noticed")
            assert "timed out" in source.status()["last_error"]
            proxy.frozen = False
            count = len(run.samples)
            wait_for(lambda: len(run.samples) >= count + 100 and source.status()["reconnects"] >= 1, "resumed")
        truth = Truth(emulator.sensors, emulator.sensors.now() + 1.0)
        check_against_truth(list(run.samples), truth)  # caught up: nothing lost
    finally:
        proxy.close()
