"""SensorMerger (gyro-driven pairing) and the shared SampleStream / JSON helpers."""

import math
import threading

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imutrack.drivers.live import Backoff
from imutrack.drivers.phone.merge import SensorMerger
from imutrack.drivers.phone.stream import SampleStream, nanoseconds, real, vector3
from imutrack.orientation.sample import Vec3


def test_gyro_drives_and_latest_readings_within_max_age_are_attached():
    m = SensorMerger(max_age=0.1)
    assert m.add("acc", 0.00, (0, 0, 9.8)) is None
    assert m.add("mag", 0.01, (20, 0, -40)) is None
    s = m.add("gyr", 0.02, (0.1, 0.2, 0.3))
    assert s.t == 0.02 and s.gyr == Vec3(0.1, 0.2, 0.3)
    assert s.acc == Vec3(0, 0, 9.8) and s.mag == Vec3(20, 0, -40)
    m.add("acc", 0.05, (1, 1, 1))
    s = m.add("gyr", 0.06, (0, 0, 0))
    assert s.acc == Vec3(1, 1, 1) and s.mag == Vec3(20, 0, -40)
    s = m.add("gyr", 0.1101, (0, 0, 0))  # mag now 0.1001 s old, acc 0.0601 s
    assert s.acc == Vec3(1, 1, 1) and s.mag is None
    s = m.add("gyr", 0.16, (0, 0, 0))
    assert s.acc is None and s.mag is None
    assert m.stats()["without_acc"] == 1 and m.stats()["without_mag"] == 2 and m.stats()["samples"] == 4


def test_out_of_order_repeats_nonfinite_are_counted_and_dropped():
    m = SensorMerger(max_age=0.1)
    assert m.add("gyr", 1.0, (0, 0, 0)) is not None
    assert m.add("gyr", 1.0, (1, 0, 0)) is None  # repeat
    assert m.add("gyr", 0.99, (1, 0, 0)) is None  # back in time
    assert m.add("gyr", 1.01, (math.nan, 0, 0)) is None
    assert m.add("gyr", math.inf, (0, 0, 0)) is None
    m.add("acc", 1.0, (0, 0, 9.8))
    m.add("acc", 0.995, (5, 5, 5))  # out of order: not the latest
    s = m.add("acc", 1.02, (math.inf, 0, 0))
    assert s is None
    s = m.add("gyr", 1.02, (0, 0, 1))
    assert s.acc == Vec3(0, 0, 9.8)
    st_ = m.stats()
    assert st_["out_of_order"] == 3 and st_["nonfinite"] == 3 and st_["events"] == {"gyr": 2, "acc": 1, "mag": 0}


def test_a_large_step_back_restarts_the_stream_once_confirmed():
    m = SensorMerger(max_age=0.1, restart_s=1.0)
    m.add("acc", 100.0, (0, 0, 9.8))
    m.add("gyr", 100.0, (0, 0, 0))
    assert m.add("gyr", 0.0, (0, 0, 0)) is None  # a stray old event: dropped
    assert m.add("gyr", 100.01, (0, 0, 0)) is not None  # the stream goes on
    m.add("acc", 0.0, (0, 0, 1.0))  # the phone's clock restarted ...
    m.add("acc", 0.01, (0, 0, 2.0))  # ... confirmed by the next event
    assert m.add("gyr", 0.001, (0, 0, 0)) is None
    s = m.add("gyr", 0.011, (0, 0, 0))
    assert s is not None and s.acc == Vec3(0, 0, 2.0)
    assert m.stats()["restarts"] == 2 and m.stats()["out_of_order"] == 3


def test_bad_parameters():
    for bad in (0.0, -1.0, math.nan, math.inf):
        with pytest.raises(ValueError):
            SensorMerger(max_age=bad)
    with pytest.raises(ValueError):
        SensorMerger().add("light", 0.0, (0, 0, 0))


events = st.lists(
    st.tuples(st.sampled_from(["gyr", "acc", "mag"]), st.floats(0.0, 0.05), st.floats(-10, 10)),
    min_size=1, max_size=80,
)


@settings(max_examples=200, deadline=None)
@given(events, st.floats(0.005, 0.1))
def test_pairing_matches_a_brute_force_oracle(steps, max_age):
    """Events in time order: each gyro sample gets the last reading at or before it, if within max_age."""
    m = SensorMerger(max_age=max_age)
    t = 0.0
    history = {"acc": [], "mag": []}
    last = {"gyr": None, "acc": None, "mag": None}
    for kind, dt, value in steps:
        t += dt
        out = m.add(kind, t, (value, 0.0, 0.0))
        fresh = last[kind] is None or t > last[kind]
        if fresh:
            last[kind] = t
        if kind != "gyr":
            assert out is None
            if fresh:
                history[kind].append((t, value))
            continue
        if not fresh:
            assert out is None
            continue
        assert out.t == t
        for reading in ("acc", "mag"):
            before = [(tr, v) for tr, v in history[reading] if tr <= t]
            expected = before[-1] if before and t - before[-1][0] <= max_age else None
            got = getattr(out, reading)
            assert (got is None) == (expected is None)
            if got is not None:
                assert got.x == expected[1]


def test_stream_guards_time_and_counts_refusals():
    stream = SampleStream(max_age=0.1)
    got = []
    stream.event("gyr", 0.0, (0, 0, 0), lambda s: got.append(s) or True)
    stream.event("gyr", 0.01, (0, 0, 0), lambda s: got.append(s) or False)
    stream.restart()  # a reconnect: the next time is rebased after the previous one
    stream.event("gyr", 500.0, (0, 0, 0), lambda s: got.append(s) or True)
    assert [s.t for s in got] == pytest.approx([0.0, 0.01, 0.02])
    assert stream.flow.samples == 3 and stream.flow.drops == 1 and stream.flow.live()
    stats = stream.stats()
    assert stats["time"]["jump"] == 0 and stats["merge"]["samples"] == 3


def test_json_number_helpers():
    assert real(True) is None and real("1") is None and real(None) is None and real(10**400) is None
    assert real(3) == 3.0 and math.isnan(real(math.nan))
    assert vector3([1, 2, 3, 4]) == (1.0, 2.0, 3.0)
    assert vector3([1, 2]) is None and vector3([1, "2", 3]) is None and vector3({"x": 1}) is None
    assert nanoseconds(123) == 123 and nanoseconds(1.5e9) == 1_500_000_000
    assert nanoseconds(1.5) is None and nanoseconds(True) is None and nanoseconds(2**63) is None
    assert nanoseconds(math.nan) is None and nanoseconds("1") is None


def test_backoff_doubles_up_to_its_bound():
    b = Backoff(0.001, 0.004)
    stop = threading.Event()
    delays = []
    for _ in range(4):
        delays.append(b.delay)
        b.wait(stop)
    assert delays == [0.001, 0.002, 0.004, 0.004]
    b.reset()
    assert b.delay == 0.001
