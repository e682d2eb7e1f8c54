"""Driver-side time: counter unwrapping, host-clock smoothing of batched arrivals, the guard."""

import numpy as np
import pytest

from imutrack.drivers.timestamps import (
    DEFAULT_PERIOD,
    CounterUnwrapper,
    HostClock,
    TimeGuard,
)


def test_counter_unwrapper_adds_the_modulus_at_each_wrap():
    u = CounterUnwrapper(2**32)
    raw = [2**32 - 10, 2**32 - 1, 5, 2**31, 2**32 - 3, 7]
    assert [u.unwrap(r) for r in raw] == [2**32 - 10, 2**32 - 1, 2**32 + 5, 2**32 + 2**31, 2**33 - 3, 2**33 + 7]


def test_counter_unwrapper_leaves_small_backward_steps_for_the_guard():
    u = CounterUnwrapper(1000)
    assert [u.unwrap(r) for r in (500, 400, 450)] == [500, 400, 450]
    u.reset()
    assert u.unwrap(10) == 10


def ftdi_arrivals(rate_hz, seconds, drift_ppm=0.0, latency_timer=0.016, seed=0):
    """True sample times and the (n_completed, arrival time) chunks an FTDI adapter delivers."""
    rng = np.random.default_rng(seed)
    period = (1.0 + drift_ppm * 1e-6) / rate_hz
    t_true = 10.0 + period * np.arange(int(seconds * rate_hz))
    chunks = []
    boundary = 10.0 + latency_timer
    done = 0
    while done < len(t_true):
        n = int(np.searchsorted(t_true, boundary, side="right")) - done
        if n > 0:
            chunks.append((n, boundary + rng.uniform(0.0, 0.002)))  # host scheduling latency
            done += n
        boundary += latency_timer
    return t_true, chunks


@pytest.mark.parametrize("nominal", [None, 100.0])
def test_host_clock_removes_batching_jitter_and_follows_drift(nominal):
    t_true, chunks = ftdi_arrivals(100.0, 60.0, drift_ppm=3000.0)  # the device runs 0.3 % slow
    clock = HostClock(nominal)
    stamped = np.array([t for n, h in chunks for t in clock.stamp(n, h)])
    raw = np.array([h for n, h in chunks for _ in range(n)])
    assert len(stamped) == len(t_true)
    assert np.all(np.diff(stamped) > 0)
    steady = slice(len(t_true) // 10, None)  # after the first few seconds of fitting
    raw_jitter = np.std(np.diff(raw)[steady])
    jitter = np.std(np.diff(stamped)[steady])
    assert raw_jitter > 4e-3 and jitter < raw_jitter / 20
    assert clock.period == pytest.approx(1.003 / 100.0, rel=5e-4)
    # arrivals are up to 18 ms late; the lower envelope puts the stamps within 3 ms of the truth
    assert np.max((raw - t_true)[steady]) > 0.012
    assert np.all(np.abs(stamped - t_true)[steady] < 3e-3)


def test_host_clock_first_chunk_is_spaced_by_the_nominal_or_default_period():
    assert HostClock(50.0).stamp(3, 1.0) == pytest.approx([0.96, 0.98, 1.0])
    assert HostClock().stamp(2, 1.0) == pytest.approx([1.0 - DEFAULT_PERIOD, 1.0])
    assert HostClock().stamp(0, 1.0) == []


def test_host_clock_never_steps_back_even_when_arrivals_do():
    clock = HostClock(100.0)
    times = clock.stamp(5, 1.0) + clock.stamp(5, 0.5) + clock.stamp(1, 0.6)
    assert all(b > a for a, b in zip(times, times[1:]))


def test_guard_passes_a_regular_stream_unchanged():
    g = TimeGuard()
    ts = [1.0 + 0.01 * k for k in range(100)]
    assert [g.check(t) for t in ts] == ts
    assert g.period == pytest.approx(0.01)
    assert g.stats()["gap"] == g.stats()["repeat"] == g.stats()["backward"] == 0


def test_guard_drops_repeats_counts_gaps_rebases_backward_and_huge_jumps():
    g = TimeGuard(max_dt=1.0)
    raw = [0.00, 0.01, 0.02, 0.02, 0.03, 0.08, 0.09, 0.05, 0.06, 500.0, 500.01]
    out = [g.check(t) for t in raw]
    assert out[3] is None  # repeat dropped
    kept = [t for t in out if t is not None]
    dts = np.diff(kept)
    assert np.all(dts > 0) and np.all(dts <= 0.05 + 1e-12)  # the real gap of 0.05 s passes
    assert g.stats() == {"invalid": 0, "repeat": 1, "backward": 1, "gap": 1, "jump": 1, "period_s": pytest.approx(0.01)}
    assert kept[-1] - kept[-2] == pytest.approx(0.01)  # after a rebase the stream runs at its own pace


def test_guard_rebase_next_continues_one_period_later_without_counting():
    g = TimeGuard()
    for t in (5.0, 5.01, 5.02):
        g.check(t)
    g.rebase_next()
    assert g.check(0.5) == pytest.approx(5.03)
    assert g.check(0.51) == pytest.approx(5.04)
    assert g.stats()["jump"] == g.stats()["backward"] == 0


def test_guard_period_recovers_from_a_wrong_first_step():
    """A first dt taken inside a USB batch (far too short) must not make every later step a 'gap'."""
    guard = TimeGuard()
    times = [0.0, 0.0004] + [0.0004 + 0.005 * k for k in range(1, 400)]
    for t in times:
        assert guard.check(t) is not None
    assert guard.stats()["gap"] <= TimeGuard.GAP_RUN_RESET
    assert abs(guard.period - 0.005) < 1e-4
    with_rate = TimeGuard(nominal_period=0.005)
    for t in times:
        with_rate.check(t)
    assert with_rate.stats()["gap"] == 0
