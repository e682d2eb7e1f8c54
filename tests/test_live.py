"""The live-source toolkit (drivers.live): link counters, sample flow, one set of status names."""

import socket
import threading
import time

import pytest

from imutrack.drivers.live import Link, SampleFlow, live_status
from imutrack.drivers.phone.phyphox import PhyphoxSource
from imutrack.drivers.phone.sensorlogger import SensorLoggerPushSource
from imutrack.drivers.phone.sensorserver import SensorServerSource
from imutrack.drivers.serial_source import SerialSource
from imutrack.orientation.sample import Sample, Vec3
from support import Running, wait_for
from support.phone import GarbageServer

LINK_FIELDS = {"connected", "connect_attempts", "reconnect_attempts", "reconnects", "last_error"}
FLOW_FIELDS = {"live", "samples", "drops", "rate_hz"}
FAULT_NAMES = {"invalid", "repeat", "backward", "gap", "jump"}


def test_link_counts_attempts_losses_and_reconnects():
    link = Link(0.001, 0.004)
    link.attempt()
    link.fail("refused")  # the first try fails: not a loss
    assert link.stats() == {"connected": False, "connect_attempts": 1, "reconnect_attempts": 0, "reconnects": 0,
                            "last_error": "refused"}
    link.attempt()
    assert link.up() is False  # connected for the first time: not a reconnect
    link.fail("gone")  # the device went away
    assert not link.connected and link.last_error == "gone"
    link.attempt()
    link.fail("still gone")
    link.attempt()
    assert link.up() is True
    link.down()
    link.attempt()
    assert link.up() is True  # lost once: every later success reopens a lost link, as before
    assert link.stats() == {"connected": True, "connect_attempts": 5, "reconnect_attempts": 4, "reconnects": 2,
                            "last_error": "still gone"}


def test_link_backoff_doubles_on_failures_and_resets_when_up():
    link, stop = Link(0.001, 0.004), threading.Event()
    delays = []
    for _ in range(4):
        delays.append(link._backoff.delay)
        link.wait(stop)
    link.up()
    assert delays == [0.001, 0.002, 0.004, 0.004] and link._backoff.delay == 0.001


def test_flow_counts_drops_sensors_rate_and_liveness():
    flow = SampleFlow(live_window=5.0)
    assert not flow.live() and live_status(flow)["rate_hz"] == 0.0
    answers = iter([True, False, True] * 100)
    start = time.monotonic() - 3.0
    for k in range(30):
        flow.deliver(Sample(0.01 * k, Vec3(0, 0, 0), Vec3(0, 0, 9.8) if k % 2 else None), lambda s: next(answers))
        flow.tick(start + 0.1 * k)  # host times (s): 10 samples a second, the last 0.1 s ago
    assert flow.samples == 30 and flow.drops == 10 and flow.seen == {"gyr", "acc"}
    assert flow.rate_hz == pytest.approx(10.0)
    flow.tick(time.monotonic())  # activity now: live
    link = Link()
    assert flow.live() and live_status(flow)["live"] is True
    assert live_status(flow, link)["live"] is False and live_status(flow, link)["rate_hz"] == 0.0  # not connected
    link.up()
    assert live_status(flow, link)["live"] is True and live_status(flow, link)["rate_hz"] > 0.0


def test_every_live_source_reports_the_same_fields_under_the_same_names():
    linked = [SerialSource("/dev/null", protocol="imutrack"), SensorServerSource("127.0.0.1", 9),
              PhyphoxSource("127.0.0.1", 9)]
    for source in linked + [SensorLoggerPushSource()]:
        status = source.status()
        assert set(status) >= FLOW_FIELDS, source.kind
        assert set(status["time"]) == FAULT_NAMES | {"period_s"}, source.kind
        assert status["live"] is False and status["samples"] == 0 and status["rate_hz"] == 0.0
    for source in linked:
        status = source.status()
        assert set(status) >= LINK_FIELDS, source.kind
        assert status["connected"] is False and status["connect_attempts"] == 0


#: The network phone sources (host, port), and what their error says when nothing listens.
NETWORK_SOURCES = [(PhyphoxSource, "Connection refused"), (SensorServerSource, "cannot connect")]


@pytest.mark.parametrize("make, refused", NETWORK_SOURCES, ids=["phyphox", "sensorserver"])
def test_nobody_listening_counts_attempts_and_stops_promptly(make, refused):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # free once closed: nothing listens there
    source = make("127.0.0.1", port)
    with Running(source):
        wait_for(lambda: source.status()["reconnect_attempts"] >= 2, "attempts")
    status = source.status()
    assert not status["live"] and not status["connected"] and status["samples"] == 0
    assert refused in status["last_error"] and status["connect_attempts"] == status["reconnect_attempts"] + 1


@pytest.mark.parametrize("make", [make for make, _ in NETWORK_SOURCES], ids=["phyphox", "sensorserver"])
def test_a_garbled_reply_is_an_error_not_a_crash(make):
    server = GarbageServer()
    try:
        source = make("127.0.0.1", server.port)
        with Running(source):
            wait_for(lambda: server.connections >= 2 and source.status()["reconnect_attempts"] >= 1, "attempts")
        assert source.status()["last_error"] and source.status()["samples"] == 0
    finally:
        server.close()
