"""ReplaySource: pacing by sample times (fake clock), faults, looping, stop, URL parsing; one real-time smoke test."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from imutrack.drivers import open_source
from imutrack.drivers.logs import CsvLogWriter, Recording
from imutrack.drivers.replay import ReplaySource
from imutrack.drivers.source import Source
from imutrack.errors import LogFormatError
from imutrack.orientation.sample import Sample, SampleBatch, Vec3
from support import url_problem


class FakeTime:
    """A clock that only moves when slept on; records every sleep."""

    def __init__(self, start=1000.0):
        self.now = start
        self.sleeps = []
        self.on_sleep = None

    def clock(self):
        return self.now

    def sleep(self, dt):
        assert dt > 0
        self.sleeps.append(dt)
        self.now += dt
        if self.on_sleep:
            self.on_sleep()


def recording(t, acc=True):
    t = np.asarray(t, dtype=float)
    n = len(t)
    gyr = np.stack([np.arange(n, dtype=float), np.zeros(n), np.ones(n)], axis=1)
    a = np.tile([0.0, 0.0, 9.81], (n, 1)) if acc else None
    if acc and n > 1:
        a[1] = np.nan
    return Recording(SampleBatch(t, gyr, a, None), metadata={"path": "mem", "rate_hz": 100.0}, format="test")


def play(src, fake=None, stop=None, accept=lambda s: True):
    got = []

    def sink(s):
        got.append(((fake.clock() if fake else None), s))
        return accept(s)

    src.run(sink, stop or threading.Event())
    return got


@pytest.mark.parametrize("speed", [1.0, 2.0, 0.5])
def test_samples_are_delivered_at_their_times_over_speed(speed):
    fake = FakeTime()
    t = [5.0, 5.01, 5.03, 5.2, 5.21]
    src = ReplaySource(recording(t), speed=speed, clock=fake.clock, sleep=fake.sleep, max_sleep_s=0.05)
    got = play(src, fake)
    wall = np.array([w for w, _ in got]) - 1000.0
    np.testing.assert_allclose(wall, (np.array(t) - 5.0) / speed, atol=1e-9)
    assert max(fake.sleeps) <= 0.05 + 1e-12  # bounded slices
    assert [s.t for _, s in got] == t
    assert got[1][1].acc is None and got[0][1].acc == Vec3(0.0, 0.0, 9.81)
    st = src.status()
    assert st["position"] == st["total"] == 5 and st["live"] is False and st["ended"] is True
    assert st["speed"] == speed and st["format"] == "test"


def test_max_speed_never_sleeps():
    fake = FakeTime()
    got = play(ReplaySource(recording(np.arange(100) * 0.01), speed="max", clock=fake.clock, sleep=fake.sleep), fake)
    assert len(got) == 100 and fake.sleeps == []


def test_timestamp_faults_are_counted_and_never_give_zero_or_negative_dt():
    fake = FakeTime()
    t = [0.0, 0.01, 0.01, 0.02, 0.015, 0.03, 1.0, 1.01, np.nan, 1.02]
    rec = recording(t)
    rec.batch.gyr[7] = np.nan
    src = ReplaySource(rec, speed="max", clock=fake.clock, sleep=fake.sleep)
    got = play(src, fake)
    times = [s.t for _, s in got]
    assert times == [0.0, 0.01, 0.02, 0.03, 1.0, 1.02]
    assert (np.diff(times) > 0).all()
    assert src.status()["time"] == {"invalid": 2, "repeat": 1, "backward": 1, "gap": 1, "jump": 0,
                                    "period_s": pytest.approx(0.01)}
    assert np.isfinite([v for _, s in got for v in s.gyr]).all()


def test_loop_keeps_times_increasing_and_counts_loops():
    fake = FakeTime()
    t = [0.0, 0.01, 0.02]
    stop = threading.Event()
    src = ReplaySource(recording(t), speed=1.0, loop=True, clock=fake.clock, sleep=fake.sleep)
    got = []

    def sink(s):
        got.append(s.t)
        if len(got) == 8:
            stop.set()
        return True

    src.run(sink, stop)
    # Each pass is offset by duration + one period = 0.03 s.
    np.testing.assert_allclose(got, [0.0, 0.01, 0.02, 0.03, 0.04, 0.05, 0.06, 0.07], atol=1e-12)
    assert src.status()["loops"] == 2
    # Pacing continues across the loop boundary: 0.07 s of sample time took 0.07 s.
    assert fake.now - 1000.0 == pytest.approx(0.07, abs=1e-9)


def test_stop_is_honoured_within_one_sleep_slice():
    fake = FakeTime()
    stop = threading.Event()
    src = ReplaySource(recording([0.0, 100.0]), speed=1.0, clock=fake.clock, sleep=fake.sleep, max_sleep_s=0.05)
    fake.on_sleep = lambda: stop.set() if len(fake.sleeps) == 3 else None
    got = play(src, fake, stop)
    assert len(got) == 1 and len(fake.sleeps) == 3
    assert src.status()["live"] is False and src.status()["ended"] is False


def test_refused_samples_are_offered_again_until_taken():
    """A busy estimator refuses; a file waits for it rather than losing samples (speed=max too)."""
    src = ReplaySource(recording(np.arange(10) * 0.01), speed="max")
    refusals = iter([True, False, False] + [True] * 20)  # refuse the 2nd sample twice
    got = play(src, accept=lambda s: next(refusals))
    st = src.status()
    assert st["waits"] == 2 and st["samples"] == 10
    assert [s.t for _, s in got] == [0.0] + [0.01] * 3 + [round(0.01 * k, 10) for k in range(2, 10)]


def test_source_interface_and_reading_a_file(tmp_path):
    path = tmp_path / "log.csv"
    with CsvLogWriter(path, ("gyr", "acc"), {"rate_hz": 100}) as w:
        for k in range(5):
            w.write(Sample(k * 0.01, Vec3(k, 0, 0), Vec3(0, 0, 9.81)))
    src = ReplaySource(path, speed="max")
    assert isinstance(src, Source) and src.kind == "replay"
    assert src.sensors == frozenset({"gyr", "acc"}) and src.nominal_rate_hz == 100.0
    assert src.name == f"replay:{path}" and src.status()["file"] == str(path)
    assert [s.gyr.x for _, s in play(src)] == [0, 1, 2, 3, 4]


def test_bad_speed_is_rejected():
    for bad in (0, -1, float("nan"), "fast"):
        with pytest.raises(ValueError):
            ReplaySource(recording([0.0]), speed=bad)


def test_real_time_smoke():
    """Real clock and thread: checks only order and content, never timing."""
    rec = recording(np.arange(20) * 0.001)
    src = ReplaySource(rec, speed=1.0)
    got = []
    stop = threading.Event()
    th = threading.Thread(target=src.run, args=(lambda s: got.append(s) or True, stop))
    th.start()
    th.join(timeout=30)
    stop.set()
    th.join()
    assert [s.t for s in got] == rec.batch.t.tolist()
    assert [s.gyr.x for s in got] == list(range(20))


def test_replay_urls(tmp_path):
    path = tmp_path / "run 1.csv"
    with CsvLogWriter(path, ("gyr",), {"rate_hz": 100}) as w:
        for k in (0, 2, 1):  # out of order: sort=true reorders
            w.write(Sample(k * 0.01, Vec3(k, 0, 0)))
    src = open_source(f"replay:{str(path).replace(' ', '%20')}?speed=max&loop=false&sort=yes&format=imutrack-csv")
    assert isinstance(src, ReplaySource) and src.file == str(path)
    assert (src.speed, src.loop, src.recording.format) == ("max", False, "imutrack-csv")
    assert [s.gyr.x for _, s in play(src)] == [0, 1, 2]
    src = open_source(f"replay://{tmp_path / 'run%201.csv'}?speed=2.5&loop=ON&sort=1")
    assert src.speed == 2.5 and src.loop is True
    for bad, message in [
        ("replay:", "names no file"),
        ("replay:f?speed=-1", "speed must be a number > 0 or 'max', got '-1'"),
        ("replay:f?speed=abc", "speed must be a number > 0 or 'max'"),
        ("replay:f?loop=maybe", "loop must be true or false"),
        ("replay:f?format=xls", "format must be one of imutrack-csv, broad"),
        ("replay:f?colour=red",
         "unknown option 'colour' (valid: speed, loop, format, sort, protocol, rate, topic, mag_topic)"),
    ]:
        assert message in url_problem(bad)
    with pytest.raises(LogFormatError, match="no such file"):
        open_source(f"replay:{tmp_path / 'missing.csv'}")


def test_loop_of_a_single_sample_still_advances_time():
    stop = threading.Event()
    got = []

    def sink(s):
        got.append(s.t)
        if len(got) == 3:
            stop.set()
        return True

    ReplaySource(recording([2.0], acc=False), speed="max", loop=True).run(sink, stop)
    assert got == [2.0, 2.01, 2.02]  # one nominal period (rate_hz 100) per pass
