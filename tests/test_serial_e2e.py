"""End to end, as a user runs it with no hardware, for every protocol:

    imutrack simulate --protocol P --pty      (the simulated IMU on a real pseudo-terminal)
    imutrack serve --source serial://PTY      (pyserial -> parser -> estimator -> HTTP)

and the served orientation is checked against the simulator's ground truth. The
simulated device turns at a constant body rate w from q0 = identity, so its true
orientations are exactly the curve exp(w tau / 2): every served estimate must lie on
that curve (absolute check, marg mode), and two estimates t2 - t1 apart must differ by
the rotation exp(w (t2 - t1) / 2) (the time base and the gyro path).
"""

import math
import re
import subprocess
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest

from imutrack.orientation import quaternion as quat
from imutrack.simulator.profiles import ConstantRate
from support import IMUTRACK, interrupt
from support.serving import get_json, imutrack_serve, wait_for_json

REPO = Path(__file__).resolve().parents[1]
RATE = ConstantRate().rate  # rad/s, the "constant" profile's body rate

#: protocol -> (encoder options for simulate, extra serial URL options for serve)
PROTOCOLS = {
    "imutrack": ([], ""),
    "witmotion": (["mag_scale=0.1"], "&mag_scale=0.1&rate=200"),
    "vectornav": ([], "&rate=200"),
    "xsens": (["mag_scale=50"], "&mag_scale=50"),
    "motioncal": ([], "&rate=200"),
    "ximu3": (["mag_scale=1"], "&mag_scale=1"),
    "text": (["columns=t,gx,gy,gz,ax,ay,az,mx,my,mz"], "&columns=t,gx,gy,gz,ax,ay,az,mx,my,mz"),
}


def launch(*args):
    return subprocess.Popen(
        [IMUTRACK, *map(str, args)], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )


def first_match(process, pattern):
    line = process.stdout.readline()
    match = re.search(pattern, line)
    assert match, f"{line!r} {process.stderr.read() if process.poll() is not None else ''}"
    return match.group(1)


@contextmanager
def simulated_device(*args):
    """``imutrack simulate --profile constant --ideal --pty ARGS`` running: yields the pty's path."""
    sim = launch("simulate", "--profile", "constant", "--ideal", "--pty", *args)
    try:
        yield first_match(sim, r"device at [\d.]+ Hz on (\S+)")
    finally:
        interrupt(sim)


def distance_to_truth_curve(q):
    """Smallest angle (rad) between q and the true orientations exp(w tau / 2), tau >= 0."""
    period = 2 * math.pi / np.linalg.norm(RATE)
    tau = np.linspace(0.0, period, 200001)
    return float(np.min(quat.angle_between(q, quat.from_rotvec(np.outer(tau, RATE)))))


def served(url):
    doc = wait_for_json(url + "/orientation", lambda doc: doc["samples"] > 0, what="an estimate")
    return doc, np.array([doc["quaternion"][c] for c in "wxyz"])


@pytest.mark.parametrize("protocol", sorted(PROTOCOLS))
def test_simulated_device_on_a_pty_is_served_correctly(protocol):
    encoder_options, url_options = PROTOCOLS[protocol]
    with (
        simulated_device("--protocol", protocol, *[f"--option={o}" for o in encoder_options]) as pty,
        imutrack_serve("--source", f"serial://{pty}?protocol={protocol}{url_options}", "--mode", "marg",
                       "--port", 0) as url,
    ):
        wait_for_json(url + "/orientation", lambda doc: doc["samples"] > 200, what="200 samples")
        first, q1 = served(url)
        wait_for_json(url + "/orientation", lambda doc: doc["t"] > first["t"] + 0.5, what="half a second more")
        second, q2 = served(url)
        _, health = get_json(url + "/health")
    assert first["mode"] == "marg" and first["source"] == "serial"
    # Absolute: each estimate is a true orientation (quantisation of the wire format allowed for).
    for q in (q1, q2):
        assert math.degrees(distance_to_truth_curve(q)) < 1.0
    # Relative: the rotation between them is the body rate over the elapsed time.
    dt = second["t"] - first["t"]
    expected = quat.from_rotvec(RATE * dt)
    assert math.degrees(quat.angle_between(quat.multiply(quat.conjugate(q1), q2), expected)) < 1.0
    source = health["source"]
    assert source["port"] == pty and source["protocol"] == protocol and source["connected"] is True
    assert source["frames_good"] > 200 and source["frames_bad"] == 0 and source["drops"] == 0
    assert health["samples"]["dropped_total"] == 0 and math.isclose(source["rate_hz"], 200.0, rel_tol=0.1)
    assert source["time"]["gap"] <= 2 and source["time"]["jump"] == 0 and source["time"]["backward"] == 0


def test_auto_detects_the_protocol():
    with simulated_device("--protocol", "vectornav") as pty, imutrack_serve("--source", f"serial://{pty}",
                                                                            "--port", 0) as url:
        served(url)
        health = wait_for_json(url + "/health", lambda h: h["source"]["protocol"] == "vectornav", what="detection")
    assert health["mode"] == "marg"


def test_unplug_and_replug(tmp_path):
    """Closing the pty is a USB unplug: the source reports it, retries, and resumes on the new device."""
    link = tmp_path / "usb-imutrack-sim-if00"
    sim = launch("simulate", "--profile", "constant", "--ideal", "--pty", "--link", link)
    try:
        first_match(sim, r"on (\S+)")
        with imutrack_serve("--source", f"serial://{link}?protocol=imutrack", "--port", 0) as url:
            before, _ = served(url)
            interrupt(sim)  # unplug
            unplugged = wait_for_json(url + "/health", lambda h: not h["source"]["connected"], what="disconnected")
            assert unplugged["live"] is False and unplugged["source"]["last_error"]
            wait_for_json(url + "/health", lambda h: h["source"]["reconnect_attempts"] >= 2,
                          what="reconnect attempts")
            sim = launch("simulate", "--profile", "constant", "--ideal", "--pty", "--link", link)  # replug
            first_match(sim, r"on (\S+)")
            replugged = wait_for_json(url + "/health", lambda h: h["live"] and h["source"]["reconnects"] >= 1,
                                      what="live again")
            after = wait_for_json(url + "/orientation", lambda doc: doc["samples"] > before["samples"] + 50,
                                  what="new samples")
    finally:
        interrupt(sim)
    assert replugged["source"]["connected"] is True
    assert after["t"] > before["t"]  # the outage was not integrated as a negative or huge step
    assert all(math.isfinite(after["quaternion"][c]) for c in "wxyz")


def test_record_raw_capture_replays_through_the_parser(tmp_path):
    log, raw = tmp_path / "rec.csv", tmp_path / "rec.bin"
    with simulated_device("--protocol", "imutrack") as pty:
        status = subprocess.run(
            [IMUTRACK, "record", "--source", f"serial://{pty}?protocol=imutrack", "--duration", "1.5", "-o", str(log),
             "--raw", str(raw)],
            cwd=REPO, capture_output=True, text=True, timeout=60,
        )
    assert status.returncode == 0, status.stderr
    from imutrack.drivers.logs import open_log

    logged, captured = open_log(log), open_log(raw, protocol="imutrack")
    assert len(captured) >= len(logged) > 100
    # The raw bytes decode to the very samples that were logged (same device times and values).
    k = np.searchsorted(captured.batch.t, logged.batch.t[0])
    n = len(logged)
    assert np.array_equal(captured.batch.t[k : k + n], logged.batch.t)
    assert np.array_equal(captured.batch.gyr[k : k + n], logged.batch.gyr)
