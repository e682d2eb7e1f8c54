"""Latency from a device's event until GET /orientation reflects it: a serial IMU and the phone apps.

    python bench/latency.py [--n 300] [--protocol imutrack] [--rows serial,sensorserver,sensorlogger,phyphox]

The whole live path runs for real: the device (a pseudo-terminal, or an emulated phone
app from simulator/phone on 127.0.0.1), the source, the bounded buffer, the fusion
filter, and uvicorn on 127.0.0.1, polled over one keep-alive HTTP connection. Rows:

* ``serial``: one sample's bytes written to the pty (SerialSource, pyserial), timed until
  the served "t" is that sample's time;
* ``sensorserver``: one gyroscope event sent by the SensorServer emulator over its
  WebSocket (as the app sends each SensorEvent), timed until it is served;
* ``sensorlogger``: one batch (an acceleration and a gyroscope entry) POSTed to
  /push/sensorlogger as Sensor Logger pushes, timed from the start of the POST;
* ``phyphox``: the phyphox emulator records the phone's 200 Hz sensors as the app does and
  the source polls every 50 ms; each newly served "t" is timed from the moment that sample
  was recorded (experiment time), so this row is the age of the newest sample when it is
  first served: it includes the polling period.

Events come every 5 ms (a 200 Hz device); polling /orientation adds up to one request's
time (~0.3 ms). It prints, per row, the median and the 99th percentile in milliseconds.
"""

from __future__ import annotations

import argparse
import http.client
import json
import socket
import statistics
import threading
import time

import uvicorn

from imutrack.drivers import open_source
from imutrack.drivers.protocols import encoder
from imutrack.drivers.serial_source import SerialSource
from imutrack.orientation.fusion import FusionFilter
from imutrack.orientation.sample import Sample, Vec3
from imutrack.service.app import create_app
from imutrack.service.tracker import Tracker
from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, PhyphoxEmulator, SensorServerEmulator
from imutrack.simulator.pty import PtyDevice

PERIOD = 0.005  # s between events
WARM_UP = 20  # events not timed
GYR, ACC, MAG = [0.01, -0.02, 0.03], [0.0, 0.0, 9.81], [0.0, 20.0, -40.0]


class Served:
    """The tracker served by uvicorn on 127.0.0.1, and a keep-alive client of it."""

    def __init__(self, source) -> None:
        self.tracker = Tracker(source, FusionFilter())
        sock = socket.create_server(("127.0.0.1", 0))
        self.port = sock.getsockname()[1]
        config = uvicorn.Config(create_app(self.tracker), log_level="warning", access_log=False,
                                timeout_graceful_shutdown=1)
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, kwargs={"sockets": [sock]}, daemon=True)
        self.thread.start()
        while not self.server.started:
            time.sleep(0.01)
        self.connection = http.client.HTTPConnection("127.0.0.1", self.port, timeout=10)

    def t(self) -> float | None:
        """The served orientation's "t" (s), None before the first."""
        self.connection.request("GET", "/orientation")
        response = self.connection.getresponse()
        body = response.read()
        return json.loads(body)["t"] if response.status == 200 else None

    def until(self, t: float) -> None:
        """Poll until the served t reaches ``t``."""
        while True:
            current = self.t()
            if current is not None and current >= t - 1e-9:
                return

    def close(self) -> None:
        self.connection.close()
        self.server.should_exit = True
        self.thread.join(5)
        self.tracker.stop()


def timed_events(served: Served, n: int, send) -> list[float]:
    """Latencies (s) of ``n`` events: ``send(k)`` emits event k and returns the t it will be served at."""
    latencies = []
    for k in range(n + WARM_UP):
        sent_at = time.perf_counter()
        served.until(send(k))
        if k >= WARM_UP:
            latencies.append(time.perf_counter() - sent_at)
        time.sleep(max(0.0, PERIOD - (time.perf_counter() - sent_at)))
    return latencies


def serial_row(n: int, protocol: str) -> list[float]:
    encode = encoder(protocol)
    options = {"mag_scale": 1.0} if protocol in ("ximu3", "xsens") else {}
    with PtyDevice() as device:
        served = Served(SerialSource(device.path, protocol=protocol, **options))

        def send(k: int) -> float:
            t = 1.0 + PERIOD * k  # s, device time
            device.write(encode(Sample(t, Vec3(*GYR), Vec3(*ACC), Vec3(*MAG)), None, **options))
            return t

        try:
            return timed_events(served, n, send)
        finally:
            served.close()


def sensorserver_row(n: int) -> list[float]:
    emulator = SensorServerEmulator(PhoneSensors("static"), stream=False, sampling_period_us=5000).start()
    served = Served(open_source(f"sensorserver://127.0.0.1:{emulator.port}?sensors=gyr,acc"))
    while emulator.connections < 1 or not emulator.push("acc", 1.0, ACC):  # subscribed: the first event
        time.sleep(0.01)

    def send(k: int) -> float:
        t = 1.0 + PERIOD * (k + 1)  # phone time; the source counts from its first event, at 1.0
        emulator.push("acc", t - 0.001, ACC)
        emulator.push("gyr", t, GYR)
        return t - 1.0

    try:
        return timed_events(served, n, send)
    finally:
        served.close()
        emulator.stop()


def sensorlogger_row(n: int) -> list[float]:
    served = Served(open_source("sensorlogger:?platform=android"))
    pusher = http.client.HTTPConnection("127.0.0.1", served.port, timeout=10)
    ns0 = 1_700_000_000_000_000_000

    def send(k: int) -> float:
        ns = ns0 + round(PERIOD * k * 1e9)
        body = {"messageId": k, "sessionId": "bench", "deviceId": "bench", "payload": [
            {"name": "totalacceleration", "time": ns - 1_000_000, "values": dict(zip("xyz", ACC))},
            {"name": "gyroscope", "time": ns, "values": dict(zip("xyz", GYR))}]}
        pusher.request("POST", "/push/sensorlogger", json.dumps(body), {"Content-Type": "application/json"})
        pusher.getresponse().read()
        return (ns - (ns0 - 1_000_000)) / 1e9  # from the session's first entry

    try:
        return timed_events(served, n, send)
    finally:
        pusher.close()
        served.close()


def phyphox_row(n: int) -> list[float]:
    emulator = PhyphoxEmulator(PhoneSensors("random", spec=ImuSpec.ideal()), measuring=True).start()
    served = Served(open_source(f"phyphox://127.0.0.1:{emulator.port}"))
    latencies: list[float] = []
    last = None
    try:
        while len(latencies) < n + WARM_UP:
            t = served.t()
            if t is not None and t != last:  # a newly served sample: how long since it was recorded
                latencies.append((emulator.experiment_time() - t) / emulator.sensors.speed)
                last = t
        return latencies[WARM_UP:]
    finally:
        served.close()
        emulator.stop()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=300, help="events to time per row")
    parser.add_argument("--protocol", default="imutrack", choices=["imutrack", "ximu3", "xsens"],
                        help="the serial row's protocol (one with device time)")
    parser.add_argument("--rows", default="serial,sensorserver,sensorlogger,phyphox", help="rows to run")
    args = parser.parse_args()
    rows = {
        "serial": (f"pty -> serial source ({args.protocol})", lambda: serial_row(args.n, args.protocol)),
        "sensorserver": ("SensorServer event -> WebSocket source", lambda: sensorserver_row(args.n)),
        "sensorlogger": ("Sensor Logger POST -> push source", lambda: sensorlogger_row(args.n)),
        "phyphox": ("phyphox sample recorded -> 50 ms polling", lambda: phyphox_row(args.n)),
    }
    print(f"{'event -> fusion -> /orientation':44} {'n':>5} {'median ms':>10} {'p99 ms':>8} {'max ms':>8}")
    for name in args.rows.split(","):
        label, run = rows[name.strip()]
        ms = sorted(1e3 * x for x in run())
        p99 = ms[min(len(ms) - 1, int(round(0.99 * (len(ms) - 1))))]
        print(f"{label:44} {len(ms):>5} {statistics.median(ms):>10.2f} {p99:>8.2f} {ms[-1]:>8.2f}")


if __name__ == "__main__":
    main()
