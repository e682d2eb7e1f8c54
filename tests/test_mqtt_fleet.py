"""A fleet on a real mosquitto: a wildcard filter's devices become named devices of ``imutrack serve``.

    imutrack simulate --mqtt mqtt://BROKER/lab/+/imu --devices N     (imu1 .. imuN on the bus)
    imutrack serve --source mqtt://BROKER/lab/+/imu --publish mqtt://BROKER/imutrack
    mosquitto_sub -t 'imutrack/#'

Every simulated device turns at the same constant body rate from the identity (profile
``constant``), so each device's estimate must agree with exp(w t / 2) at its own t. Also:
the bound on devices, partitions across two instances (each device in exactly one, as the
documented CRC-32 says), a broker restart under a fleet, and Devices.add on its own.
"""

import math
import zlib

import numpy as np
import pytest

from imutrack.orientation import quaternion as quat
from imutrack.simulator.profiles import ConstantRate
from support import IMUTRACK, TIMEOUT, wait_for
from support.mqtt import Subscriber, publish
from support.serving import get_json, imutrack_serve, wait_for_json

pytest.importorskip("paho.mqtt.client", reason="paho-mqtt (imutrack[mqtt]) is not installed")

TRUTH = ConstantRate()


def truth_error_deg(document) -> float:
    q = np.array([document["quaternion"][c] for c in "wxyz"])
    return math.degrees(float(quat.angle_between(q, TRUTH.orientation(np.array([document["t"]]))[0])))


class Fleet:
    """``imutrack simulate --mqtt .../lab/+/imu --devices N`` (constant rate, ideal sensors), stopped at the end."""

    def __init__(self, broker, devices: int, rate: int = 100) -> None:
        import signal
        import subprocess

        self._signal = signal
        self.process = subprocess.Popen(
            [IMUTRACK, "simulate", "--mqtt", f"mqtt://{broker.address}/lab/+/imu", "--devices", str(devices),
             "--profile", "constant", "--ideal", "--rate", str(rate)],
            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.process.stdout.readline()
        assert "publishing imuline on" in line, line

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.process.send_signal(self._signal.SIGINT)
        try:
            self.process.wait(TIMEOUT)
        except Exception:
            self.process.kill()
            self.process.wait()


def names_of(url: str) -> list[str]:
    _, listed = get_json(url + "/devices")
    return sorted(device["name"] for device in listed["devices"])


def test_a_wildcard_fleet_becomes_named_devices_served_and_published(mosquitto):
    names = ["imu1", "imu2", "imu3"]
    with Subscriber(mosquitto, "imutrack/#") as bus, Fleet(mosquitto, 3):
        with imutrack_serve("--source", f"mqtt://{mosquitto.address}/lab/+/imu?rate=100", "--publish",
                            f"mqtt://{mosquitto.address}/imutrack?hz=10&client_id=fleet-e2e", "--mode", "marg",
                            "--port", 0) as url:
            wait_for(lambda: names_of(url) == names, "the three devices in /devices")
            served = {name: wait_for_json(f"{url}/devices/{name}/orientation", lambda d: d["samples"] > 300,
                                          what=f"{name} estimated") for name in names}
            published = {name: bus.wait(f"imutrack/{name}/orientation", lambda d: d["samples"] > 300,
                                        f"{name}'s estimates published") for name in names}
            for name in names:
                bus.wait(f"imutrack/{name}/status", lambda d: d["state"] == "live", f"{name} live")
            publish(mosquitto, "lab/imu2/imu", b"{not json")  # a malformed payload: counted, never stops imu2
            publish(mosquitto, "lab/imu2/imu", b"\x00\x01binary")  # an unknown one
            health = wait_for_json(url + "/health", lambda h: h["fleets"][0]["malformed"] == 1
                                   and h["fleets"][0]["unknown"] == 1, what="the bad payloads counted")
            _, imu2 = get_json(f"{url}/devices/imu2/health")
            later = wait_for_json(f"{url}/devices/imu2/orientation",
                                  lambda d: d["samples"] > served["imu2"]["samples"] + 100, what="imu2 goes on")
            _, listed = get_json(url + "/devices")
        instance = bus.wait("imutrack/_fleet-e2e/status", lambda d: d["state"] == "offline", "the instance offline")
    # Each device is estimated on its own and agrees with the truth, over HTTP and on the bus.
    for name in names:
        assert served[name]["device"] == name and truth_error_deg(served[name]) < 1.0
        assert truth_error_deg(published[name]) < 1.0
    assert truth_error_deg(later) < 1.0
    assert {d["name"]: d["source"]["name"] for d in listed["devices"]} == {
        name: f"mqtt://{mosquitto.address}/lab/{name}/imu" for name in names}
    assert listed["default"] in names
    fleet = health["fleets"][0]
    assert fleet["url"] == f"mqtt://{mosquitto.address}/lab/+/imu" and sorted(fleet["devices"]) == names
    assert fleet["broker"]["state"] == "connected" and fleet["broker"]["messages_in"] >= fleet["messages"] > 900
    assert fleet["broker"]["messages_out"] >= health["publish"]["documents"] > 0
    assert imu2["source"]["malformed"] == 1 and imu2["source"]["unknown"] == 1
    assert sorted(instance["devices"]) == names


def test_a_fleet_takes_at_most_max_devices_and_counts_the_rest(mosquitto):
    with Fleet(mosquitto, 4), imutrack_serve("--source", f"mqtt://{mosquitto.address}/lab/+/imu?max_devices=2",
                                             "--port", 0) as url:
        health = wait_for_json(url + "/health", lambda h: h["fleets"][0]["too_many_devices"] > 100,
                               what="the devices beyond two refused")
        assert len(names_of(url)) == 2 and sorted(health["fleets"][0]["devices"]) == names_of(url)


def test_before_the_first_device_the_default_routes_say_so(mosquitto):
    with imutrack_serve("--source", f"mqtt://{mosquitto.address}/lab/+/imu", "--port", 0) as url:
        status, body = get_json(url + "/health")
        assert status == 503 and body["error"] == "no_device"
        assert body["detail"]["fleets"][0]["broker"]["state"] in ("connected", "connecting")
        status, body = get_json(url + "/orientation")
        assert status == 503 and body["error"] == "no_device"
        _, listed = get_json(url + "/devices")
        assert listed == {"default": None, "devices": []}
        wait_for(lambda: get_json(url + "/health")[1]["detail"]["fleets"][0]["broker"]["state"] == "connected",
                 "the broker connected")
        publish(mosquitto, "lab/bad name!/imu", SAMPLE)  # no device name: refused, counted, no device
        wait_for(lambda: get_json(url + "/health")[1]["detail"]["fleets"][0]["refused_devices"] == 1,
                 "the bad name refused")
        publish(mosquitto, "lab/knee/imu", SAMPLE)
        wait_for(lambda: names_of(url) == ["knee"], "the device of the first message")
        health = wait_for_json(url + "/health", lambda h: h["samples"]["integrated"] == 1, what="its sample")
    assert health["device"] == "knee" and health["fleets"][0]["devices"] == ["knee"]


SAMPLE = '{"t": 1.0, "gyr": [0.01, 0.02, 0.03], "acc": [0.0, 0.0, 9.81]}'


def test_two_partitions_take_each_device_exactly_once_by_the_documented_hash(mosquitto):
    names = [f"imu{k + 1}" for k in range(8)]
    expected = [sorted(n for n in names if zlib.crc32(n.encode()) % 2 == k) for k in (0, 1)]
    assert all(expected)  # both partitions have devices (else the test proves less)
    source = f"mqtt://{mosquitto.address}/lab/+/imu"
    with Fleet(mosquitto, 8, rate=50), \
            imutrack_serve("--source", source + "?partition=0/2&client_id=part-0", "--port", 0) as url0, \
            imutrack_serve("--source", source + "?partition=1/2&client_id=part-1", "--port", 0) as url1:
        wait_for(lambda: [names_of(url0), names_of(url1)] == expected, "each partition's devices")
        _, health0 = get_json(url0 + "/health")
        _, health1 = get_json(url1 + "/health")
        for url, taken in ((url0, expected[0]), (url1, expected[1])):
            for name in taken:
                wait_for_json(f"{url}/devices/{name}/orientation", lambda d: d["samples"] > 50, what=name)
    assert health0["fleets"][0]["partition"] == "0/2" and health1["fleets"][0]["partition"] == "1/2"
    assert health0["fleets"][0]["outside_partition"] >= 1 and health1["fleets"][0]["outside_partition"] >= 1


def test_a_fleet_rides_out_a_broker_restart(mosquitto):
    with Fleet(mosquitto, 2), imutrack_serve("--source", f"mqtt://{mosquitto.address}/lab/+/imu",
                                                      "--port", 0) as url:
        wait_for(lambda: names_of(url) == ["imu1", "imu2"], "both devices")
        before = {n: wait_for_json(f"{url}/devices/{n}/orientation", lambda d: d["samples"] > 50, what=n)
                  for n in ("imu1", "imu2")}
        mosquitto.stop()
        wait_for_json(url + "/health", lambda h: h["fleets"][0]["broker"]["state"] == "connecting",
                      what="the broker seen down")
        mosquitto.start()
        health = wait_for_json(url + "/health", lambda h: h["fleets"][0]["broker"]["reconnects"] == 1
                               and h["fleets"][0]["broker"]["state"] == "connected", what="reconnected")
        after = {n: wait_for_json(f"{url}/devices/{n}/orientation",
                                  lambda d, n=n: d["samples"] > before[n]["samples"] + 100, what=f"{n} again")
                 for n in ("imu1", "imu2")}
        assert names_of(url) == ["imu1", "imu2"]  # the same devices, not new ones
    assert health["fleets"][0]["broker"]["subscriptions"] == ["lab/+/imu"]
    assert all(after[n]["t"] > before[n]["t"] and truth_error_deg(after[n]) < 2.0 for n in after)


def test_devices_found_at_run_time_start_once_and_never_after_the_stop():
    import imutrack.simulator  # noqa: F401  (registers sim:)
    from imutrack.drivers import open_source
    from imutrack.orientation.fusion import FusionFilter
    from imutrack.service.devices import Devices
    from imutrack.service.tracker import Tracker

    def tracker(name):
        return Tracker(open_source("sim:constant?rate=200"), FusionFilter(), name=name)

    devices = Devices([], growing=True)
    assert devices.first is None and len(devices) == 0
    early = tracker("early")
    assert devices.add(early) and devices.first is early
    devices.start()
    late = tracker("late")
    assert devices.add(late) and devices.names == ("early", "late") and devices.first is early
    assert not devices.add(tracker("late"))  # a name taken
    wait_for(lambda: early.state is not None and late.state is not None, "both devices estimating")
    devices.stop()
    after = tracker("after")
    assert not devices.add(after) and "after" not in devices.names  # stopped: refused
    assert after.health()["samples"]["received"] == 0
    with pytest.raises(Exception, match="no devices"):
        Devices([])


def test_the_page_lists_devices_found_after_it_loaded():
    """A fleet's devices join while the page is open (service.fleet adds them with Devices.add): the
    page says there is none yet, then lists each, and its 3D view follows the first found."""
    from imutrack.orientation.fusion import FusionFilter
    from imutrack.service.app import create_app
    from imutrack.service.devices import Devices
    from imutrack.service.tracker import Tracker
    from imutrack.simulator.imu import ImuSpec
    from imutrack.simulator.profiles import Static
    from imutrack.simulator.source import SimSource
    from support.browser import CHROMIUM, Browser
    from support.serving import running_server

    if CHROMIUM is None:
        pytest.skip("chromium is not installed (apt-get install chromium)")
    q_knee = quat.from_euler_zyx([0.5, 0.1, -0.2])

    def found(name):
        return Tracker(SimSource(Static(q_knee), rate_hz=200.0, spec=ImuSpec.ideal(), speed=4.0), FusionFilter(),
                       name=name)

    devices = Devices([], growing=True)
    with running_server(create_app(devices)) as url, Browser(url + "/") as browser:
        wait_for(lambda: browser.evaluate("window.imutrack && window.imutrack.health !== null && "
                                          "document.getElementById('status').textContent.startsWith('no device yet')"),
                 "the page saying there is no device yet")
        assert browser.evaluate("window.imutrack.health.error") == "no_device"
        assert devices.add(found("knee"))
        wait_for(lambda: browser.evaluate("window.imutrack.names.join() === 'knee' && window.imutrack.doc !== null"
                                          " && window.imutrack.doc.t > 3"), "the device found, in the 3D view")
        assert devices.add(found("hip"))
        wait_for(lambda: browser.evaluate("window.imutrack.names.join() === 'knee,hip'"
                                          " && window.imutrack.devices.hip !== undefined"), "the second, listed")
        doc = browser.evaluate("window.imutrack.doc")
        assert doc["device"] == "knee"
        assert math.degrees(quat.angle_between([doc["quaternion"][c] for c in "wxyz"], q_knee)) < 1.0
        assert browser.evaluate("document.getElementById('status').textContent") == "live"


def test_one_calibration_for_a_whole_fleet_is_refused(tmp_path):
    from support import run_imutrack

    calibration = tmp_path / "cal.toml"
    calibration.write_text('format = "imutrack-calibration/1"\ndevice = "x"\ndate = "2026-12-12T08:00:00Z"\n\n'
                           "[gyro]\nbias_rad_s = [0.02, -0.01, 0.005]\n")
    status, _, err = run_imutrack("serve", "--source", f"mqtt://127.0.0.1:1883/lab/+/imu?calibration={calibration}",
                                  "--port", 0, timeout=60)
    assert status == 2 and "is a fleet of devices: one calibration= cannot fit them all" in err, err
