"""The phone apps, emulated as their sources say they behave, through the installed ``imutrack serve``.

Each test runs ``imutrack serve --source ...`` as a user would (a subprocess) against an
emulator of the app (simulator/phone) on 127.0.0.1. The emulated phone lies still in a
tilted, turned attitude q_true (ideal sensors), so the served orientation must find it.
"""

import math
import random

import numpy as np
import pytest

from imutrack.orientation import quaternion as quat
from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, PhyphoxEmulator, SensorLoggerPusher, SensorServerEmulator
from imutrack.simulator.profiles import Static
from support.serving import get_json, imutrack_serve, wait_for_json

Q_TRUE = quat.from_euler_zyx([-2.0, 0.4, -0.6])
UP = np.array([0.0, 0.0, 1.0])


def phone():
    return PhoneSensors(Static(Q_TRUE), spec=ImuSpec.ideal(), speed=4.0)


def served_q(doc) -> np.ndarray:
    return np.array([doc["quaternion"][c] for c in "wxyz"])


def angle_to_truth(doc) -> float:
    return math.degrees(quat.angle_between(served_q(doc), Q_TRUE))


def tilt_error(doc) -> float:
    """Degrees between the served and the true up direction in the sensor frame (imu mode: heading free)."""
    served = quat.rotate(quat.conjugate(served_q(doc)), UP)
    true = quat.rotate(quat.conjugate(Q_TRUE), UP)
    return math.degrees(math.acos(min(1.0, float(np.dot(served, true)))))


@pytest.mark.parametrize("platform", ["android", "ios"])
def test_phyphox_delivers_before_and_after_a_clear(platform):
    """The phone does not measure until started (start=true asks it); a clear stops it, empties the
    buffers and restarts the experiment time under the same session: samples go on after it."""
    emulator = PhyphoxEmulator(phone(), platform=platform).start()
    try:
        with imutrack_serve("--source", f"phyphox://127.0.0.1:{emulator.port}?start=true", "--port", "0") as url:
            before = wait_for_json(url + "/health", lambda d: d["samples"]["integrated"] > 300, what="samples")
            _, first = get_json(url + "/orientation")
            emulator.clear()  # the clear button on the phone
            after = wait_for_json(url + "/health", lambda d: d["source"]["clears"] == 1
                                  and d["samples"]["integrated"] > before["samples"]["integrated"] + 600,
                                  what="samples after the clear")
            _, doc = get_json(url + "/orientation")
    finally:
        emulator.stop()
    source = after["source"]
    assert before["source"]["measuring"] is True and source["measuring"] is True
    assert source["session"] == emulator.session and source["sessions"] == 0 and source["start_requests"] == 2
    assert source["malformed"] == 0 and emulator.refused == [] and after["samples"]["dropped_total"] == 0
    assert doc["t"] > first["t"] and doc["mode"] == "marg" and angle_to_truth(doc) < 0.5


def test_sensorserver_without_magnetometer_tracks_in_imu_mode():
    """The app closes a subscription naming a sensor the phone lacks (4001): one more attempt, without it."""
    emulator = SensorServerEmulator(phone(), sampling_period_us=5000, available=("gyr", "acc")).start()
    try:
        with imutrack_serve("--source", f"sensorserver://127.0.0.1:{emulator.port}", "--port", "0") as url:
            doc = wait_for_json(url + "/orientation", lambda d: d["samples"] > 400, what="400 samples")
            _, health = get_json(url + "/health")
    finally:
        emulator.stop()
    source = health["source"]
    assert doc["mode"] == "imu" and tilt_error(doc) < 0.5
    assert source["connect_attempts"] <= 3 and emulator.handshakes <= 3 and source["unavailable"] == ["mag"]
    assert health["status"] == "ok" and any("no magnetometer" in w for w in source["warnings"])


def test_sensorserver_at_its_default_rate_says_so():
    emulator = SensorServerEmulator(phone()).start()  # Sampling Rate left at 200000 us
    try:
        with imutrack_serve("--source", f"sensorserver://127.0.0.1:{emulator.port}", "--port", "0") as url:
            health = wait_for_json(url + "/health", lambda d: d["source"]["warnings"], what="a warning")
    finally:
        emulator.stop()
    assert "5 Hz" in health["source"]["warnings"][0] and "Sampling Rate" in health["source"]["warnings"][0]


def test_sensor_logger_batches_pushed_out_of_order_are_all_integrated():
    sensors = phone()
    pusher = SensorLoggerPusher(None, sensors)
    batches = [pusher.body(None if k == 0 else 0.1 * k, 0.1 * (k + 1)) for k in range(40)]  # 4 s, 0.1 s each
    shuffle = random.Random(5)
    order = [k for start in range(0, 40, 4) for k in shuffle.sample(range(start, start + 4), 4)]
    gyro = sum(e["name"] == "gyroscope" for b in batches for e in b["payload"])
    with imutrack_serve("--source", "sensorlogger:?platform=android", "--port", "0") as url:
        pusher.url = url + "/push/sensorlogger"
        statuses = [pusher.post(batches[k]) for k in order]
        health = wait_for_json(url + "/health", lambda d: d["samples"]["integrated"] == gyro
                               and d["source"]["waiting_batches"] == 0, what="every gyro event integrated")
        _, doc = get_json(url + "/orientation")
    assert order != sorted(order) and statuses == [200] * len(order)
    source = health["source"]
    assert source["missed_batches"] == 0 and source["late_batches"] == 0 and source["merge"]["out_of_order"] == 0
    assert source["samples"] == gyro and doc["mode"] == "marg" and angle_to_truth(doc) < 0.5
