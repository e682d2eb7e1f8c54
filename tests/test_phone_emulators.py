"""The phone emulators themselves, and the helpers the phone source tests share.

Ground truth is rebuilt here from SimulatedImu with the parameters simulator.phone
documents (gyro seed, acc seed + 1 and mag seed + 2; acc/mag jitter 0.2 periods), not
taken from the emulator's bookkeeping.
"""

from __future__ import annotations

import json
import socket
import threading
import time
import urllib.request

import numpy as np
import pytest

from orientation import quaternion as quat
from simulator.imu import ImuSpec, SimulatedImu
from simulator.phone import (
    PhoneSensors,
    PhyphoxEmulator,
    SensorLoggerPusher,
    SensorServerEmulator,
)

from .support import TIMEOUT, wait_for


class GarbageServer:
    """A TCP server on 127.0.0.1 that answers every connection with bytes that are not HTTP."""

    def __init__(self, reply=b"garbage\r\n\r\n"):
        self.reply = reply
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self.connections = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def _serve(self):
        while not self._stop.is_set():
            try:
                conn, _ = self.sock.accept()
            except TimeoutError:
                continue
            with conn:
                self.connections += 1
                try:
                    conn.recv(65536)
                    conn.sendall(self.reply)
                except OSError:
                    pass

    def close(self):
        self._stop.set()
        self._thread.join(TIMEOUT)
        self.sock.close()


class FreezingProxy:
    """A TCP relay on 127.0.0.1 to ``port``; ``frozen`` stops relaying bytes with every socket left open.

    That is a phone that left the network without closing anything (Wi-Fi out of range).
    """

    def __init__(self, port):
        self.upstream = port
        self.frozen = False
        self.sock = socket.create_server(("127.0.0.1", 0))
        self.sock.settimeout(0.1)
        self.port = self.sock.getsockname()[1]
        self._stop = threading.Event()
        self._sockets = []
        self._threads = [threading.Thread(target=self._accept, daemon=True)]
        self._threads[0].start()

    def _accept(self):
        while not self._stop.is_set():
            try:
                client, _ = self.sock.accept()
            except TimeoutError:
                continue
            try:
                server = socket.create_connection(("127.0.0.1", self.upstream), timeout=TIMEOUT)
            except OSError:
                client.close()
                continue
            self._sockets += [client, server]
            for a, b in ((client, server), (server, client)):
                thread = threading.Thread(target=self._pump, args=(a, b), daemon=True)
                thread.start()
                self._threads.append(thread)

    def _pump(self, src, dst):
        src.settimeout(0.05)
        while not self._stop.is_set():
            if self.frozen:
                time.sleep(0.02)
                continue
            try:
                data = src.recv(65536)
            except TimeoutError:
                continue
            except OSError:
                break
            if not data:
                break
            try:
                dst.sendall(data)
            except OSError:
                break
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def close(self):
        self._stop.set()
        for thread in self._threads:
            thread.join(TIMEOUT)
        for s in self._sockets + [self.sock]:
            s.close()


class Truth:
    """The simulated phone's sensors over ``duration`` s, rebuilt independently of the emulator."""

    def __init__(self, phone: PhoneSensors, duration: float):
        self.phone = phone
        self.data = {}
        jitter = {"gyr": 0.0, "acc": 0.2, "mag": 0.2}
        seed_offset = {"gyr": 0, "acc": 1, "mag": 2}
        for kind, rate in phone.rates.items():
            imu = SimulatedImu(phone.profile, rate, phone.spec, phone.seed + seed_offset[kind],
                               jitter_s=jitter[kind] / rate, sensors={"gyr", kind})
            batch, truth = imu.generate(duration)
            self.data[kind] = (batch.t, getattr(batch, kind), truth.q)

    def gyro_index(self, gyr) -> int:
        """Index of the gyro reading equal to ``gyr`` (exactly)."""
        rows = np.flatnonzero((self.data["gyr"][1] == np.asarray(gyr)).all(axis=1))
        assert len(rows) == 1, f"gyro reading {gyr} found {len(rows)} times in the truth"
        return int(rows[0])

    def reading(self, kind: str, t: float, max_age: float, after: float):
        """The latest ``kind`` reading with after < t_r <= t and t - t_r <= max_age, or None."""
        times, values, _ = self.data[kind]
        j = int(np.searchsorted(times, t, side="right")) - 1
        if j < 0 or times[j] <= after or t - times[j] > max_age:
            return None
        return tuple(values[j])


def check_against_truth(samples, truth: Truth, max_age: float = 0.1, settle: float = 0.0):
    """Delivered samples are consecutive gyro readings of the truth, with the right times and acc/mag.

    Returns the truth index of the first sample. Acc/mag are checked for samples more than
    ``settle`` s after the first (before it, readings sent before the first gyro may be missing).
    """
    assert len(samples) > 10
    k0 = truth.gyro_index(samples[0].gyr)
    t_true, gyr_true, _ = truth.data["gyr"]
    n = len(samples)
    gyr = np.array([s.gyr for s in samples])
    np.testing.assert_array_equal(gyr, gyr_true[k0:k0 + n])
    t = np.array([s.t for s in samples])
    np.testing.assert_allclose(t - t[0], t_true[k0:k0 + n] - t_true[k0], rtol=0, atol=2e-8)
    assert np.all(np.diff(t) > 0)
    t_first = t_true[k0]
    checked = 0
    for i, s in enumerate(samples):
        tk = t_true[k0 + i]
        if tk - t_first <= settle:
            continue
        for kind in ("acc", "mag"):
            expected = truth.reading(kind, tk, max_age, after=-np.inf)
            got = getattr(s, kind)
            assert (got is None) == (expected is None), f"sample {i}: {kind} {got} != {expected}"
            if got is not None:
                np.testing.assert_allclose(got, expected, rtol=0, atol=1e-12)
        checked += 1
    assert checked > 0
    return k0


def integration_error(samples, truth: Truth, k0: int) -> float:
    """Largest angle (rad) between the integrated delivered gyro and the true orientation."""
    from orientation.integrate import integrate_gyro

    t = np.array([s.t for s in samples])
    gyr = np.array([s.gyr for s in samples])
    q_true = truth.data["gyr"][2][k0:k0 + len(samples)]
    q = integrate_gyro(gyr[1:], np.diff(t), q0=q_true[0])
    return float(np.max(quat.angle_between(q, q_true[1:])))


# -- the emulators ------------------------------------------------------------------------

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
