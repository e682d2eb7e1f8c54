"""SensorLoggerPushSource: accept() with documented bodies (Android, iOS), and through a real HTTP POST.

What Sensor Logger's documentation says the app does (awesome-sensor-logger PUSHING.md, UNITS.md):
messageId counts the messages from 0 and they "can be received out-of-order"; iOS sends no
total acceleration, so Gravity must be on; a 499 reply's text is shown to the user.
"""

import json
import math
import random
import threading
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

import numpy as np
import pytest

from imutrack.drivers.logs.sensorlogger import read_sensorlogger
from imutrack.drivers.phone.sensorlogger import SensorLoggerPushSource
from imutrack.orientation import quaternion as quat
from imutrack.orientation.sample import Vec3
from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, SensorLoggerPusher
from imutrack.simulator.profiles import Static
from support import Running, wait_for
from support.phone import (
    Truth,
    check_against_truth,
    integration_error,
)

T0 = 1698501144401773000  # UTC epoch ns, from the documented example


def xyz(x, y, z):
    return {"x": x, "y": y, "z": z}


def test_a_documented_android_batch():
    body = {"messageId": 0, "sessionId": "s1", "deviceId": "d1", "payload": [
        {"name": "gyroscope", "time": T0, "values": xyz(0.1, 0.2, 0.3), "accuracy": 3},
        {"name": "gyroscope", "time": T0 + 10_000_000, "values": xyz(0.4, 0.5, 0.6), "accuracy": 3},
        {"name": "totalacceleration", "time": T0 - 1_000_000, "values": xyz(0.0, 0.1, 9.8)},
        {"name": "magnetometer", "time": T0 - 2_000_000, "values": xyz(20.0, 5.0, -40.0), "accuracy": 3},
        {"name": "gyroscopeuncalibrated", "time": T0, "values": xyz(9, 9, 9)},
        {"name": "orientation", "time": T0, "values": {"qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0,
                                                        "roll": 0, "pitch": 0, "yaw": 0}},
    ]}
    source = SensorLoggerPushSource()
    result = source.accept(json.dumps(body).encode())
    assert result == {"ok": True, "error": None, "accepted": 5, "rejected": 0, "ignored": 1, "reason": None,
                      "notice": None}
    with Running(source) as run:
        wait_for(lambda: len(run.samples) == 2, "two samples")
    a, b = run.samples
    assert a.t == pytest.approx(0.002, abs=1e-12) and b.t == pytest.approx(0.012, abs=1e-12)
    assert a.gyr == Vec3(0.1, 0.2, 0.3) and b.gyr == Vec3(0.4, 0.5, 0.6)
    assert a.acc == b.acc == Vec3(0.0, 0.1, 9.8) and a.mag == Vec3(20.0, 5.0, -40.0)
    status = source.status()
    assert status["reference"] == {"t": 0.002, "q": [1.0, 0.0, 0.0, 0.0], "frame": "ENU"}
    assert status["session"] == "s1" and status["device"] == "d1" and status["entries_ignored"] == 1
    json.dumps(status)


def bodies(pusher, n, interval=0.2):
    """The first ``n`` batches the app would push, ``interval`` s of phone time each."""
    return [pusher.body(None if k == 0 else interval * k, interval * (k + 1)) for k in range(n)]


@pytest.mark.parametrize("platform, standardised, total", [
    ("android", False, True), ("android", False, False), ("ios", False, False), ("ios", True, False),
])
def test_pushed_batches_equal_the_simulator(platform, standardised, total):
    phone = PhoneSensors("random", spec=ImuSpec.ideal(), seed=11)
    pusher = SensorLoggerPusher(sensors=phone, platform=platform, standardised=standardised, total=total)
    source = SensorLoggerPushSource(platform=platform, standardised=standardised)
    for body in bodies(pusher, 15):  # 3 s in 0.2 s batches
        result = source.accept(body)
        assert result["ok"] and result["rejected"] == 0 and result["notice"] is None
    with Running(source) as run:
        wait_for(lambda: source.status()["queued"] == 0 and len(run.samples) >= 590, "samples")
    truth = Truth(phone, 3.5)
    k0 = check_against_truth(run.samples, truth)
    assert k0 == 0
    assert integration_error(run.samples, truth, k0) < 1e-9
    status = source.status()
    assert status["acc_without_gravity"] == 0 and status["missed_batches"] == 0 and status["warnings"] == []
    t_acc, _, q_acc = truth.data["acc"]
    j = int(np.searchsorted(t_acc, 3.0, side="right")) - 1  # the last orientation entry pushed
    np.testing.assert_allclose(source.status()["reference"]["q"], q_acc[j], rtol=0, atol=1e-15)


def test_the_platform_option_decides_the_acceleration_sign():
    phone = PhoneSensors("static", spec=ImuSpec.ideal())
    body = SensorLoggerPusher(sensors=phone, platform="ios").body(None, 0.5)
    wrong = SensorLoggerPushSource(platform="android")  # (the acceleration is built from accelerometer + gravity)
    wrong.accept(body)
    with Running(wrong) as run:
        wait_for(lambda: len(run.samples) > 10, "samples")
    assert run.samples[-1].acc.z == pytest.approx(-9.80665)  # an iOS phone read as Android: upside down


@pytest.mark.parametrize("platform, standardised", [("android", False), ("ios", False), ("ios", True)])
def test_signs_agree_with_the_export_reader(tmp_path, platform, standardised):
    """The same phone data read from an export (drivers.logs) and pushed give the same acc/gyr/mag."""
    q0 = quat.from_euler_zyx(np.array([0.3, -0.4, 0.5]))
    phone = PhoneSensors(Static(q0), spec=ImuSpec.ideal())
    pusher = SensorLoggerPusher(sensors=phone, platform=platform, standardised=standardised)
    body = pusher.body(None, 1.0)
    files = {"gyroscope": "Gyroscope.csv", "totalacceleration": "TotalAcceleration.csv",
             "accelerometer": "Accelerometer.csv", "gravity": "Gravity.csv", "magnetometer": "Magnetometer.csv"}
    for name, filename in files.items():
        rows = [e for e in body["payload"] if e["name"] == name]
        if not rows:
            continue  # iOS: no TotalAcceleration.csv
        lines = ["time,seconds_elapsed,z,y,x"] + [
            f"{e['time']},{(e['time'] - pusher.epoch_ns) / 1e9!r},"
            f"{e['values']['z']!r},{e['values']['y']!r},{e['values']['x']!r}"
            for e in rows]
        (tmp_path / filename).write_text("\n".join(lines) + "\n")
    (tmp_path / "Metadata.csv").write_text(
        "version,device name,recording time,platform,appVersion,device id,sensors,sampleRateMs\n"
        f"3,phone,2023-10-28,{platform},1.0,x,gyroscope,5\n")
    recording = read_sensorlogger(tmp_path, standardised=standardised)
    source = SensorLoggerPushSource(platform=platform, standardised=standardised)
    source.accept(body)
    with Running(source) as run:
        wait_for(lambda: len(run.samples) >= 150, "samples")
    batch = recording.batch
    row = 100
    sample = run.samples[row]
    np.testing.assert_allclose(sample.gyr, batch.gyr[row], atol=1e-12)
    np.testing.assert_allclose(sample.acc, batch.acc[row], atol=1e-12)
    np.testing.assert_allclose(sample.mag, batch.mag[row], atol=1e-12)
    assert sample.acc.z == pytest.approx(quat.rotate(quat.conjugate(q0), np.array([0, 0, 9.80665]))[2])


def test_bad_bodies_are_refused_with_a_reason():
    source = SensorLoggerPushSource()
    for body in (b"not json", b"[1]", b"\xff\xfe", b"[" * 100_000, None, 5, {"payload": 5},
                 {"payload": [], "sessionId": 7}, json.dumps({"messageId": 1}).encode()):
        result = source.accept(body)
        assert result["ok"] is False and result["error"] == "bad_body" and result["accepted"] == 0, body
        assert isinstance(result["reason"], str)
    status = source.status()
    assert status["bad_batches"] == 9 and status["batches"] == 0 and status["last_error"]


def test_bad_entries_among_good_ones_are_counted():
    good = {"name": "gyroscope", "time": T0, "values": xyz(0.1, 0.2, 0.3)}
    bad = [
        "gyroscope",
        {"time": T0, "values": xyz(0, 0, 0)},
        {"name": 5, "time": T0, "values": xyz(0, 0, 0)},
        {"name": "gyroscope", "time": "now", "values": xyz(0, 0, 0)},
        {"name": "gyroscope", "time": 1.5, "values": xyz(0, 0, 0)},
        {"name": "gyroscope", "time": True, "values": xyz(0, 0, 0)},
        {"name": "gyroscope", "time": T0, "values": [0, 0, 0]},
        {"name": "gyroscope", "time": T0, "values": {"x": 0, "y": 0}},
        {"name": "magnetometer", "time": T0, "values": xyz(0, "1", 0)},
        {"name": "totalacceleration", "time": T0, "values": xyz(0, False, 0)},
        {"name": "orientation", "time": T0, "values": xyz(0, 0, 0)},
    ]
    text = json.dumps({"sessionId": "s", "payload": [good] + bad + [
        {"name": "gyroscope", "time": T0 + 5_000_000, "values": xyz(0.2, 0.2, 0.2)}]})
    nan = json.dumps({"name": "gyroscope", "time": T0 + 1, "values": {"x": math.nan, "y": 0, "z": 0}})
    text = text.replace('"payload": [', '"payload": [' + nan + ", ")
    source = SensorLoggerPushSource()
    result = source.accept(text)
    assert result["ok"] and result["accepted"] == 2 and result["rejected"] == len(bad) + 1
    assert result["reason"].startswith("payload[0]: gyroscope: non-finite")
    with Running(source) as run:
        wait_for(lambda: len(run.samples) == 2, "the good samples")
    assert [s.gyr for s in run.samples] == [Vec3(0.1, 0.2, 0.3), Vec3(0.2, 0.2, 0.2)]


def test_accelerometer_plus_gravity_and_missing_gravity():
    source = SensorLoggerPushSource(max_age=0.05)
    source.accept({"sessionId": "s", "payload": [
        {"name": "accelerometer", "time": T0, "values": xyz(1.0, 0.0, 0.0)},  # no gravity yet
        {"name": "gyroscope", "time": T0 + 1, "values": xyz(0, 0, 0)},
        {"name": "gravity", "time": T0 + 10_000_000, "values": xyz(0.0, 0.0, 9.8)},
        {"name": "accelerometer", "time": T0 + 10_000_000, "values": xyz(1.0, 0.0, 0.0)},
        {"name": "gyroscope", "time": T0 + 11_000_000, "values": xyz(0, 0, 0)},
        {"name": "accelerometer", "time": T0 + 200_000_000, "values": xyz(2.0, 0.0, 0.0)},  # gravity too old
        {"name": "gyroscope", "time": T0 + 201_000_000, "values": xyz(0, 0, 0)},
    ]})
    with Running(source) as run:
        wait_for(lambda: len(run.samples) == 3, "samples")
    assert [s.acc for s in run.samples] == [None, Vec3(1.0, 0.0, 9.8), None]
    assert source.status()["acc_without_gravity"] == 2


def test_sessions_message_gaps_and_a_full_queue():
    source = SensorLoggerPushSource(max_queued=3)

    def batch(session, message_id, t_ns):
        return {"messageId": message_id, "sessionId": session,
                "payload": [{"name": "gyroscope", "time": t_ns, "values": xyz(0, 0, 0.1)}]}

    assert source.accept(batch("a", 0, T0))["ok"]
    assert source.accept(batch("a", 3, T0 + 5_000_000))["ok"]  # 1 and 2 never arrived
    assert source.accept(batch("b", 0, 10))["ok"]  # a new recording, its own clock
    refused = source.accept({"sessionId": "b", "payload": [batch("b", 2, 20)["payload"][0]] * 2})
    assert refused["ok"] is False and refused["error"] == "queue_full" and "queue full" in refused["reason"]
    with Running(source) as run:
        wait_for(lambda: len(run.samples) == 3, "samples")
    status = source.status()
    assert status["missed_batches"] == 2 and status["sessions"] == 1 and status["refused_batches"] == 1
    t = [s.t for s in run.samples]
    assert t[1] == pytest.approx(0.005) and t[2] > t[1] and status["time"]["jump"] == 0


def gyro_events(batches) -> int:
    return sum(e["name"] == "gyroscope" for b in batches for e in b["payload"])


def test_batches_pushed_out_of_order_are_all_integrated():
    """Concurrent requests overtake each other: every batch is integrated, in messageId order."""
    phone = PhoneSensors("random", spec=ImuSpec.ideal(), seed=12)
    batches = bodies(SensorLoggerPusher(sensors=phone), 20)
    shuffle = random.Random(3)
    order = [k for start in range(0, 20, 5) for k in shuffle.sample(range(start, start + 5), 5)]
    assert order != sorted(order)
    source = SensorLoggerPushSource()
    with Running(source) as run:
        for k in order:
            assert source.accept(batches[k])["ok"]
        wait_for(lambda: len(run.samples) == gyro_events(batches), "every gyro event")
    truth = Truth(phone, 5.0)
    assert check_against_truth(run.samples, truth) == 0  # consecutive from the first: none dropped
    status = source.status()
    assert status["missed_batches"] == 0 and status["late_batches"] == 0 and status["merge"]["out_of_order"] == 0


def test_a_batch_later_than_the_reorder_window_is_counted_late_not_missed():
    phone = PhoneSensors("random", spec=ImuSpec.ideal(), seed=13)
    batches = bodies(SensorLoggerPusher(sensors=phone), 4)
    source = SensorLoggerPushSource()
    source.REORDER_WAIT = 0.2  # s, short for the test
    with Running(source) as run:
        for k in (0, 2, 3):
            source.accept(batches[k])
        expected = gyro_events([batches[0], batches[2], batches[3]])
        wait_for(lambda: len(run.samples) == expected, "the batches after the gap")
        assert source.status()["missed_batches"] == 1
        source.accept(batches[1])  # it did come, after its place was given up
        source.accept(batches[3])  # and the app never repeats one, but a repeat is counted
        wait_for(lambda: source.status()["late_batches"] == 1 and source.status()["duplicate_batches"] == 1, "late")
    status = source.status()
    assert status["missed_batches"] == 0 and len(run.samples) == expected and status["merge"]["out_of_order"] == 0


def test_a_gap_is_given_up_once_the_window_is_full():
    source = SensorLoggerPushSource()
    window = source.REORDER_WINDOW

    def batch(message_id):
        return {"messageId": message_id, "sessionId": "s",
                "payload": [{"name": "gyroscope", "time": T0 + message_id * 5_000_000, "values": xyz(0, 0, 0.1)}]}

    with Running(source) as run:
        source.accept(batch(0))
        for k in range(2, window + 3):  # 1 never comes
            source.accept(batch(k))
        wait_for(lambda: len(run.samples) == window + 2, "every batch but the missing one")
    assert source.status()["missed_batches"] == 1


def test_ios_without_gravity_tells_the_user():
    """No total acceleration on iOS: without the Gravity sensor only the gyro can be used, and the
    phone's user is told once (the notice the endpoint answers as 499 text)."""
    phone = PhoneSensors("static", spec=ImuSpec.ideal())
    batches = bodies(SensorLoggerPusher(sensors=phone, platform="ios", gravity=False), 5)
    source = SensorLoggerPushSource(platform="ios")
    notices = [source.accept(b)["notice"] for b in batches]
    assert notices[:2] + notices[3:] == [None] * 4 and "turn on the gravity sensor" in notices[2].lower()
    with Running(source) as run:
        wait_for(lambda: len(run.samples) == gyro_events(batches), "samples")
    status = source.status()
    assert all(s.acc is None for s in run.samples) and status["acc_without_gravity"] > 0
    assert len(status["warnings"]) == 1 and "Gravity" in status["warnings"][0]
    with_gravity = SensorLoggerPushSource(platform="ios")
    pusher = SensorLoggerPusher(sensors=phone, platform="ios", session_id="another")
    assert [with_gravity.accept(b)["notice"] for b in bodies(pusher, 5)] == [None] * 5


def test_concurrent_accepts_are_all_counted():
    source = SensorLoggerPushSource()

    def push(worker):
        for k in range(50):
            ns = T0 + (worker * 50 + k) * 1_000_000
            source.accept({"sessionId": "s", "payload": [{"name": "gyroscope", "time": ns, "values": xyz(0, 0, 0)}]})

    with Running(source):
        threads = [threading.Thread(target=push, args=(w,)) for w in range(4)]
        for th in threads:
            th.start()
        for th in threads:
            th.join()
        wait_for(lambda: source.status()["queued"] == 0, "drained")
    status = source.status()
    assert status["batches"] == 200 and status["entries_accepted"] == 200
    assert status["samples"] + status["merge"]["out_of_order"] == 200  # arrival order may interleave workers


class Endpoint:
    """A tiny HTTP server whose POST handler calls ``source.accept`` (as the service's endpoint will)."""

    def __init__(self, source):
        owner = source

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                body = self.rfile.read(int(self.headers.get("Content-Length", 0)))
                result = owner.accept(body)
                status = {None: 200, "bad_body": 400, "queue_full": 503}[result["error"]]
                reply = json.dumps(result).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(reply)))
                self.end_headers()
                self.wfile.write(reply)

            def log_message(self, *args):
                pass

        self.server = ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/sensorlogger"
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.05,), daemon=True)
        self.thread.start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(10)


def test_real_http_posts_from_the_pusher():
    source = SensorLoggerPushSource()
    endpoint = Endpoint(source)
    phone = PhoneSensors("random", spec=ImuSpec.ideal(), seed=2, speed=2.0)
    pusher = SensorLoggerPusher(endpoint.url, phone, interval=0.2)
    try:
        with Running(source) as run:
            pusher.start()
            wait_for(lambda: len(run.samples) >= 400, "samples over HTTP")
            pusher.stop()
        assert pusher.posts >= 2 and pusher.failures == 0
        truth = Truth(phone, phone.now() + 1.0)
        check_against_truth(run.samples, truth, settle=0.1)
        opener = urllib.request.build_opener(urllib.request.ProxyHandler({}))
        request = urllib.request.Request(endpoint.url, data=b"{broken", method="POST")
        with pytest.raises(urllib.error.HTTPError) as err:
            opener.open(request, timeout=10)
        assert err.value.code == 400 and "not JSON" in json.loads(err.value.read())["reason"]
    finally:
        pusher.stop()
        endpoint.close()


def test_options():
    for bad in ({"platform": "windows"}, {"max_queued": 0}, {"max_queued": 1.5}):
        with pytest.raises(ValueError):
            SensorLoggerPushSource(**bad)
    # A batch larger than the queue ever holds is refused whole as too_large (413), even on an empty
    # queue; one that fits is queued; one that would overfill the queue is queue_full (503).
    lone = SensorLoggerPushSource(max_queued=2)
    entries = [{"name": "gyroscope", "time": k, "values": xyz(0, 0, 0)} for k in range(3)]
    refused = lone.accept({"payload": entries})
    assert (refused["ok"], refused["error"], refused["accepted"]) == (False, "too_large", 0)
    assert "at most 2" in refused["reason"] and lone.status()["queued"] == 0
    assert lone.accept({"payload": entries[:2]})["ok"]
    assert lone.accept({"payload": entries[2:]})["error"] == "queue_full"
    source = SensorLoggerPushSource(platform="ios", standardised=True)
    assert source.name == "sensorlogger:?platform=ios&standardised=true"
    assert source.sensors == {"gyr", "acc", "mag"} and not source.status()["live"]
    assert math.isfinite(source.max_age)
