"""StepClock: timestamps -> integration steps, faults counted, never a bad dt."""

import math

from imutrack.orientation.timebase import StepClock


def steps(clock, times):
    return [clock.step(t) for t in times]


def test_regular_stream():
    clock = StepClock()
    out = steps(clock, [0.0, 0.01, 0.02, 0.03])
    assert out[0] == 0.0 and all(math.isclose(d, 0.01) for d in out[1:])
    assert math.isclose(clock.period, 0.01)
    assert not any(clock.counters().values())


def test_repeats_and_small_backward_steps_are_dropped():
    clock = StepClock()
    out = steps(clock, [0.0, 0.01, 0.01, 0.005, 0.02])
    assert out[2] is None and out[3] is None
    assert math.isclose(out[4], 0.01)  # measured from the last accepted time, 0.01
    assert clock.counters()["repeated"] == 1 and clock.counters()["backwards"] == 1


def test_gap_is_not_integrated_over():
    clock = StepClock(nominal_period_s=0.01, max_gap_s=0.25)
    out = steps(clock, [0.0, 0.01, 5.0, 5.01])
    assert out[2] == 0.0 and math.isclose(out[3], 0.01)
    assert clock.counters()["gaps"] == 1


def test_clock_reset_resynchronises():
    clock = StepClock(nominal_period_s=0.01)
    out = steps(clock, [100.0, 100.01, 3.0, 3.01])
    assert out[2] == 0.0 and math.isclose(out[3], 0.01)
    assert clock.counters()["clock_resets"] == 1


def test_non_finite_time_is_dropped():
    clock = StepClock()
    assert steps(clock, [0.0, math.nan, math.inf, 0.01])[1:3] == [None, None]
    assert clock.counters()["bad_time"] == 2


def test_no_step_is_ever_negative_or_huge():
    import random

    rng = random.Random(3)
    clock = StepClock(nominal_period_s=0.005, max_gap_s=0.1)
    t = 0.0
    for _ in range(5000):
        t += rng.choice([0.005, 0.005, 0.0, -0.003, 0.7, -50.0, 0.004])
        dt = clock.step(t)
        assert dt is None or 0.0 <= dt <= 0.1
