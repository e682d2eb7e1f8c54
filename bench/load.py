"""GET /orientation under load: imutrack serving a live source and open streams, against a bare app.

    python bench/load.py [--rounds 3] [--duration 10] [--connections 16] [--streams 100] [--devices 4] [--rate 1000]
                         [--imutrack NAME=PATH ...]

Two servers are measured side by side, in alternating rounds of one run:

* imutrack: the installed ``imutrack serve`` (every middleware, the bounded protocol), ``--devices``
  simulated IMUs ``d0=sim:random?rate=RATE`` ... ingesting (four devices at 1 kHz: issue 11's load),
  and ``--streams`` open ``/stream`` connections read by a holder process;
* bare: a FastAPI app with the one route ``GET /orientation`` returning the very bytes imutrack
  served (fetched from it), on uvicorn's defaults (httptools): the ceiling of the framework.

Fairness on two cores: each server runs pinned to core 0 (taskset), alone (the other is not
running); the load generator, wrk (Debian's ``wrk``: one thread, ``--connections`` keep-alive
connections), and the stream holder are pinned to core 1. wrk's own CPU use is reported, to
show it is not the limit. Each round starts fresh servers and warms them up for 2 s.

Per round: requests/s and p99 latency (wrk --latency) of both, and requests per CPU-second of
the server process (all its threads: imutrack's ingest included), which other work on a shared
machine disturbs less than requests/s; for imutrack also the samples received and dropped
(GET /health) and the stream events read. The summary gives the median ratios imutrack/bare.
Target (issue 11): >= 0.9 of the bare app's requests/s at p99 <= 10 ms, no sample dropped.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import re
import resource
import shutil
import signal
import statistics
import subprocess
import sys
import time
import urllib.request

IMUTRACK = shutil.which("imutrack") or os.path.join(os.path.dirname(sys.executable), "imutrack")
SERVER_CORE, CLIENT_CORE = "0", "1"


def pinned(core: str, *command: str) -> list[str]:
    return ["taskset", "-c", core, *command]


def get(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=10) as response:
        return response.read()


# -- the bare app (a mode of this script, run in its own process) -------------------------------------

def serve_bare(path: str, port_file: str) -> None:
    import socket

    import uvicorn
    from fastapi import FastAPI
    from fastapi.responses import Response

    with open(path, "rb") as f:
        document = f.read()
    app = FastAPI()

    @app.get("/orientation")
    async def orientation() -> Response:
        return Response(document, media_type="application/json")

    sock = socket.create_server(("127.0.0.1", 0))
    with open(port_file, "w") as f:
        f.write(str(sock.getsockname()[1]))
    uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False)).run(sockets=[sock])


# -- the stream holder (a mode of this script) -------------------------------------------------------

async def hold_streams(host: str, port: int, count: int, report: str) -> None:
    """Open ``count`` /stream connections and read them until SIGTERM; write the event count to ``report``."""
    events = [0]
    ended = [0]

    async def one() -> None:
        reader, writer = await asyncio.open_connection(host, port)
        writer.write(f"GET /stream HTTP/1.1\r\nHost: {host}:{port}\r\n\r\n".encode())
        await writer.drain()
        while line := await reader.readline():  # chunked: "data: " lines between chunk sizes
            if line.startswith(b"data: "):
                events[0] += 1
        ended[0] += 1

    stop = asyncio.Event()
    asyncio.get_running_loop().add_signal_handler(signal.SIGTERM, stop.set)
    tasks = [asyncio.create_task(one()) for _ in range(count)]
    await stop.wait()
    with open(report, "w") as f:
        json.dump({"events": events[0], "ended": ended[0]}, f)
    for task in tasks:
        task.cancel()


# -- the run -----------------------------------------------------------------------------------------

def cpu_seconds(pid: int) -> float:
    """CPU time (user + system, every thread) the process ``pid`` has used so far, s."""
    with open(f"/proc/{pid}/stat") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def wrk(url: str, connections: int, duration: float, server_pid: int) -> dict:
    """Requests/s, p99 (ms), wrk's CPU share of its core, and requests per CPU-second of the
    server (which a machine shared with other work changes less than requests/s), from one wrk run."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    server_before = cpu_seconds(server_pid)
    started = time.monotonic()
    out = subprocess.run(pinned(CLIENT_CORE, "wrk", "-t1", f"-c{connections}", f"-d{duration:g}s", "--latency",
                                url + "/orientation"), capture_output=True, text=True, check=True).stdout
    wall = time.monotonic() - started
    server_cpu = cpu_seconds(server_pid) - server_before
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    rate = float(re.search(r"Requests/sec:\s+([\d.]+)", out).group(1))
    value, unit = re.search(r"99%\s+([\d.]+)(us|ms|s)\b", out).groups()
    p99 = float(value) * {"us": 1e-3, "ms": 1.0, "s": 1e3}[unit]
    errors = re.search(r"Non-2xx or 3xx responses: (\d+)", out)
    socket_errors = re.search(r"Socket errors: .*", out)
    requests = int(re.search(r"(\d+) requests in", out).group(1))
    return {"rps": rate, "p99_ms": p99, "wrk_cpu": cpu / wall, "non_2xx": int(errors.group(1)) if errors else 0,
            "per_cpu_s": requests / server_cpu if server_cpu > 0 else float("nan"), "server_cpu": server_cpu / wall,
            "socket_errors": socket_errors.group(0) if socket_errors else ""}


def start_imutrack(devices: int, rate: float, streams: int, imutrack: str = IMUTRACK) -> tuple[subprocess.Popen, str]:
    env = {k: v for k, v in os.environ.items() if not k.startswith("IMUTRACK_")}
    env["IMUTRACK_MAX_STREAMS"] = str(max(128, streams + 8))
    sources = [arg for k in range(devices) for arg in ("--source", f"d{k}=sim:random?rate={rate:g}&seed={k}")]
    process = subprocess.Popen(pinned(SERVER_CORE, imutrack, "serve", *sources, "--port", "0"),
                               stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env)
    line = process.stdout.readline()
    match = re.search(r"http://127\.0\.0\.1:\d+", line)
    if not match:
        raise SystemExit(f"imutrack serve printed {line!r}: {process.stderr.read()}")
    url = match.group(0)
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        try:
            get(url + "/orientation")
            return process, url
        except OSError:
            time.sleep(0.1)
    raise SystemExit("imutrack never answered /orientation")


def start_bare(document: bytes, workdir: str) -> tuple[subprocess.Popen, str]:
    path, port_file = os.path.join(workdir, "orientation.json"), os.path.join(workdir, "port")
    with open(path, "wb") as f:
        f.write(document)
    if os.path.exists(port_file):
        os.unlink(port_file)
    process = subprocess.Popen(pinned(SERVER_CORE, sys.executable, __file__, "--bare-server", path, port_file))
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline:
        port = ""
        if os.path.exists(port_file):
            with open(port_file) as f:
                port = f.read()
        if port:
            url = f"http://127.0.0.1:{port}"
            try:
                assert get(url + "/orientation") == document
                return process, url
            except OSError:
                pass
        time.sleep(0.05)
    raise SystemExit("the bare app never answered")


def stop(process: subprocess.Popen, sig: int = signal.SIGINT) -> int:
    process.send_signal(sig)
    try:
        return process.wait(30)
    finally:
        if process.poll() is None:
            process.kill()


def round_imutrack(args, workdir: str, imutrack: str = IMUTRACK) -> tuple[dict, bytes]:
    server, url = start_imutrack(args.devices, args.rate, args.streams, imutrack)
    names = [f"d{k}" for k in range(args.devices)]
    report = os.path.join(workdir, "streams.json")
    port = url.rsplit(":", 1)[1]
    holder = subprocess.Popen(pinned(CLIENT_CORE, sys.executable, __file__, "--hold-streams", port,
                                     str(args.streams), report))
    try:
        time.sleep(2.0)  # warm up: streams open, the estimator at its rate
        before = [json.loads(get(f"{url}/devices/{name}/health")) for name in names]
        result = wrk(url, args.connections, args.duration, server.pid)
        health = [json.loads(get(f"{url}/devices/{name}/health")) for name in names]
        document = get(url + "/orientation")
    finally:
        stop(holder, signal.SIGTERM)
        status = stop(server)
    with open(report) as f:
        streamed = json.load(f)
    received = sum(h["samples"]["received"] - b["samples"]["received"] for h, b in zip(health, before))
    result.update({
        "exit": status,
        "samples_received": received,
        "ingest_hz": received / args.duration,
        "dropped": sum(h["samples"]["dropped_total"] + (h["source"].get("drops") or 0) for h in health),
        "stream_events": streamed["events"],
        "streams_ended": streamed["ended"],
    })
    return result, document


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--duration", type=float, default=10.0, help="s of load per measurement")
    parser.add_argument("--connections", type=int, default=16, help="wrk's keep-alive connections")
    parser.add_argument("--streams", type=int, default=100, help="open /stream connections on imutrack")
    parser.add_argument("--devices", type=int, default=4, help="simulated devices imutrack tracks")
    parser.add_argument("--rate", type=float, default=1000.0, help="Hz, each simulated device's sample rate")
    parser.add_argument("--imutrack", action="append", default=[], metavar="NAME=PATH",
                        help="an imutrack command to measure, named (repeatable; each is measured in every round "
                        "against the same bare run; default: the installed one)")
    parser.add_argument("--bare-server", nargs=2, help=argparse.SUPPRESS)
    parser.add_argument("--hold-streams", nargs=3, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.bare_server:
        serve_bare(*args.bare_server)
        return
    if args.hold_streams:
        port, count, report = args.hold_streams
        asyncio.run(hold_streams("127.0.0.1", int(port), int(count), report))
        return
    for tool in ("wrk", "taskset"):
        if shutil.which(tool) is None:
            package = "wrk" if tool == "wrk" else "util-linux"
            raise SystemExit(f"bench/load.py needs {tool} (Debian: apt-get install {package})")
    if (os.cpu_count() or 1) < 2:
        raise SystemExit("bench/load.py needs two cores (server on core 0, load on core 1)")
    import tempfile

    workdir = tempfile.mkdtemp(prefix="imutrack-load-")
    print(f"GET /orientation, {args.connections} connections, {args.duration:g} s per measurement, "
          f"{args.rounds} rounds; imutrack with {args.devices} sim devices at {args.rate:g} Hz and "
          f"{args.streams} streams",
          flush=True)
    print(f"{'round':>5} {'server':>8} {'req/s':>9} {'p99 ms':>7} {'req/cpu-s':>9} {'srv cpu':>7} {'wrk cpu':>7}"
          "  extra", flush=True)
    commands = [tuple(given.split("=", 1)) for given in args.imutrack] or [("imutrack", IMUTRACK)]
    ratios: dict[str, list[float]] = {label: [] for label, _ in commands}
    cpu_ratios: dict[str, list[float]] = {label: [] for label, _ in commands}
    rows: dict[str, list[dict]] = {label: [] for label, _ in commands}
    for k in range(args.rounds):
        measured = []
        for label, command in commands:
            mine, document = round_imutrack(args, workdir, command)
            measured.append((label, mine))
        bare_server, bare_url = start_bare(document, workdir)
        try:
            time.sleep(2.0)
            bare = wrk(bare_url, args.connections, args.duration, bare_server.pid)
        finally:
            stop(bare_server, signal.SIGTERM)
        for label, mine in measured:
            ratios[label].append(mine["rps"] / bare["rps"])
            cpu_ratios[label].append(mine["per_cpu_s"] / bare["per_cpu_s"])
            rows[label].append(mine)
            print(f"{k + 1:>5} {label[:8]:>8} {mine['rps']:>9.0f} {mine['p99_ms']:>7.2f} {mine['per_cpu_s']:>9.0f} "
                  f"{mine['server_cpu']:>7.0%} {mine['wrk_cpu']:>7.0%}  "
                  f"ratio {ratios[label][-1]:.3f}, per CPU-s {cpu_ratios[label][-1]:.3f}; "
                  f"ingest {mine['ingest_hz']:.0f} Hz, dropped {mine['dropped']}, stream events "
                  f"{mine['stream_events']}, streams ended {mine['streams_ended']}, non-2xx {mine['non_2xx']}, "
                  f"exit {mine['exit']} {mine['socket_errors']}", flush=True)
        print(f"{k + 1:>5} {'bare':>8} {bare['rps']:>9.0f} {bare['p99_ms']:>7.2f} {bare['per_cpu_s']:>9.0f} "
              f"{bare['server_cpu']:>7.0%} {bare['wrk_cpu']:>7.0%}  {bare['socket_errors']}", flush=True)
    for label, _ in commands:
        p99s = [mine["p99_ms"] for mine in rows[label]]
        dropped = sum(mine["dropped"] for mine in rows[label])
        print(f"{label}: ratio imutrack/bare requests/s: median {statistics.median(ratios[label]):.3f} "
              f"(rounds {', '.join(f'{r:.3f}' for r in ratios[label])}); per server CPU-second: median "
              f"{statistics.median(cpu_ratios[label]):.3f} "
              f"(rounds {', '.join(f'{r:.3f}' for r in cpu_ratios[label])}); "
              f"imutrack p99: median {statistics.median(p99s):.2f} ms, at most {max(p99s):.2f} ms; "
              f"samples dropped {dropped}")

if __name__ == "__main__":
    main()
