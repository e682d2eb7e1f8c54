"""The live thread (service.scheduler) and its poller (drivers.poller): many devices read and stepped by one
thread, each still isolated: a stalled, failing or unplugged device holds up no other, nothing is dropped, and
the numbers are those of the same samples stepped in one chunk, bit for bit."""

import random
import threading

import numpy as np
import pytest

from imutrack.drivers.protocols import encoder
from imutrack.drivers.serial_source import SerialSource
from imutrack.drivers.source import PolledSource
from imutrack.orientation.fusion import FusionFilter
from imutrack.orientation.sample import Sample, Vec3
from imutrack.service.scheduler import Scheduler
from imutrack.service.tracker import Tracker
from imutrack.simulator.imu import SimulatedImu
from imutrack.simulator.profiles import make_profile
from imutrack.simulator.pty import PtyDevice
from support import wait_for


class ListSource(PolledSource):
    """Hands on a fixed list of samples, a random count (0 to 40) per poll, polled every millisecond."""

    kind = "list"
    sensors = frozenset({"gyr", "acc", "mag"})

    def __init__(self, samples, seed, fail_after=None):
        self.samples, self.next, self.rng, self.fail_after = samples, 0, random.Random(seed), fail_after
        self.closed = False

    @property
    def name(self):
        return "list"

    def poll(self, sink, now):
        if self.fail_after is not None and self.next >= self.fail_after:
            raise OSError("the device broke")
        n = self.rng.randint(0, 40)
        for sample in self.samples[self.next:self.next + n]:
            assert sink(sample)
        self.next = min(len(self.samples), self.next + n)
        return None, (now + 0.001 if self.next < len(self.samples) else None)

    def close(self):
        self.closed = True

    def status(self):
        return {"live": not self.closed, "samples": self.next}


def simulated(seed, n=3000, rate=200.0):
    batch, _ = SimulatedImu(make_profile("random", seed=seed), rate_hz=rate, seed=seed).next_batch(n)
    return list(batch.samples())


def tracker_of(source, name, capacity=8192):
    return Tracker(source, FusionFilter(mode="marg"), name=name, buffer_capacity=capacity, publish_hz=1000.0)


@pytest.fixture
def scheduler():
    scheduler = Scheduler()
    yield scheduler
    scheduler.close()


def test_many_devices_in_one_thread_give_the_numbers_of_one_chunk_bit_for_bit(scheduler):
    """Six devices, each cut into chunks at random by its source and by the scheduler's rounds: every sample
    integrated, none dropped, and each final state exactly that of its samples stepped in one chunk."""
    sequences = [simulated(seed) for seed in range(6)]
    trackers = [tracker_of(ListSource(samples, seed), f"d{seed}") for seed, samples in enumerate(sequences)]
    for tracker in trackers:
        tracker.start(scheduler)
    wait_for(lambda: all(t.integrated == len(s) for t, s in zip(trackers, sequences)), "every sample integrated")
    for tracker, samples in zip(trackers, sequences):
        tracker.stop()
        oracle = tracker_of(ListSource(samples, 0), "oracle")
        oracle.process(samples)
        assert tracker.state.q == oracle.state.q and tracker.state.t == samples[-1].t
        assert tracker.estimator.diagnostics() == oracle.estimator.diagnostics()
        health = tracker.health()
        assert health["samples"]["dropped_total"] == 0 and health["samples"]["received"] == len(samples)
        assert tracker.source.closed  # the poller let go of it
    assert len({tracker.state.q for tracker in trackers}) == 6  # six devices, six different estimates


def test_a_stalled_device_is_set_aside_and_the_others_go_on(scheduler):
    """A device whose publication blocks (a listener that hangs) stalls its own step only: the watchdog
    hands the others to a new worker; when the step returns, the device catches up, nothing lost."""
    stuck, fine = simulated(1, n=2000), simulated(2, n=6000)
    a, b = tracker_of(ListSource(stuck, 1), "stuck"), tracker_of(ListSource(fine, 2), "fine")
    entered, release = threading.Event(), threading.Event()

    def hang_once():
        if not entered.is_set():
            entered.set()
            release.wait(30)

    a.add_listener(hang_once)
    try:
        a.start(scheduler)
        b.start(scheduler)
        assert entered.wait(10)
        before = b.integrated
        wait_for(lambda: b.integrated > before + 500, "the other device going on while one is stalled")
        assert scheduler.takeovers == 1 and a.integrated < len(stuck)
    finally:
        release.set()
    wait_for(lambda: a.integrated == len(stuck) and b.integrated == len(fine), "both caught up")
    for tracker in (a, b):
        tracker.stop()
        assert tracker.health()["samples"]["dropped_total"] == 0


def test_a_source_that_fails_is_dropped_alone_and_reported(scheduler):
    broken = tracker_of(ListSource(simulated(3), 3, fail_after=200), "broken")
    fine_samples = simulated(4)
    fine = tracker_of(ListSource(fine_samples, 4), "fine")
    broken.start(scheduler)
    fine.start(scheduler)
    wait_for(lambda: broken.source_error is not None, "the failure reported")
    assert "the device broke" in broken.health()["error"] and broken.source.closed
    wait_for(lambda: fine.integrated == len(fine_samples), "the other device unaffected")
    assert broken.integrated >= 200
    for tracker in (broken, fine):
        tracker.stop()


def test_serial_ports_share_the_poller_and_an_unplugged_one_stalls_no_other(scheduler):
    """Real ptys: three serial devices polled by one thread; one unplugged midway reconnects on its own
    while the others deliver every line written (the imutrack protocol, device time)."""
    encode = encoder("imutrack")
    devices = [PtyDevice() for _ in range(3)]
    try:
        trackers = [Tracker(SerialSource(device.path, protocol="imutrack"), FusionFilter(mode="imu"), name=f"p{k}",
                            publish_hz=1000.0) for k, device in enumerate(devices)]
        for tracker in trackers:
            tracker.start(scheduler)
        wait_for(lambda: all(t.source.status()["connected"] for t in trackers), "every port open")
        rng = np.random.default_rng(0)
        lines = [b"".join(encode(Sample(1.0 + 0.001 * k, Vec3(*rng.normal(0, 0.2, 3)), Vec3(0.0, 0.0, 9.81)), None)
                          for k in range(start, start + 50)) for start in range(0, 2000, 50)]
        for index, chunk in enumerate(lines):
            if index == 10:
                devices[0].unplug()
            for device in devices[1:] if index >= 10 else devices:
                assert device.write(chunk) == len(chunk)
            if index % 4 == 0 or index == 9:
                plugged, written = (trackers if index < 10 else trackers[1:]), 50 * (index + 1)
                wait_for(lambda plugged=plugged, written=written: all(t.buffer.accepted >= written for t in plugged),
                         "reading")
        wait_for(lambda: all(t.integrated == 2000 for t in trackers[1:]), "every line of the ports still plugged")
        wait_for(lambda: trackers[0].source.status()["reconnect_attempts"] > 0, "the unplugged one retrying")
        assert 0 < trackers[0].integrated < 2000
        for tracker in trackers:
            tracker.stop()
            assert tracker.health()["samples"]["dropped_total"] == 0
            assert tracker.source.status()["drops"] == 0
    finally:
        for device in devices:
            device.close()


def test_a_calibrated_polled_source_is_still_polled_and_corrected(tmp_path):
    """?calibration= on a polled source (here sim, polled like a serial port) keeps it polled: the poller hands
    on exactly the raw source's samples, corrected."""
    from imutrack.drivers import open_source
    from imutrack.drivers.calibration_file import write_calibration
    from imutrack.drivers.poller import Poller
    from imutrack.orientation.calibration import Calibration, GyroCalibration

    calibration = Calibration(device="lab", date="2026-12-15T16:00:00Z",
                              gyro=GyroCalibration((0.02, -0.01, 0.005), (1e-5, 1e-5, 1e-5), 31.0))
    path = tmp_path / "c.toml"
    write_calibration(path, calibration)
    raw = open_source("sim?rate=1000&seed=3")
    corrected = open_source(f"sim?rate=1000&seed=3&calibration={path}")
    assert isinstance(corrected, PolledSource)
    got: dict = {"raw": [], "corrected": []}
    poller = Poller()
    poller.add(raw, lambda s: got["raw"].append(s) or True)
    poller.add(corrected, lambda s: got["corrected"].append(s) or True)
    try:
        wait_for(lambda: min(map(len, got.values())) >= 100, "samples from both", pump=poller.round)
    finally:
        poller.close()
    correct = calibration.corrector()
    assert [correct(s) for s in got["raw"][:100]] == got["corrected"][:100]
    assert got["raw"][:100] != got["corrected"][:100]


def test_a_port_without_a_descriptor_is_read_on_the_interval(scheduler, monkeypatch):
    """pyserial on Windows gives no file descriptor to select on: the source then reads with pyserial's
    own non-blocking read every READ_INTERVAL (here on a real pty, its fileno() made unsupported as it is
    there), delivers every line, and an unplug still reconnects."""
    import io

    import serial

    def no_descriptor(self):
        raise io.UnsupportedOperation("fileno")

    monkeypatch.setattr(serial.Serial, "fileno", no_descriptor)
    encode = encoder("imutrack")
    device = PtyDevice()
    try:
        tracker = Tracker(SerialSource(device.path, protocol="imutrack"), FusionFilter(mode="imu"), name="win",
                          publish_hz=1000.0)
        tracker.start(scheduler)
        wait_for(lambda: tracker.source.status()["connected"], "the port open")
        assert tracker.source._fd is None  # the interval path, not the selector
        for start in range(0, 1000, 50):
            chunk = b"".join(encode(Sample(1.0 + 0.001 * k, Vec3(0.01, -0.02, 0.03), Vec3(0.0, 0.0, 9.81)), None)
                             for k in range(start, start + 50))
            assert device.write(chunk) == len(chunk)
            wait_for(lambda start=start: tracker.buffer.accepted >= start + 50, "reading")
        wait_for(lambda: tracker.integrated == 1000, "every line")
        device.unplug()
        wait_for(lambda: tracker.source.status()["reconnect_attempts"] > 0, "the unplugged port retrying")
        tracker.stop()
        assert tracker.health()["samples"]["dropped_total"] == 0
    finally:
        device.close()
