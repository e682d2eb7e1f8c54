"""The phone emulators behave as the apps do (simulator/phone: each module names the app files it follows).

What the apps' sources say, checked here against the emulators over real sockets:
SensorServer 6.4.0's close codes, two-type minimum and 5 Hz default; phyphox's strict URI
parsing (Android), ``full`` only, the threshold nudge, 8-digit numbers, omitted buffers and
clear semantics on Android and iOS; Sensor Logger's messageId from 0, no total acceleration
on iOS, out-of-order arrival. Ground truth is rebuilt from SimulatedImu with the parameters
simulator.phone documents, not taken from the emulator's bookkeeping.
"""

from __future__ import annotations

import json
import math
import threading
import time
import urllib.error
import urllib.request
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from urllib.parse import quote

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, PhyphoxEmulator, SensorLoggerPusher, SensorServerEmulator
from support import TIMEOUT, wait_for
from support.phone import EIGHT_DIGITS, FLOAT32, Truth

GYRO, ACC, MAG = "android.sensor.gyroscope", "android.sensor.accelerometer", "android.sensor.magnetic_field"
OPENER = urllib.request.build_opener(urllib.request.ProxyHandler({}))


def get(url: str) -> tuple[int, bytes, dict]:
    """(status, body, headers) of GET url, error statuses included."""
    try:
        with OPENER.open(url, timeout=TIMEOUT) as response:
            return response.status, response.read(), dict(response.headers)
    except urllib.error.HTTPError as error:
        return error.code, error.read(), dict(error.headers)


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
        t4, _, _ = phone.series(kind, 0.5, 1.5, every=4)  # a slower sampling: every 4th event
        np.testing.assert_array_equal(t4, times[(times > 0.5) & (times <= 1.5) & (np.arange(len(times)) % 4 == 0)])
    events = phone.events(0.5, 1.0)
    assert [e[0] for e in events] == sorted(e[0] for e in events)
    assert all(0.5 < e[0] <= 1.0 for e in events)
    assert [sum(e[1] == k for e in events) for k in ("gyr", "acc", "mag")] == pytest.approx([100, 50, 25], abs=2)


# -- SensorServer ---------------------------------------------------------------------------

def ws_url(emulator, path: str) -> str:
    return f"ws://127.0.0.1:{emulator.port}{path}"


def types_path(*types) -> str:
    return "/sensors/connect?types=" + quote(json.dumps(list(types)), safe="")


def close_of(emulator, path: str) -> tuple[int, str]:
    """The close code and reason the emulated app answers a subscription to ``path`` with."""
    with connect(ws_url(emulator, path), proxy=None) as ws, pytest.raises(ConnectionClosed) as closed:
        while True:
            ws.recv(timeout=TIMEOUT)
    return closed.value.rcvd.code, closed.value.rcvd.reason


@pytest.fixture
def sensorserver():
    phone = PhoneSensors("static", spec=ImuSpec.ideal(), speed=4.0)
    emulator = SensorServerEmulator(phone, available=("gyr", "acc"), http=True).start()
    yield emulator
    emulator.stop()


def test_sensorserver_close_codes(sensorserver):
    """SensorWebSocketServer.kt: the handshake is accepted, then the request is refused with a code."""
    assert close_of(sensorserver, types_path(GYRO, ACC, MAG)) == (4001, f"sensor of type {MAG} not found")
    assert close_of(sensorserver, types_path(GYRO)) == (4007, "At least two sensor types must be specified")
    assert close_of(sensorserver, types_path())[0] == 4008
    assert close_of(sensorserver, "/sensors/connect")[0] == 4003
    assert close_of(sensorserver, "/sensors/connect?types=" + quote("[gyro", safe=""))[0] == 4006
    assert close_of(sensorserver, f"/sensor/connect?type={MAG}") == (4001, f"Sensor of type {MAG} not found")
    assert close_of(sensorserver, "/sensor/connect")[0] == 4003
    assert close_of(sensorserver, "/sensor/connect?type=")[0] == 4008
    assert close_of(sensorserver, "/gps")[0] == 4009
    assert close_of(sensorserver, "/sensors")[0] == 4002
    assert sensorserver.handshakes == 10 and sensorserver.connections == 0


def test_sensorserver_messages_rate_stop_and_kick(sensorserver):
    with connect(ws_url(sensorserver, f"/sensor/connect?type={ACC.upper()}"), proxy=None) as ws:  # any case
        text = ws.recv(timeout=TIMEOUT)
    message = json.loads(text)
    assert list(message) == ["values", "timestamp", "accuracy"]  # no type on the single-sensor endpoint
    assert isinstance(message["timestamp"], int) and message["accuracy"] == 3
    assert FLOAT32(message["values"][2]) == FLOAT32(9.80665) and "9.80665" in text  # a Java float, shortest digits
    # the default rate, 200000 us: every 40th gyro event of the 200 Hz hardware, 5 Hz
    assert sensorserver.sampling_period_us == 200_000 and sensorserver.every("gyr") == 40
    with connect(ws_url(sensorserver, types_path(GYRO, ACC)), proxy=None) as ws:
        stamps = [json.loads(ws.recv(timeout=TIMEOUT)) for _ in range(6)]
        gyro = [m["timestamp"] for m in stamps if m["type"] == GYRO]
        assert len(gyro) >= 2 and all(b - a == 200_000_000 for a, b in zip(gyro, gyro[1:]))
        sensorserver.kick()
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=TIMEOUT)
    assert closed.value.rcvd.code == 4005
    with connect(ws_url(sensorserver, types_path(GYRO, ACC)), proxy=None) as ws:
        ws.recv(timeout=TIMEOUT)
        sensorserver.stop()
        with pytest.raises(ConnectionClosed) as closed:
            while True:
                ws.recv(timeout=TIMEOUT)
    assert closed.value.rcvd.code == 4004 and closed.value.rcvd.reason == "Server stopped"


def test_sensorserver_web_page_endpoints(sensorserver):
    """RequestHandler.kt: /wsport and /sensors on the app's HTTP port (9090 by default) when its page is on."""
    base = f"http://127.0.0.1:{sensorserver.http.port}"
    assert json.loads(get(base + "/wsport")[1]) == {"portNo": sensorserver.port}
    assert [s["type"] for s in json.loads(get(base + "/sensors")[1])] == [GYRO, ACC]


# -- phyphox --------------------------------------------------------------------------------

@pytest.fixture(params=["android", "ios"])
def phyphox(request):
    phone = PhoneSensors("random", spec=ImuSpec.ideal(), seed=4, speed=4.0)
    emulator = PhyphoxEmulator(phone, platform=request.param, experiment=("gyr", "acc")).start()
    yield emulator
    emulator.stop()


def reply(emulator, query: str) -> tuple[int, dict | bytes]:
    status, body, _ = get(f"http://127.0.0.1:{emulator.port}/get?{query}")
    return status, (json.loads(body) if status == 200 else body)


def test_phyphox_measures_only_once_started(phyphox):
    status, doc = reply(phyphox, "gyr_time=full")
    assert status == 200 and doc["buffer"]["gyr_time"]["buffer"] == [] and doc["status"]["measuring"] is False
    assert get(f"http://127.0.0.1:{phyphox.port}/control?cmd=start")[0] == 200
    wait_for(lambda: len(reply(phyphox, "gyr_time=full")[1]["buffer"]["gyr_time"]["buffer"]) > 20, "data")
    assert reply(phyphox, "gyr_time=full")[1]["status"]["measuring"] is True


def test_phyphox_requests_as_each_platform_parses_them(phyphox):
    phyphox.start_measuring()
    wait_for(lambda: phyphox.experiment_time() > 0.5, "half a second measured")
    android = phyphox.platform == "android"
    # a raw "|": java.net.URI refuses it (JLHTTP: 400); CFURL does too (GCDWebServer: 500)
    assert reply(phyphox, "gyr_time=full&gyrX=0.1|gyr_time")[0] == (400 if android else 500)
    # "full|REF": Double.valueOf("full") throws on Android (500); Swift's Double() gives -inf: everything
    status, doc = reply(phyphox, "gyr_time=full&gyrX=full%7Cgyr_time")
    assert status == (500 if android else 200)
    status, doc = reply(phyphox, "gyr_time=full&gyrX=full&gyrY=full&magX=full&mag_time=full")
    assert status == 200 and set(doc["buffer"]) == {"gyr_time", "gyrX", "gyrY"}  # the experiment has no mag
    assert doc["buffer"]["gyrX"]["updateMode"] == "full"
    times = doc["buffer"]["gyr_time"]["buffer"]
    truth = Truth(phyphox.sensors, phyphox.sensors.now() + 1.0)
    t_true = truth.data["gyr"][0][: len(times)]
    if android:  # DecimalFormat("0.#######E0"): 8 significant digits
        np.testing.assert_array_equal(times, EIGHT_DIGITS(t_true - t_true[0] + times[0]))
        assert b"E" in get(f"http://127.0.0.1:{phyphox.port}/get?gyr_time=full")[1]
    else:  # JSONSerialization: full precision
        np.testing.assert_allclose(np.diff(times), np.diff(t_true), rtol=0, atol=1e-12)
    # T, then T|REF percent-encoded: values after T + 10^floor(log10(T / 1e7))
    threshold = times[len(times) // 2]
    status, doc = reply(phyphox, f"gyr_time={threshold!r}&gyrX={threshold!r}%7Cgyr_time")
    newer = doc["buffer"]["gyr_time"]["buffer"]
    nudge = 10.0 ** math.floor(math.log10(threshold / 1e7))
    assert doc["buffer"]["gyrX"]["updateMode"] == "partial" and len(doc["buffer"]["gyrX"]["buffer"]) == len(newer)
    assert newer[0] > threshold + nudge and newer[0] == times[len(times) // 2 + 1]
    # an empty value asks for the last value only
    assert reply(phyphox, "gyr_time=")[1]["buffer"]["gyr_time"]["updateMode"] == "single"


def test_phyphox_clear_keeps_the_session_and_restarts_time(phyphox):
    phyphox.start_measuring()
    wait_for(lambda: phyphox.experiment_time() > 1.0, "a second measured")
    _, before = reply(phyphox, "gyr_time=full")
    t_old = before["buffer"]["gyr_time"]["buffer"][-1]
    assert get(f"http://127.0.0.1:{phyphox.port}/control?cmd=clear")[0] == 200  # stops and empties
    partial = f"gyr_time={t_old!r}&gyrX={t_old!r}%7Cgyr_time"
    _, after = reply(phyphox, partial)
    assert after["status"]["session"] == before["status"]["session"] and after["status"]["measuring"] is False
    # Android forces one full update (of the now empty buffers); iOS answers the request as asked
    assert after["buffer"]["gyrX"]["updateMode"] == ("full" if phyphox.platform == "android" else "partial")
    assert reply(phyphox, partial)[1]["buffer"]["gyrX"]["updateMode"] == "partial"  # only once
    phyphox.start_measuring()
    wait_for(lambda: phyphox.experiment_time() > 0.3, "measuring again")
    _, restarted = reply(phyphox, "gyr_time=full")
    times = restarted["buffer"]["gyr_time"]["buffer"]
    assert 0 < times[0] < 0.02 and times[-1] < t_old  # time began again at 0
    assert reply(phyphox, partial)[1]["buffer"]["gyr_time"]["buffer"] == []  # asking after the old T: nothing


def test_phyphox_pause_resumes_the_experiment_time(phyphox):
    phyphox.start_measuring()
    wait_for(lambda: phyphox.experiment_time() > 0.3, "measured")
    phyphox.stop_measuring()
    paused = phyphox.experiment_time()
    time.sleep(0.2)
    assert phyphox.experiment_time() == paused
    phyphox.start_measuring()
    wait_for(lambda: phyphox.experiment_time() > paused + 0.3, "measured again")
    times = np.array(reply(phyphox, "gyr_time=full")[1]["buffer"]["gyr_time"]["buffer"])
    assert np.all(np.diff(times) > 0) and np.max(np.diff(times)) < 0.02  # no gap for the pause


def test_phyphox_android_forced_full_answers_any_value():
    """parseBufferRequest: ``value.equals("full") || forceFullUpdate`` is tested before the number is
    parsed, so the one forced full update answers even "full|REF"; the next such request fails."""
    emulator = PhyphoxEmulator(PhoneSensors("static"), experiment=("gyr",), measuring=True).start()
    try:
        emulator.clear()
        status, doc = reply(emulator, "gyr_time=1.0&gyrX=full%7Cgyr_time")
        assert status == 200 and doc["buffer"]["gyrX"]["updateMode"] == "full"
        assert reply(emulator, "gyr_time=1.0&gyrX=full%7Cgyr_time")[0] == 500
    finally:
        emulator.stop()


# -- Sensor Logger --------------------------------------------------------------------------

class Recorder:
    """An HTTP server on 127.0.0.1 recording the bodies POSTed to it, in arrival order."""

    def __init__(self, status: int = 200, text: bytes = b""):
        owner = self
        self.bodies: list[dict] = []

        class Handler(BaseHTTPRequestHandler):
            def do_POST(self):
                owner.bodies.append(json.loads(self.rfile.read(int(self.headers["Content-Length"]))))
                self.send_response(status)
                self.send_header("Content-Length", str(len(text)))
                self.end_headers()
                self.wfile.write(text)

            def log_message(self, *args):
                pass

        class Server(ThreadingHTTPServer):
            request_queue_size = 64  # posts come concurrently: socketserver's backlog of 5 resets some

        self.server = Server(("127.0.0.1", 0), Handler)
        self.url = f"http://127.0.0.1:{self.server.server_address[1]}/push"
        self.thread = threading.Thread(target=self.server.serve_forever, args=(0.05,), daemon=True)
        self.thread.start()

    def close(self):
        self.server.shutdown()
        self.server.server_close()
        self.thread.join(TIMEOUT)


def test_sensorlogger_bodies_follow_the_documented_form():
    phone = PhoneSensors("static", spec=ImuSpec.ideal())
    android = SensorLoggerPusher(sensors=phone)
    first = android.body(None, 0.1)
    assert set(first) == {"messageId", "sessionId", "deviceId", "payload"} and first["messageId"] == 0
    assert android.body(0.1, 0.2)["messageId"] == 1
    names = {e["name"] for e in first["payload"]}
    assert names == {"gyroscope", "totalacceleration", "accelerometer", "gravity", "magnetometer", "orientation"}
    total = next(e for e in first["payload"] if e["name"] == "totalacceleration")
    assert list(total["values"]) == ["z", "y", "x"] and total["values"]["z"] == pytest.approx(9.80665)
    assert isinstance(total["time"], int) and total["accuracy"] == 3
    ios = SensorLoggerPusher(sensors=phone, platform="ios").body(None, 0.1)
    names = [e["name"] for e in ios["payload"]]
    assert "totalacceleration" not in names and "gravity" in names  # iOS: no total acceleration
    gravity = [e for e in ios["payload"] if e["name"] == "gravity"]
    user = [e for e in ios["payload"] if e["name"] == "accelerometer"]
    assert [e["time"] for e in gravity] == [e["time"] for e in user]  # one device-motion update
    assert gravity[0]["values"]["z"] == pytest.approx(-9.80665)  # iOS sign, not standardised
    assert user[0]["values"]["z"] == pytest.approx(0.0, abs=1e-12) and "accuracy" not in gravity[0]
    assert "gravity" not in {e["name"] for e in SensorLoggerPusher(sensors=phone, platform="ios",
                                                                   gravity=False).body(None, 0.1)["payload"]}
    with pytest.raises(ValueError, match="no total acceleration"):
        SensorLoggerPusher(platform="ios", total=True)


def test_sensorlogger_batches_arrive_out_of_order_and_499_is_shown():
    recorder = Recorder(status=499, text=b"hello from the server")
    pusher = SensorLoggerPusher(recorder.url, PhoneSensors("static", speed=4.0), interval=0.05, reorder=0.5)
    try:
        pusher.start()
        wait_for(lambda: len(recorder.bodies) >= 30, "30 batches")
        pusher.stop()
    finally:
        recorder.close()
    ids = [b["messageId"] for b in recorder.bodies]
    assert pusher.failures == 0, pusher.last_error
    assert sorted(ids) == list(range(len(ids))) and ids != sorted(ids)  # all, from 0, not in order
    assert pusher.notice == "hello from the server" and pusher.replies[499] == len(ids)
