"""The phone emulators themselves: they speak the documented messages.

Ground truth is rebuilt here from SimulatedImu with the parameters simulator.phone
documents (gyro seed, acc seed + 1 and mag seed + 2; acc/mag jitter 0.2 periods), not
taken from the emulator's bookkeeping.
"""

from __future__ import annotations

import json
import urllib.request

import numpy as np
import pytest

from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import (
    PhoneSensors,
    PhyphoxEmulator,
    SensorLoggerPusher,
    SensorServerEmulator,
)
from support import TIMEOUT, wait_for
from support.phone import Truth


def test_phone_sensors_are_the_documented_simulators():
    phone = PhoneSensors("random", seed=3)
    truth = Truth(phone, 2.0)
    for kind in ("gyr", "acc", "mag"):
        t, v, q = phone.series(kind, None, 1.5)
        times, values, q_true = truth.data[kind]
        n = len(t)
        assert n == int(np.sum(times <= 1.5)) and n > 10
        np.testing.assert_array_equal(t, times[:n])
        np.testing.assert_array_equal(v, values[:n])
        np.testing.assert_array_equal(q, q_true[:n])
    events = phone.events(0.5, 1.0)
    assert [e[0] for e in events] == sorted(e[0] for e in events)
    assert all(0.5 < e[0] <= 1.0 for e in events)
    assert {e[1] for e in events} == {"gyr", "acc", "mag"}
    # rates: 200, 100, 50 Hz
    assert [sum(e[1] == k for e in events) for k in ("gyr", "acc", "mag")] == pytest.approx([100, 50, 25], abs=2)


def test_sensorserver_emulator_speaks_the_documented_messages():
    from websockets.exceptions import ConnectionClosed
    from websockets.sync.client import connect

    emulator = SensorServerEmulator(PhoneSensors("static")).start()
    try:
        path = '/sensor/connect?type=android.sensor.accelerometer'
        with connect(f"ws://127.0.0.1:{emulator.port}{path}", proxy=None) as ws:
            message = json.loads(ws.recv(timeout=TIMEOUT))
        assert set(message) == {"values", "timestamp", "accuracy"}  # no type on the single endpoint
        assert isinstance(message["timestamp"], int) and message["timestamp"] > emulator.boot_ns - 10**9
        assert message["values"] == pytest.approx([0.0, 0.0, 9.80665], abs=0.05)  # flat and still
        with pytest.raises(ConnectionClosed), connect(f"ws://127.0.0.1:{emulator.port}/nothing", proxy=None) as ws:
            ws.recv(timeout=TIMEOUT)  # closed by the server: unknown endpoint
    finally:
        emulator.stop()


def test_phyphox_emulator_partial_updates():
    phone = PhoneSensors("static")
    emulator = PhyphoxEmulator(phone).start()
    try:
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        url = f"http://127.0.0.1:{emulator.port}/get?gyr_time=full&gyrX=full|gyr_time&accZ=full|acc_time"
        wait_for(lambda: phone.now() > 0.3)
        reply = json.loads(opener.open(url, timeout=TIMEOUT).read())
        times = reply["buffer"]["gyr_time"]["buffer"]
        assert len(times) == len(reply["buffer"]["gyrX"]["buffer"]) > 10
        assert reply["buffer"]["accZ"]["buffer"][0] == pytest.approx(9.80665, abs=0.05)
        assert reply["status"]["measuring"] is True and reply["status"]["session"] == emulator.session
        t_last = times[-1]
        later = f"http://127.0.0.1:{emulator.port}/get?gyr_time={t_last!r}&gyrX={t_last!r}|gyr_time"
        wait_for(lambda: phone.now() > t_last + 0.1)
        newer = json.loads(opener.open(later, timeout=TIMEOUT).read())["buffer"]["gyr_time"]["buffer"]
        assert newer and min(newer) > t_last
    finally:
        emulator.stop()


def test_sensorlogger_pusher_bodies_follow_the_documented_form():
    phone = PhoneSensors("static", spec=ImuSpec.ideal())
    android = SensorLoggerPusher(sensors=phone).body(None, 0.1)
    assert set(android) == {"messageId", "sessionId", "deviceId", "payload"}
    names = {e["name"] for e in android["payload"]}
    assert names == {"gyroscope", "totalacceleration", "magnetometer", "orientation"}
    total = next(e for e in android["payload"] if e["name"] == "totalacceleration")
    assert total["values"]["z"] == pytest.approx(9.80665) and isinstance(total["time"], int)
    ios = SensorLoggerPusher(sensors=phone, platform="ios", split_acceleration=True).body(None, 0.1)
    gravity = next(e for e in ios["payload"] if e["name"] == "gravity")
    user = next(e for e in ios["payload"] if e["name"] == "accelerometer")
    assert gravity["values"]["z"] == pytest.approx(-9.80665)  # iOS sign, not standardised
    assert user["values"]["z"] == pytest.approx(0.0, abs=1e-12)
    assert "accuracy" not in gravity
