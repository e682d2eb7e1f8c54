"""Helpers of the phone source tests: misbehaving servers, and ground truth rebuilt independently.

Ground truth is rebuilt from SimulatedImu with the parameters simulator.phone documents
(gyro seed, acc seed + 1 and mag seed + 2; acc/mag jitter 0.2 periods), not taken from
the emulator's bookkeeping. The apps round what they send: SensorServer's values are Java
floats (``FLOAT32``), phyphox on Android writes 8 significant digits (``EIGHT_DIGITS``);
the comparisons apply the same rounding to the truth.
"""

from __future__ import annotations

import contextlib
import socket
import threading
import time

import numpy as np

from imutrack.orientation import quaternion as quat
from imutrack.simulator.imu import SimulatedImu
from imutrack.simulator.phone import PhoneSensors

from . import TIMEOUT


def FLOAT32(values):
    """Values as the Java floats SensorServer sends (float32)."""
    return np.asarray(values, dtype=np.float64).astype(np.float32)


def EIGHT_DIGITS(values):
    """Values rounded to 8 significant digits, half-even, as phyphox on Android writes them."""
    a = np.asarray(values, dtype=np.float64)
    out = np.empty_like(a)
    for index, v in np.ndenumerate(a):
        out[index] = float(f"{v:.7e}") if v != 0 else 0.0
    return out


def EXACT(values):
    return np.asarray(values, dtype=np.float64)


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
            with contextlib.suppress(OSError):
                s.shutdown(socket.SHUT_RDWR)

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

    def gyro_index(self, gyr, quantise=EXACT) -> int:
        """Index of the gyro reading equal to ``gyr`` (exactly, once both are rounded by ``quantise``)."""
        rows = np.flatnonzero((quantise(self.data["gyr"][1]) == quantise(gyr)).all(axis=1))
        assert len(rows) == 1, f"gyro reading {gyr} found {len(rows)} times in the truth"
        return int(rows[0])

    def reading(self, kind: str, t: float, max_age: float, after: float):
        """The latest ``kind`` reading with after < t_r <= t and t - t_r <= max_age, or None."""
        times, values, _ = self.data[kind]
        j = int(np.searchsorted(times, t, side="right")) - 1
        if j < 0 or times[j] <= after or t - times[j] > max_age:
            return None
        return tuple(values[j])


def check_against_truth(samples, truth: Truth, max_age: float = 0.1, settle: float = 0.0, quantise=EXACT,
                        time_atol: float = 2e-8):
    """Delivered samples are consecutive gyro readings of the truth, with the right times and acc/mag.

    Returns the truth index of the first sample. Acc/mag are checked for samples more than
    ``settle`` s after the first (before it, readings sent before the first gyro may be missing).
    quantise: the rounding the app applies to values (both sides are compared after it);
    time_atol: s, the tolerance of the times relative to the first (the app's rounding of times).
    """
    assert len(samples) > 10
    k0 = truth.gyro_index(samples[0].gyr, quantise)
    t_true, gyr_true, _ = truth.data["gyr"]
    n = len(samples)
    gyr = np.array([s.gyr for s in samples])
    np.testing.assert_array_equal(quantise(gyr), quantise(gyr_true[k0:k0 + n]))
    t = np.array([s.t for s in samples])
    np.testing.assert_allclose(t - t[0], t_true[k0:k0 + n] - t_true[k0], rtol=0, atol=time_atol)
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
                np.testing.assert_allclose(quantise(got), quantise(expected), rtol=0, atol=1e-12)
        checked += 1
    assert checked > 0
    return k0


def integration_error(samples, truth: Truth, k0: int) -> float:
    """Largest angle (rad) between the integrated delivered gyro and the true orientation."""
    from imutrack.orientation.integrate import integrate_gyro

    t = np.array([s.t for s in samples])
    gyr = np.array([s.gyr for s in samples])
    q_true = truth.data["gyr"][2][k0:k0 + len(samples)]
    q = integrate_gyro(gyr[1:], np.diff(t), q0=q_true[0])
    return float(np.max(quat.angle_between(q, q_true[1:])))


# -- the emulators ------------------------------------------------------------------------
