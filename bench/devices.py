"""N simulated serial IMUs at 1 kHz each, served by one ``imutrack serve``: CPU, latency and drops as N grows.

    python bench/devices.py [--devices 1,4,16,32] [--rate 1000] [--duration 10] [--publish-hz 250]
                            [--rounds 1] [--imutrack NAME=PATH ...]

For each N the bench opens N pseudo-terminals (simulator.pty.PtyDevice: to the server each is a
serial port) and starts the installed ``imutrack serve --source d0=serial:///dev/pts/..?protocol=imutrack
--source d1=...``: N devices, each its own source thread, buffer, estimator and counters. A writer
thread feeds every pty its samples (the imutrack text protocol, with device time) on a 1 ms tick,
as a USB serial adapter delivers them; a reader process holds one WebSocket per device
(``/devices/dK/ws``) and notes when each document arrives.

Latency, per received document: the time it arrives minus the time the bytes of its last sample
("t" in the document, the device's clock) were written to the pty: serial read, parse, buffer,
estimator, publication, rendering and the WebSocket, end to end (CLOCK_MONOTONIC, which both
processes read). CPU: the server process's user + system time (all its threads) over the measured
window, as a share of one core. Drops: samples written and never integrated (the devices'
/health: buffer overflows, time faults, parser losses; bytes the pty could not take).

Fairness on two cores: the server runs pinned to core 0 (taskset), alone; the writer and the
reader are pinned to core 1. Each N starts a fresh server and warms it up (--warmup s) before
measuring for --duration s. Target (issue 12): 16 devices at 1 kHz on one core, no drops, under 50%.

Side by side: ``--imutrack before=/path/to/other/venv/bin/imutrack --imutrack after=imutrack`` runs
each named command in turn for every device count, in every one of ``--rounds`` rounds (so a busy
shared machine disturbs both alike), and the summary gives each one's range over the rounds.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import shutil
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request

import numpy as np

from imutrack.drivers.protocols import encoder
from imutrack.orientation.sample import Sample, Vec3
from imutrack.simulator.pty import PtyDevice

IMUTRACK = shutil.which("imutrack") or os.path.join(os.path.dirname(sys.executable), "imutrack")
SERVER_CORE, CLIENT_CORE = "0", "1"


def pinned(core: str, *command: str) -> list[str]:
    return ["taskset", "-c", core, *command]


def get(url: str) -> dict:
    with urllib.request.urlopen(url, timeout=10) as response:
        return json.loads(response.read())


def cpu_seconds(pid: int) -> float:
    """CPU time (user + system, every thread) the process ``pid`` has used so far, s."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


# -- the reader (a mode of this script, run in its own process) ---------------------------------------

async def read_sockets(port: int, names: list[str], report: str) -> None:
    """One WebSocket per device; on SIGTERM write [(device index, t, arrival monotonic), ...] to ``report``."""
    from websockets.asyncio.client import connect

    arrivals: list[tuple[int, float, float]] = []
    clock = time.monotonic

    async def one(index: int, name: str) -> None:
        async with connect(f"ws://127.0.0.1:{port}/devices/{name}/ws", max_queue=None) as socket:
            async for message in socket:  # '{"t": 12.345, ...': the time without decoding it all (a light reader)
                arrivals.append((index, float(message[6:message.index(",", 6)]), clock()))

    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    tasks = [asyncio.create_task(one(k, name)) for k, name in enumerate(names)]
    await stop.wait()
    for task in tasks:
        task.cancel()
    with open(report, "w") as f:
        json.dump(arrivals, f)


# -- the writer ---------------------------------------------------------------------------------------

class Writer(threading.Thread):
    """Writes sample k of every device at start + k / rate (a 1 ms tick; late ticks catch up), noting when."""

    def __init__(self, devices: list[PtyDevice], rate: float, seconds: float) -> None:
        super().__init__(daemon=True)
        self.devices = devices
        self.rate = rate
        self.count = int(seconds * rate)
        encode = encoder("imutrack")
        rng = np.random.default_rng(0)
        # Pre-encoded: the writer's own cost is the write alone. Device time t_k = 1 + k / rate.
        self.lines = []
        for _ in devices:
            gyr = rng.normal(0.0, 0.3, (self.count, 3))
            self.lines.append([encode(Sample(1.0 + k / rate, Vec3(*gyr[k]), Vec3(0.0, 0.0, 9.81),
                                             Vec3(0.0, 20.0, -40.0)), None) for k in range(self.count)])
        self.written_at = np.full((len(devices), self.count), np.nan)
        self.stop = threading.Event()
        self.written = 0

    def run(self) -> None:
        start = time.monotonic() + 0.01
        clock = time.monotonic
        k = 0
        while k < self.count and not self.stop.is_set():
            due = min(self.count, int((clock() - start) * self.rate) + 1)
            if due <= k:
                time.sleep(max(0.0, start + k / self.rate - clock()))
                continue
            for d, device in enumerate(self.devices):
                lines = self.lines[d]
                device.write(b"".join(lines[k:due]))
                self.written_at[d, due - 1] = clock()
            self.written = due
            k = due


def one_run(n: int, args, workdir: str, imutrack: str = IMUTRACK) -> dict:
    ptys = [PtyDevice() for _ in range(n)]
    names = [f"d{k}" for k in range(n)]
    sources = [arg for name, device in zip(names, ptys)
               for arg in ("--source", f"{name}=serial://{device.path}?protocol=imutrack&rate={args.rate:g}")]
    env = {k: v for k, v in os.environ.items() if not k.startswith("IMUTRACK_")}
    seconds = args.warmup + args.duration + 1.0
    writer = Writer(ptys, args.rate, seconds)
    server = subprocess.Popen(pinned(SERVER_CORE, imutrack, "serve", *sources, "--port", "0",
                                     "--publish-hz", f"{args.publish_hz:g}"),
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    reader = None
    try:
        line = server.stdout.readline()
        match = re.search(r"http://127\.0\.0\.1:(\d+)", line)
        if not match:
            raise SystemExit(f"imutrack serve printed {line!r}: {server.stderr.read()}")
        port = int(match.group(1))
        url = f"http://127.0.0.1:{port}"
        report = os.path.join(workdir, f"arrivals-{n}.json")
        reader = subprocess.Popen(pinned(CLIENT_CORE, sys.executable, __file__, "--read-sockets", str(port),
                                         ",".join(names), report))
        os.sched_setaffinity(0, {int(CLIENT_CORE)})
        time.sleep(0.5)  # the sockets open
        writer.start()
        time.sleep(args.warmup)
        cpu_before, wall_before = cpu_seconds(server.pid), time.monotonic()
        k_before = writer.written
        time.sleep(args.duration)
        cpu = cpu_seconds(server.pid) - cpu_before
        wall = time.monotonic() - wall_before
        k_after = writer.written
        writer.join()
        time.sleep(0.5)  # the last samples through
        healths = [get(f"{url}/devices/{name}/health") for name in names]
    finally:
        writer.stop.set()
        if reader is not None:
            reader.send_signal(signal.SIGTERM)
            reader.wait(30)
        server.send_signal(signal.SIGINT)
        try:
            server.wait(30)
        finally:
            if server.poll() is None:
                server.kill()
        for device in ptys:
            device.close()
    with open(report) as f:
        arrivals = json.load(f)
    # Latency of each document received in the measured window: arrival - write of its last sample.
    latencies = []
    for index, t, arrived in arrivals:
        k = int(round((t - 1.0) * args.rate))
        if k_before <= k < k_after and k < writer.count:
            written = writer.written_at[index, k]
            if not np.isfinite(written):  # written in a batch: the batch's time is at its last sample
                later = writer.written_at[index, k:]
                finite = later[np.isfinite(later)]
                written = finite[0] if len(finite) else np.nan
            if np.isfinite(written):
                latencies.append(arrived - written)
    ms = np.array(latencies) * 1e3
    written = writer.written
    integrated = sum(h["samples"]["integrated"] for h in healths)
    dropped = sum(h["samples"]["dropped_total"] + (h["source"].get("drops") or 0) for h in healths)
    lost_bytes = sum(device.bytes_dropped for device in ptys)
    return {
        "devices": n,
        "cpu": cpu / wall,
        "p50_ms": float(np.percentile(ms, 50)) if len(ms) else float("nan"),
        "p99_ms": float(np.percentile(ms, 99)) if len(ms) else float("nan"),
        "documents": len(ms),
        "written": written * n,
        "integrated": integrated,
        "never_integrated": written * n - integrated,
        "dropped": dropped,
        "pty_bytes_lost": lost_bytes,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--devices", default="1,4,16,32", help="the device counts, comma-separated")
    parser.add_argument("--rate", type=float, default=1000.0, help="Hz, each device's sample rate")
    parser.add_argument("--duration", type=float, default=10.0, help="s measured per device count")
    parser.add_argument("--warmup", type=float, default=3.0, help="s before measuring")
    parser.add_argument("--publish-hz", type=float, default=250.0, help="the server's --publish-hz")
    parser.add_argument("--rounds", type=int, default=1, help="rounds (each runs every command at every count)")
    parser.add_argument("--imutrack", action="append", default=[], metavar="NAME=PATH",
                        help="an imutrack command to measure, named (repeatable; default: the installed one)")
    parser.add_argument("--read-sockets", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.read_sockets:
        port, names, report = args.read_sockets
        asyncio.run(read_sockets(int(port), names.split(","), report))
        return
    if shutil.which("taskset") is None or (os.cpu_count() or 1) < 2:
        raise SystemExit("bench/devices.py needs taskset (util-linux) and two cores")
    workdir = tempfile.mkdtemp(prefix="imutrack-devices-")
    print(f"{args.rate:g} Hz per device, publish_hz {args.publish_hz:g}, {args.duration:g} s measured per row; "
          "server on core 0, writer and WebSocket reader on core 1", flush=True)
    commands = [tuple(given.split("=", 1)) for given in args.imutrack] or [("imutrack", IMUTRACK)]
    print(f"{'round':>5} {'command':>10} {'devices':>7} {'server CPU':>10} {'p50 ms':>7} {'p99 ms':>7} "
          f"{'documents':>9} {'samples':>9} {'dropped':>7} {'lost':>5}", flush=True)
    rows: dict[tuple[str, int], list[dict]] = {}
    counts = [int(part) for part in args.devices.split(",")]
    for k in range(args.rounds):
        for n in counts:
            for label, command in commands:
                row = one_run(n, args, workdir, command)
                rows.setdefault((label, n), []).append(row)
                print(f"{k + 1:>5} {label:>10} {n:>7} {row['cpu']:>10.1%} {row['p50_ms']:>7.2f} {row['p99_ms']:>7.2f} "
                      f"{row['documents']:>9} {row['written']:>9} {row['dropped']:>7} {row['never_integrated']:>5}",
                      flush=True)
    print(f"\nranges over {args.rounds} round(s): server CPU (share of one core), p50 and p99 latency (ms), "
          "samples dropped + never integrated")
    for (label, n), measured in rows.items():
        def span(key: str, scale: float = 1.0, fmt: str = ".1f", measured: list[dict] = measured) -> str:
            values = [row[key] * scale for row in measured]
            return f"{min(values):{fmt}}-{max(values):{fmt}}" if len(values) > 1 else f"{values[0]:{fmt}}"
        lost = sum(row["dropped"] + row["never_integrated"] for row in measured)
        per_sample = statistics.median(row["cpu"] / (n * args.rate) * 1e6 for row in measured)
        print(f"{label:>10} {n:>3} devices: CPU {span('cpu', 100.0, '.0f')}%, p50 {span('p50_ms')}, "
              f"p99 {span('p99_ms')} ms, lost {lost}; {per_sample:.1f} us of server CPU per sample (median)",
              flush=True)

if __name__ == "__main__":
    main()
