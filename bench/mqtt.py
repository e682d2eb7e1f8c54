"""MQTT fleets through a real mosquitto: throughput, latency against the broker's own, and partitions.

    python bench/mqtt.py [--devices 32] [--rate 200] [--duration 10] [--fleet 64] [--fleet-rate 50]

Everything runs on this machine: a mosquitto started for the run (its own config, a free
loopback port), the simulated devices (imutrack.simulator.mqtt in this process: one $IMU
line per sample per message), the installed ``imutrack serve`` as subprocesses, and a
measuring subscriber in a process of its own (paho).

1. One instance, ``--devices`` x ``--rate`` Hz (issue 13: 32 x 200, no drops). The subscriber
   takes, side by side in the same run, (a) the raw device messages of the first four devices,
   lab/imuK/imu: the broker's bare publish -> subscribe latency under this very load, and
   (b) every document imutrack publishes, imutrack/imuK/orientation: the latency from the
   device's publish of a sample to the receipt of the estimate that includes it (matched by
   device and sample time). Both are differences of one clock (CLOCK_MONOTONIC, the same in
   every process). Added latency = (b) - (a), p50 and p99; target p50 <= 2 ms. Path (b) crosses
   the broker twice, so it includes a second bare hop. Drops: every sample published must be
   integrated by its device (GET /devices/NAME/health after the devices stop), nothing dropped
   on the way; also the CPU the serve process used.
2. Two instances, ``partition=0/2`` and ``1/2``, on a ``--fleet`` device fleet at
   ``--fleet-rate`` Hz: each device is estimated by exactly one instance, the split is within
   20% of even; then instance 0 is killed (SIGKILL) and instance 1's devices must go on
   untouched (each still integrating every sample, none dropped, no device of 0 taken over),
   while instance 0's last will marks it dead on the bus.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
import urllib.request
from pathlib import Path

from imutrack.simulator.mqtt import MqttDevices

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from support.mqtt import MISSING, Mosquitto  # noqa: E402  (the test suite's broker, reused)

IMUTRACK = shutil.which("imutrack") or os.path.join(os.path.dirname(sys.executable), "imutrack")


def get(url: str):
    with urllib.request.urlopen(url, timeout=10) as response:
        return json.loads(response.read())


def key(t: float) -> int:
    """A sample's identity within its device: its time in us, as the $IMU line carries it."""
    return round(t * 1e6) % 2**32


# -- the measuring subscriber (a process of its own) --------------------------------------------------

def subscriber(port: int, topics: list[str], ready, stop, out: str) -> None:
    """Subscribe to ``topics``; record (topic, sample key, receipt time) of each message until ``stop``."""
    import paho.mqtt.client as mqtt

    records: list[tuple[str, int, float]] = []
    wills: list[dict] = []

    def on_message(client, userdata, message):
        now = time.monotonic()
        topic = message.topic
        payload = message.payload
        if topic.endswith("/status"):
            wills.append(json.loads(payload))
        elif topic.endswith("/orientation"):
            records.append((topic, key(json.loads(payload)["t"]), now))
        else:
            records.append((topic, int(payload[5:payload.index(b",", 5)]), now))

    def on_connect(client, userdata, flags, reason_code, properties):
        client.subscribe([(t, 0) for t in topics])

    client = mqtt.Client(mqtt.CallbackAPIVersion.VERSION2, client_id=f"bench-sub-{os.getpid()}")
    client.on_message = on_message
    client.on_connect = on_connect
    client.connect("127.0.0.1", port)
    client.loop_start()
    ready.set()
    stop.wait()
    client.loop_stop()
    Path(out).write_text(json.dumps({"records": records, "statuses": wills}))


class Subscriber:
    def __init__(self, port: int, topics: list[str], directory: str) -> None:
        context = multiprocessing.get_context("spawn")
        self.ready, self.stop = context.Event(), context.Event()
        self.out = os.path.join(directory, f"sub-{len(os.listdir(directory))}.json")
        self.process = context.Process(target=subscriber, args=(port, topics, self.ready, self.stop, self.out))
        self.process.start()
        self.ready.wait(30)

    def results(self) -> dict:
        self.stop.set()
        self.process.join(30)
        return json.loads(Path(self.out).read_text())


# -- serve and the devices ------------------------------------------------------------------------

#: More arguments of every ``imutrack serve`` (--serve-arg).
SERVE_ARGS: list[str] = []


def serve(broker: Mosquitto, source_options: str = "", client_id: str = "bench") -> tuple[subprocess.Popen, str]:
    process = subprocess.Popen(
        [IMUTRACK, "serve", "--source", f"mqtt://{broker.address}/lab/+/imu?client_id={client_id}{source_options}",
         "--publish", f"mqtt://{broker.address}/imutrack", "--port", "0", *SERVE_ARGS],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line = process.stdout.readline()
    match = re.search(r"http://127\.0\.0\.1:\d+", line)
    if not match:
        raise SystemExit(f"imutrack serve printed {line!r}: {process.stderr.read()}")
    return process, match.group(0)


def stop(process: subprocess.Popen) -> None:
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(30)
        except subprocess.TimeoutExpired:
            process.kill()


def cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def run_devices(broker: Mosquitto, count: int, rate: float, duration: float, published: dict | None = None,
                stop_event: threading.Event | None = None) -> tuple[MqttDevices, threading.Thread, threading.Event]:
    """Start ``count`` simulated devices publishing for ``duration`` s in a thread; ``published``:
    {(device, key): publish time} is filled in (None: not recorded)."""
    devices = MqttDevices(f"mqtt://{broker.address}/lab/+/imu?client_id=bench-devices", devices=count,
                          profile="random", rate_hz=rate)
    done = stop_event or threading.Event()
    record = None
    if published is not None:
        def record(device, sample, q_true, at):
            published[(device, key(sample.t))] = at
    thread = threading.Thread(target=devices.run, args=(done, record), daemon=True)
    thread.start()
    threading.Timer(duration, done.set).start()
    return devices, thread, done


def percentile(values: list[float], q: float) -> float:
    ordered = sorted(values)
    return ordered[min(len(ordered) - 1, int(q * len(ordered)))]


def device_names(url: str) -> list[str]:
    """The names GET /devices lists."""
    return sorted(device["name"] for device in get(url + "/devices")["devices"])


def device_health(url: str, name: str) -> dict:
    return get(f"{url}/devices/{name}/health")


def wait_until(condition, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.1)
    return None


# -- 1: one instance ---------------------------------------------------------------------------------

def one_instance(broker: Mosquitto, devices: int, rate: float, duration: float, directory: str) -> dict:
    names = [f"imu{k + 1}" for k in range(devices)]
    raw = [f"lab/{name}/imu" for name in names[:4]]
    process, url = serve(broker)
    try:
        sub = Subscriber(broker.port, [*raw, "imutrack/+/orientation"], directory)
        published: dict = {}
        warm = 2.0
        sim, thread, _ = run_devices(broker, devices, rate, duration + warm, published)
        wait_until(lambda: len(device_names(url)) == devices, 30)
        time.sleep(warm)
        cpu0, wall0 = cpu_seconds(process.pid), time.monotonic()
        thread.join(duration + 60)
        cpu = (cpu_seconds(process.pid) - cpu0) / (time.monotonic() - wall0)
        per_device = sim.published // devices

        def drained():
            healths = [device_health(url, name) for name in names]
            return healths if all(h["samples"]["integrated"] >= per_device for h in healths) else None

        healths = wait_until(drained, 30) or [device_health(url, name) for name in names]
        time.sleep(0.5)
        results = sub.results()
    finally:
        stop(process)

    index = {name: k for k, name in enumerate(names)}
    bare, path = [], []
    for topic, sample, at in results["records"]:
        device = index[topic.split("/")[1]]
        sent = published.get((device, sample))
        if sent is None or sent < wall0:  # the warm-up is not measured
            continue
        (path if topic.startswith("imutrack/") else bare).append((at - sent) * 1e3)
    integrated = sum(h["samples"]["integrated"] for h in healths)
    dropped = sum(h["samples"]["dropped_total"] + h["source"]["drops"] + h["source"]["early_dropped"]
                  for h in healths)
    return {
        "devices": devices, "rate_hz": rate, "duration_s": duration,
        "published": sim.published, "publish_refused": sim.dropped, "integrated": integrated, "dropped": dropped,
        "malformed": sum(h["source"]["malformed"] for h in healths),
        "missing": sim.published - integrated,
        "serve_cpu_cores": round(cpu, 3),
        "bare_ms": {"n": len(bare), "p50": round(percentile(bare, 0.5), 3), "p99": round(percentile(bare, 0.99), 3)},
        "path_ms": {"n": len(path), "p50": round(percentile(path, 0.5), 3), "p99": round(percentile(path, 0.99), 3)},
        "added_ms": {"p50": round(percentile(path, 0.5) - percentile(bare, 0.5), 3),
                     "p99": round(percentile(path, 0.99) - percentile(bare, 0.99), 3)},
    }


# -- 2: two instances, partitions ----------------------------------------------------------------------

def partitions(broker: Mosquitto, fleet: int, rate: float, duration: float, directory: str) -> dict:
    names = [f"imu{k + 1}" for k in range(fleet)]
    first, url0 = serve(broker, "&partition=0/2", "bench-part-0")
    second, url1 = serve(broker, "&partition=1/2", "bench-part-1")
    sub = Subscriber(broker.port, ["imutrack/+/status"], directory)
    stop_devices = threading.Event()
    sim, thread, _ = run_devices(broker, fleet, rate, 10 * duration + 60, None, stop_devices)
    try:
        wait_until(lambda: len(device_names(url0)) + len(device_names(url1)) >= fleet, 60)
        time.sleep(duration)
        taken = [device_names(url) for url in (url0, url1)]
        before = {name: device_health(url1, name) for name in taken[1]}
        sent_before = sim.published
        first.send_signal(signal.SIGKILL)
        first.wait()
        killed_at = time.monotonic()
        time.sleep(duration)
        sent_after = sim.published
        after = {name: device_health(url1, name) for name in taken[1]}
        elapsed = time.monotonic() - killed_at
        still = device_names(url1)
    finally:
        stop_devices.set()
        thread.join(30)
        stop(second)
        if first.poll() is None:
            first.kill()
    statuses = sub.results()["statuses"]
    grown = [after[n]["samples"]["integrated"] - before[n]["samples"]["integrated"] for n in taken[1]]
    drops = sum(after[n]["samples"]["dropped_total"] + after[n]["source"]["drops"] for n in taken[1])
    return {
        "fleet": fleet, "rate_hz": rate,
        "instance_0": len(taken[0]), "instance_1": len(taken[1]),
        "overlap": len(set(taken[0]) & set(taken[1])),
        "missing": sorted(set(names) - set(taken[0]) - set(taken[1])),
        "split_vs_even": round(max(len(taken[0]), len(taken[1])) / (fleet / 2), 3),
        "after_kill": {
            "devices_kept": still == taken[1],
            "samples_per_device_min": min(grown), "samples_per_device_max": max(grown),
            "published_per_device": round((sent_after - sent_before) / fleet),
            "nominal_per_device": round(rate * elapsed),
            "dropped": drops,
            "instance_0_dead": any(s.get("kind") == "instance" and s.get("instance") == "bench-part-0"
                                   and s.get("state") == "dead" for s in statuses),
        },
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--devices", type=int, default=32)
    parser.add_argument("--rate", type=float, default=200.0)
    parser.add_argument("--duration", type=float, default=10.0)
    parser.add_argument("--fleet", type=int, default=64)
    parser.add_argument("--fleet-rate", type=float, default=50.0)
    parser.add_argument("--skip-partitions", action="store_true")
    parser.add_argument("--serve-arg", action="append", default=[],
                        help="one more argument of imutrack serve, e.g. --serve-arg=--publish-hz=50 (repeatable)")
    args = parser.parse_args()
    SERVE_ARGS.extend(args.serve_arg)
    if MISSING:
        raise SystemExit(MISSING)
    with tempfile.TemporaryDirectory() as directory, Mosquitto(Path(directory)) as broker:
        report = {"one_instance": one_instance(broker, args.devices, args.rate, args.duration, directory)}
        print(json.dumps(report["one_instance"], indent=2), flush=True)
        if not args.skip_partitions:
            report["partitions"] = partitions(broker, args.fleet, args.fleet_rate, args.duration, directory)
            print(json.dumps(report["partitions"], indent=2), flush=True)
    one = report["one_instance"]
    print(f"\none instance, {one['devices']} x {one['rate_hz']:g} Hz: {one['published']} samples, "
          f"{one['missing']} missing, {one['dropped']} dropped; latency p50 {one['path_ms']['p50']} ms against the "
          f"broker's bare {one['bare_ms']['p50']} ms: added {one['added_ms']['p50']} ms (p99 added "
          f"{one['added_ms']['p99']} ms); serve used {one['serve_cpu_cores']} cores")
    if "partitions" in report:
        part = report["partitions"]
        print(f"partitions of {part['fleet']}: {part['instance_0']} + {part['instance_1']}, overlap "
              f"{part['overlap']}, split {part['split_vs_even']} of even; after killing 0: {part['after_kill']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
