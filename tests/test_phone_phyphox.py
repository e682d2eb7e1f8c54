"""PhyphoxSource against the phyphox emulator (the Android and the iOS app's remote access) over real HTTP."""

import itertools
import json
from urllib.parse import parse_qsl, urlsplit

import pytest

from imutrack.drivers.phone.phyphox import PhyphoxSource
from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, PhyphoxEmulator
from support import Running, wait_for
from support.phone import (
    EIGHT_DIGITS,
    EXACT,
    FreezingProxy,
    Truth,
    check_against_truth,
    integration_error,
)


def phone(seed=5):
    return PhoneSensors("random", spec=ImuSpec.ideal(), seed=seed, speed=2.0)


@pytest.fixture(params=["android", "ios"])
def emulator(request):
    """The app with an experiment of all three sensors, measuring (its play button pressed)."""
    emu = PhyphoxEmulator(phone(), platform=request.param, measuring=True).start()
    yield emu
    emu.stop()


def rounding(emulator):
    """(value rounding, time tolerance s) of what the platform writes: Android 8 digits, iOS exact."""
    if emulator.platform == "android":
        return EIGHT_DIGITS, 1e-7 * (emulator.sensors.now() + 10.0)
    return EXACT, 2e-8


def check(samples, emulator, settle=0.1, **options):
    """check_against_truth with the platform's rounding (acc/mag from ``settle`` s on: the readings
    taken just before measuring started are not in the experiment)."""
    quantise, time_atol = rounding(emulator)
    truth = Truth(emulator.sensors, emulator.sensors.now() + 1.0)
    k0 = check_against_truth(samples, truth, settle=settle, quantise=quantise, time_atol=time_atol, **options)
    return k0, truth


def test_samples_equal_the_simulator_and_integrate_to_its_truth(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 600, "600 samples")
    samples = list(run.samples)
    k0, truth = check(samples, emulator, max_age=0.1)
    assert k0 <= 1  # "full" the first time: from the experiment's start (just after the phone's t = 0)
    assert integration_error(samples, truth, k0) < 1e-6
    status = source.status()
    assert status["malformed"] == 0 and status["measuring"] is True and status["session"] == emulator.session
    assert status["polls"] >= 2 and source.sensors == {"gyr", "acc", "mag"} and status["warnings"] == []
    assert emulator.refused == []  # every request was one the app accepts
    json.dumps(status)


def test_polls_ask_full_then_what_is_newer_with_the_separator_encoded(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    first = source.request_url()
    assert "|" not in first and dict(parse_qsl(urlsplit(first).query)) == {
        name: "full" for names in source.buffers.values() for name in names}
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 20, "samples")
    url = source.request_url()
    assert "|" not in url and "gyrY=" in url and "%7Cgyr_time" in url
    query = dict(parse_qsl(urlsplit(url).query))
    t_gyr = float(query["gyr_time"])
    assert query["gyrY"] == f"{query['gyr_time']}|gyr_time"
    assert t_gyr >= max(s.t for s in run.samples)  # origin 0: phyphox times are the sample times


@pytest.mark.parametrize("platform", ["android", "ios"])
def test_a_clear_on_the_phone_keeps_samples_coming(platform):
    """Same session id, time again from 0; Android forces one full reply, iOS does not (the source probes)."""
    emu = PhyphoxEmulator(phone(), platform=platform, measuring=True).start()
    try:
        source = PhyphoxSource("127.0.0.1", emu.port)
        with Running(source) as run:
            wait_for(lambda: len(run.samples) >= 300, "samples before the clear")
            emu.clear()  # the clear button: stops, empties, time back to 0
            wait_for(lambda: source.status()["measuring"] is False, "stopped")
            emu.start_measuring()  # the play button
            wait_for(lambda: source.status()["clears"] == 1, "the clear noticed")
            count = len(run.samples)
            wait_for(lambda: len(run.samples) >= count + 300, "samples after the clear")
        status = source.status()
    finally:
        emu.stop()
    assert status["session"] == emu.session and status["sessions"] == 0
    assert status["probes"] >= (1 if platform == "ios" else 0)
    after = [s for s in run.samples[count:]]
    check(after, emu)
    t = [s.t for s in run.samples]
    assert all(b > a for a, b in itertools.pairwise(t))  # rebased: served time goes on


@pytest.mark.parametrize("start", [False, True])
def test_measuring_must_be_started(start):
    emu = PhyphoxEmulator(phone(), measuring=False).start()
    try:
        source = PhyphoxSource("127.0.0.1", emu.port, start=start)
        with Running(source) as run:
            if start:
                wait_for(lambda: len(run.samples) >= 100, "samples once started")
            else:
                wait_for(lambda: source.status()["polls"] >= 10, "polls")
        status = source.status()
    finally:
        emu.stop()
    assert status["start"] is start and status["start_requests"] == (1 if start else 0)
    assert emu.controls == (["start"] if start else [])
    if start:
        assert status["measuring"] is True and status["warnings"] == []
    else:
        assert run.samples == [] and status["measuring"] is False and "press play" in status["warnings"][0]


def test_a_single_sensor_experiment_is_not_malformed():
    """The built-in "Gyroscope" experiment has no acc/mag buffers: the app leaves them out of its replies."""
    emu = PhyphoxEmulator(phone(), experiment=("gyr",), measuring=True).start()
    try:
        source = PhyphoxSource("127.0.0.1", emu.port)
        with Running(source) as run:
            wait_for(lambda: len(run.samples) >= 100, "gyro samples")
        status = source.status()
    finally:
        emu.stop()
    assert status["malformed"] == 0 and status["absent"] == ["acc", "mag"] and source.sensors == {"gyr"}
    assert all(s.acc is None and s.mag is None for s in run.samples)
    assert any("without the accelerometer" in w for w in status["warnings"])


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
    check(list(run.samples), emulator)


def test_malformed_replies_are_counted_and_lose_nothing(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    unequal = {"buffer": {"gyrX": {"buffer": [1, 2]}, "gyrY": {"buffer": [1]}, "gyrZ": {"buffer": [1, 2]},
                          "gyr_time": {"buffer": [0.001, 0.002]}}}
    wrong = {"buffer": {"gyrX": {"buffer": ["a"]}, "gyrY": {"buffer": [0]}, "gyrZ": {"buffer": [0]},
                        "gyr_time": {"buffer": [0.001]}}}
    not_lists = {"buffer": {"gyrX": {"buffer": 5}, "gyrY": {"buffer": [0]}, "gyrZ": {"buffer": [0]},
                            "gyr_time": {"buffer": [0.001]}}}
    bad = [b"not json", b"[]", b'{"buffer": 5}', b'{"status": {}}', b"[" * 100_000, b"\xff\xfe",
           json.dumps(unequal).encode(), json.dumps(wrong).encode(), json.dumps(not_lists).encode()]
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 20, "first samples")
        for body in bad:
            emulator.inject(body)
        wait_for(lambda: emulator.pending == 0, "injected replies served")
        count = len(run.samples)
        wait_for(lambda: len(run.samples) >= count + 100, "samples after the bad replies")
    status = source.status()
    assert status["malformed"] == len(bad)  # groups absent from a reply are not malformed
    assert status["merge"]["out_of_order"] == 0  # a reply with old times does not move T back
    assert all(s.gyr.x == s.gyr.x for s in run.samples)
    check(list(run.samples), emulator)  # T did not advance on the bad replies: no gap


def test_null_values_are_dropped_as_non_finite(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port, acc=None, mag=None)
    reply = {"buffer": {"gyrX": {"buffer": [None, 0.5, 0.0]}, "gyrY": {"buffer": [0.0, 0.0, 0.0]},
                        "gyrZ": {"buffer": [0.0, 0.0, 0.0]}, "gyr_time": {"buffer": [1000.0, 1.00001E3, None]}},
             "status": {"session": emulator.session}}
    emulator.inject(json.dumps(reply).encode())
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 1, "a sample")
    assert run.samples[0].gyr.x == 0.5 and run.samples[0].t == 1000.01
    assert source.status()["merge"]["nonfinite"] == 2 and source.status()["malformed"] == 0


def test_a_new_session_restarts_from_full(emulator):
    source = PhyphoxSource("127.0.0.1", emulator.port)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 100, "samples")
        emulator.sensors = phone(seed=6)  # another experiment opened: new data ...
        emulator.open_experiment()  # ... a new session id, not measuring yet
        emulator.start_measuring()
        wait_for(lambda: source.status()["sessions"] == 1, "new session seen")
        count = len(run.samples)
        wait_for(lambda: len(run.samples) >= count + 100, "samples of the new session")
    new = list(run.samples[count:])
    k0, _ = check(new, emulator)
    assert k0 <= 1  # from the new experiment's start
    t = [s.t for s in run.samples]
    assert all(b > a for a, b in itertools.pairwise(t))


def test_buffer_names_and_options():
    custom = PhyphoxSource("phone", 80, gyro=("wx", "wy", "wz", "tw"), acc=None, mag=None)
    assert custom.name == "phyphox://phone:80" and custom.sensors == {"gyr"} and custom.start is False
    assert dict(parse_qsl(urlsplit(custom.request_url()).query)) == {"tw": "full", "wx": "full", "wy": "full",
                                                                      "wz": "full"}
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
        check(list(run.samples), emulator)  # caught up: nothing lost
    finally:
        proxy.close()
