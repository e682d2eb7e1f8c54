"""MQTT sources through a real mosquitto (started by the ``mosquitto`` fixture on a free loopback port):
one device, fleets and partitions, a broker down at start, restarted, with credentials and TLS."""

import logging
import os
import signal
import subprocess
import threading

import pytest

from imutrack.drivers import open_source
from imutrack.drivers.mqtt.broker import Broker
from imutrack.drivers.mqtt.bus import Bus
from imutrack.drivers.mqtt.topics import partition_of
from imutrack.drivers.protocols.imuline import encode
from imutrack.errors import ConfigError
from imutrack.orientation.sample import Sample, Vec3
from support import IMUTRACK, TIMEOUT, Running, wait_for
from support.mqtt import MISSING, MOSQUITTO_PASSWD, OPENSSL, Mosquitto, free_port, make_tls_files, publish

pytest.importorskip("paho.mqtt.client", reason="paho-mqtt (imutrack[mqtt]) is not installed")


def line(k: int, gz: float = 0.5) -> bytes:
    """The $IMU line of sample k at 200 Hz."""
    return encode(Sample(k * 0.005, Vec3(0.0, 0.0, gz), Vec3(0.0, 0.0, 9.81), Vec3(20.0, 0.0, -40.0)))


def connected(source):
    wait_for(lambda: source.status()["connected"], "the source to connect")


def test_one_topic_is_one_device(mosquitto):
    source = open_source(f"mqtt://{mosquitto.address}/lab/imu1?rate=200")
    assert source.nominal_rate_hz == 200.0 and source.name == f"mqtt://{mosquitto.address}/lab/imu1"
    with Running(source) as running:
        connected(source)
        publish(mosquitto, "lab/imu1", b"".join(line(k) for k in range(5)))
        publish(mosquitto, "lab/imu1", '{"t": 0.025, "gyr": [0, 0, 0.5], "acc": [0, 0, 9.81]}')
        publish(mosquitto, "lab/imu2", line(6))  # another topic: not this device's
        wait_for(lambda: len(running.samples) >= 6, "six samples")
        status = source.status()
    assert [s.t for s in running.samples] == pytest.approx([0.0, 0.005, 0.010, 0.015, 0.020, 0.025])
    assert all(s.gyr == (0.0, 0.0, 0.5) for s in running.samples)
    assert running.samples[-1].mag is None and running.samples[0].mag == (20.0, 0.0, -40.0)
    assert status["messages"] == 2 and status["malformed"] == 0 and status["live"] is True
    assert status["broker"]["state"] == "connected" and status["broker"]["subscriptions"] == ["lab/imu1"]
    assert status["payload"]["formats"] == {"imuline": 1, "json": 1, "sensorlogger": 0}


def test_a_bad_message_never_stops_the_source(mosquitto):
    source = open_source(f"mqtt://{mosquitto.address}/lab/imu1?max_bytes=1000")
    with Running(source) as running:
        connected(source)
        for payload in (b"\x00\x01garbage", b"{broken", b"x" * 5000, b"$IMU,1,2*00", line(1)):
            publish(mosquitto, "lab/imu1", payload)
        wait_for(lambda: running.samples, "the good sample after the bad ones")
        status = wait_for(lambda: (s := source.status())["messages"] == 5 and s, "five messages")
    assert (status["unknown"], status["malformed"], status["oversized"]) == (1, 2, 1)
    assert len(running.samples) == 1 and status["broker"]["handler_errors"] == 0


def _fleet(url):
    """An opened fleet and the devices it hands out (name -> source)."""
    fleet = open_source(url)
    found = {}

    def on_device(name, source):
        if name.startswith("refused"):
            return False
        found[name] = source
        return True

    fleet.watch(on_device)
    return fleet, found


def test_a_wildcard_makes_each_level_a_device_when_it_is_first_seen(mosquitto):
    fleet, found = _fleet(f"mqtt://{mosquitto.address}/lab/+/imu")
    try:
        wait_for(lambda: fleet.status()["broker"]["state"] == "connected", "the fleet to connect")
        assert found == {}
        publish(mosquitto, "lab/left/imu", line(0, gz=1.0))
        publish(mosquitto, "lab/right/imu", line(0, gz=2.0))
        publish(mosquitto, "lab/refused1/imu", line(0))
        publish(mosquitto, "lab/left/gps", line(0))
        wait_for(lambda: set(found) == {"left", "right"}, "two devices")
        left, right = found["left"], found["right"]
        assert left.name == f"mqtt://{mosquitto.address}/lab/left/imu" and left.device == "left"
        with Running(left) as on_left, Running(right) as on_right:
            # what came before the device's source ran is delivered first, then what follows
            wait_for(lambda: on_left.samples and on_right.samples, "the early samples")
            publish(mosquitto, "lab/left/imu", line(1, gz=1.0))
            wait_for(lambda: len(on_left.samples) == 2, "the next sample")
        assert [s.gyr.z for s in on_left.samples] == [1.0, 1.0] and [s.gyr.z for s in on_right.samples] == [2.0]
        stats = fleet.status()
        assert stats["devices"] == ["left", "right"] and stats["refused_devices"] == 1
    finally:
        fleet.close()


def test_partitions_take_disjoint_devices_that_cover_the_fleet(mosquitto):
    names = [f"imu{k}" for k in range(40)]
    halves = [_fleet(f"mqtt://{mosquitto.address}/fleet/+/imu?partition={k}/2") for k in range(2)]
    try:
        for fleet, _ in halves:
            wait_for(lambda f=fleet: f.status()["broker"]["state"] == "connected", "the fleets to connect")
        for name in names:
            publish(mosquitto, f"fleet/{name}/imu", line(0))
        wait_for(lambda: sum(len(found) for _, found in halves) == len(names), "every device in one partition")
        for k, (fleet, found) in enumerate(halves):
            assert sorted(found) == sorted(n for n in names if partition_of(n, 2) == k)
            assert fleet.status()["outside_partition"] == len(names) - len(found)
    finally:
        for fleet, _ in halves:
            fleet.close()


def test_a_broker_down_at_start_is_one_warning_then_retries(tmp_path, caplog):
    if MISSING:
        pytest.skip(MISSING)
    broker = Mosquitto(tmp_path)  # not started yet: its port is free
    source = open_source(f"mqtt://{broker.address}/lab/imu1")
    with caplog.at_level(logging.WARNING, logger="imutrack.drivers"), Running(source) as running:
        wait_for(lambda: source.status()["connect_attempts"] >= 3, "three tries")
        status = source.status()
        assert status["connected"] is False and status["broker"]["state"] == "connecting"
        assert "cannot connect" in status["last_error"]
        with broker:
            connected(source)
            publish(broker, "lab/imu1", line(0))
            wait_for(lambda: running.samples, "a sample once the broker is up")
    warnings = [r.getMessage() for r in caplog.records if r.name == "imutrack.drivers"]
    assert len(warnings) == 1 and broker.address in warnings[0] and "retrying" in warnings[0]


def test_a_restarted_broker_is_reconnected_and_resubscribed(mosquitto):
    source = open_source(f"mqtt://{mosquitto.address}/lab/imu1")
    with Running(source) as running:
        connected(source)
        publish(mosquitto, "lab/imu1", line(0))
        wait_for(lambda: len(running.samples) == 1, "a sample")
        mosquitto.stop()
        wait_for(lambda: not source.status()["connected"], "the loss to be seen")
        assert source.status()["live"] is False
        mosquitto.start()
        wait_for(lambda: source.status()["reconnects"] == 1, "the reconnect")
        publish(mosquitto, "lab/imu1", line(1))  # a fresh broker knows no subscription: it was made again
        wait_for(lambda: len(running.samples) == 2, "a sample after the restart")
    assert running.samples[1].t == pytest.approx(0.005)


def test_credentials_from_the_url_or_the_environment(tmp_path, monkeypatch):
    if MISSING or not MOSQUITTO_PASSWD:
        pytest.skip(MISSING or "mosquitto_passwd is not installed")
    with Mosquitto(tmp_path, users={"lab": "s3cr:et@"}) as broker:
        good = open_source(f"mqtt://lab:s3cr%3Aet%40@{broker.address}/lab/a")
        monkeypatch.setenv("IMUTRACK_MQTT_USERNAME", "lab")
        monkeypatch.setenv("IMUTRACK_MQTT_PASSWORD", "wrong")
        with pytest.raises(ConfigError, match="one connection per broker"):
            open_source(f"mqtt://{broker.address}/lab/b")  # the same broker, other credentials
        refused = open_source(f"mqtt://localhost:{broker.port}/lab/b")  # by another name: another connection
        assert "s3cr" not in good.name and "s3cr" not in str(good.status())
        with Running(good) as on_good, Running(refused):
            connected(good)
            publish(broker, "lab/a", line(0), "-u", "lab", "-P", "s3cr:et@")
            wait_for(lambda: on_good.samples, "a sample with credentials")
            wait_for(lambda: refused.status()["broker"]["state"] == "refused", "the refusal")
        assert "not authori" in refused.status()["last_error"].lower()


def test_tls_with_a_ca_file(tmp_path):
    if MISSING or not OPENSSL:
        pytest.skip(MISSING or "openssl is not installed")
    ca, cert, key = make_tls_files(tmp_path)
    with Mosquitto(tmp_path, tls=(ca, cert, key)) as broker:
        trusted = open_source(f"mqtts://{broker.address}/lab/imu1?ca={ca}")
        untrusted = open_source(f"mqtts://localhost:{broker.port}/lab/imu1")  # system CAs: not this one's
        with Running(trusted) as running, Running(untrusted):
            connected(trusted)
            subprocess.run(["mosquitto_pub", "-h", "127.0.0.1", "-p", str(broker.port), "--cafile", str(ca),
                            "-t", "lab/imu1", "-m", line(0).decode()], check=True, timeout=TIMEOUT)
            wait_for(lambda: running.samples, "a sample over TLS")
            wait_for(lambda: untrusted.status()["connect_attempts"] >= 2, "the untrusted tries")
        assert untrusted.status()["connected"] is False
        assert "certificate" in untrusted.status()["last_error"].lower()


def test_the_in_flight_window_is_bounded_and_counts_what_it_refuses(mosquitto):
    bus = Bus(Broker("127.0.0.1", mosquitto.port, client_id="imutrack-window-test"), max_in_flight=5)
    bus.acquire()
    try:
        wait_for(lambda: bus.connected, "the bus to connect")
        mosquitto.process.send_signal(signal.SIGSTOP)  # the broker stops acknowledging
        try:
            sent = [bus.publish("t/x", b"%d" % k, qos=1) for k in range(8)]
            assert sent == [True] * 5 + [False] * 3
            assert bus.status()["publish_dropped"]["in_flight_full"] == 3 and bus.status()["in_flight"] == 5
        finally:
            mosquitto.process.send_signal(signal.SIGCONT)
        wait_for(lambda: bus.status()["in_flight"] == 0, "the acknowledgements")
        assert bus.publish("t/x", b"again", qos=1)
    finally:
        bus.release()
    assert bus.status()["state"] == "stopped"


def test_without_the_extra_the_error_names_the_pip_install(tmp_path):
    """paho-mqtt missing (shadowed by a package that cannot be imported): one line naming imutrack[mqtt]."""
    shadow = tmp_path / "paho"
    shadow.mkdir()
    (shadow / "__init__.py").write_text("raise ImportError('paho-mqtt is not installed')\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path)}
    result = subprocess.run([IMUTRACK, "serve", "--source", f"mqtt://127.0.0.1:{free_port()}/lab/imu1"],
                            capture_output=True, text=True, env=env, timeout=TIMEOUT)
    assert result.returncode == 2, result.stderr
    assert result.stderr.strip().count("\n") == 0
    assert "pip install 'imutrack[mqtt]'" in result.stderr


def test_stopping_a_source_disconnects_cleanly(mosquitto):
    source = open_source(f"mqtt://{mosquitto.address}/lab/imu1?client_id=imutrack-clean-stop")
    stop = threading.Event()
    thread = threading.Thread(target=source.run, args=(lambda s: True, stop))
    thread.start()
    connected(source)
    stop.set()
    thread.join(TIMEOUT)
    assert not thread.is_alive() and source.status()["broker"]["state"] == "stopped"
    wait_for(lambda: "imutrack-clean-stop" in mosquitto.log.read_text() and "disconnected" in
             mosquitto.log.read_text().split("imutrack-clean-stop", 1)[-1], "the broker to log the disconnect")
