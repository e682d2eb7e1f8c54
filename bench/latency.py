"""Latency from bytes written to a serial port until GET /orientation reflects them.

    python bench/latency.py [--n 300] [--protocol imutrack]

The whole live path runs for real: a pseudo-terminal (the device), SerialSource
(pyserial, read with a bounded timeout), the protocol parser, the bounded buffer,
the fusion filter, and uvicorn on 127.0.0.1. For each of --n samples the bench
writes one sample's bytes to the pty, notes the time, then polls /orientation over
one keep-alive HTTP connection until the served "t" is that sample's time. It
prints the median and the 99th percentile, in milliseconds. Samples are written
every 5 ms (a 200 Hz device); polling adds up to one request's time (~0.3 ms).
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

from imutrack.drivers.protocols import encoder
from imutrack.drivers.serial_source import SerialSource
from imutrack.orientation.fusion import FusionFilter
from imutrack.orientation.sample import Sample, Vec3
from imutrack.service.app import create_app
from imutrack.service.tracker import Tracker
from imutrack.simulator.pty import PtyDevice


def serve(app):
    sock = socket.create_server(("127.0.0.1", 0))
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, timeout_graceful_shutdown=1))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    while not server.started:
        time.sleep(0.01)
    return server, thread, sock.getsockname()[1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--n", type=int, default=300, help="samples to time")
    parser.add_argument("--protocol", default="imutrack", choices=["imutrack", "ximu3", "xsens"],
                        help="a protocol with device time")
    args = parser.parse_args()

    encode = encoder(args.protocol)
    options = {"mag_scale": 1.0} if args.protocol in ("ximu3", "xsens") else {}
    with PtyDevice() as device:
        source = SerialSource(device.path, protocol=args.protocol, **options)
        tracker = Tracker(source, FusionFilter())
        server, thread, port = serve(create_app(tracker))
        connection = http.client.HTTPConnection("127.0.0.1", port, timeout=10)

        def served_t() -> float | None:
            connection.request("GET", "/orientation")
            response = connection.getresponse()
            body = response.read()
            return json.loads(body)["t"] if response.status == 200 else None

        latencies = []
        for k in range(args.n + 20):  # the first 20 warm the path up
            t = 1.0 + 0.005 * k  # s, device time
            sample = Sample(t, Vec3(0.01, -0.02, 0.03), Vec3(0.0, 0.0, 9.81), Vec3(0.0, 20.0, -40.0))
            data = encode(sample, None, **options)
            written_at = time.perf_counter()
            device.write(data)
            while True:
                current = served_t()
                if current is not None and current >= t - 1e-9:
                    break
            if k >= 20:
                latencies.append(time.perf_counter() - written_at)
            time.sleep(max(0.0, 0.005 - (time.perf_counter() - written_at)))
        connection.close()
        server.should_exit = True
        thread.join(5)
        tracker.stop()

    ms = sorted(1e3 * x for x in latencies)
    p99 = ms[min(len(ms) - 1, int(round(0.99 * (len(ms) - 1))))]
    print(f"pty -> serial source ({args.protocol}) -> fusion -> /orientation, {len(ms)} samples")
    print(f"latency median {statistics.median(ms):.2f} ms, p99 {p99:.2f} ms, max {ms[-1]:.2f} ms")


if __name__ == "__main__":
    main()
