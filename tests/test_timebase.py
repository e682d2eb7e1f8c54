"""The timestamp-fault classifier (scalar and vectorised agree), and StepClock: timestamps ->
integration steps, faults counted, never a bad dt."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from imutrack.orientation.timebase import FAULTS, Step, StepClock, classify_step, classify_times, fault_counts


def steps(clock, times):
    return [clock.step(t) for t in times]


def test_regular_stream():
    clock = StepClock()
    out = steps(clock, [0.0, 0.01, 0.02, 0.03])
    assert out[0] == 0.0 and all(math.isclose(d, 0.01) for d in out[1:])
    assert math.isclose(clock.period, 0.01)
    assert not any(clock.stats().values())


def test_repeats_and_small_backward_steps_are_dropped():
    clock = StepClock()
    out = steps(clock, [0.0, 0.01, 0.01, 0.005, 0.02])
    assert out[2] is None and out[3] is None
    assert math.isclose(out[4], 0.01)  # measured from the last accepted time, 0.01
    assert clock.stats()["repeat"] == 1 and clock.stats()["backward"] == 1


def test_gap_is_not_integrated_over():
    clock = StepClock(nominal_period_s=0.01, max_gap_s=0.25)
    out = steps(clock, [0.0, 0.01, 5.0, 5.01])
    assert out[2] == 0.0 and math.isclose(out[3], 0.01)
    assert clock.stats()["gap"] == 1


def test_clock_reset_resynchronises():
    clock = StepClock(nominal_period_s=0.01)
    out = steps(clock, [100.0, 100.01, 3.0, 3.01])
    assert out[2] == 0.0 and math.isclose(out[3], 0.01)
    assert clock.stats()["jump"] == 1


def test_non_finite_time_is_dropped():
    clock = StepClock()
    assert steps(clock, [0.0, math.nan, math.inf, 0.01])[1:3] == [None, None]
    assert clock.stats()["invalid"] == 2


def test_no_step_is_ever_negative_or_huge():
    import random

    rng = random.Random(3)
    clock = StepClock(nominal_period_s=0.005, max_gap_s=0.1)
    t = 0.0
    for _ in range(5000):
        t += rng.choice([0.005, 0.005, 0.0, -0.003, 0.7, -50.0, 0.004])
        dt = clock.step(t)
        assert dt is None or 0.0 <= dt <= 0.1


# -- the one fault classifier ------------------------------------------------------------

#: Steps (s) a stream takes from its previous time: regular, repeat, small and large steps
#: back, gaps, jumps ahead; and times that are not finite.
STEP_CHOICES = [0.01, 0.01, 0.01, 0.0, -0.004, -0.05, -3.0, 0.07, 0.4, 2.5, 100.0, math.nan, math.inf, -math.inf]


def time_sequences():
    """Sample times built from STEP_CHOICES (a non-finite time does not move the running time)."""

    def build(start, steps):
        t, out = start, []
        for step in steps:
            if math.isfinite(step):
                t += step
                out.append(t)
            else:
                out.append(step)
        return out

    return st.builds(build, st.floats(-1e3, 1e3), st.lists(st.sampled_from(STEP_CHOICES), max_size=60))


def scalar_kinds(times, **bounds):
    """classify_step in sequence, with the reference of a stream that drops what does not advance."""
    reference, kinds = None, []
    for t in times:
        kinds.append(classify_step(t, reference, **bounds))
        if math.isfinite(t) and (reference is None or t > reference):
            reference = t
    return kinds


@settings(max_examples=300, deadline=None)
@given(times=time_sequences(), gap_s=st.sampled_from([math.inf, 0.05, 0.3]),
       jump_ahead_s=st.sampled_from([math.inf, 1.0, 50.0]), jump_back_s=st.sampled_from([math.inf, 0.02, 1.0]))
def test_vectorised_and_scalar_classifiers_agree(times, gap_s, jump_ahead_s, jump_back_s):
    bounds = dict(gap_s=gap_s, jump_ahead_s=jump_ahead_s, jump_back_s=jump_back_s)
    vectorised = classify_times(np.array(times, dtype=float), **bounds)
    assert vectorised.dtype == np.int8 and vectorised.shape == (len(times),)
    assert vectorised.tolist() == [int(k) for k in scalar_kinds(times, **bounds)]


def test_each_kind_by_hand():
    t = [5.0, math.nan, 5.01, 5.01, 5.0, 3.0, 5.02, 5.5, 20.0, 20.01, math.inf]
    expected = [Step.OK, Step.INVALID, Step.OK, Step.REPEAT, Step.BACKWARD, Step.JUMP, Step.OK, Step.GAP,
                Step.JUMP, Step.OK, Step.INVALID]
    bounds = dict(gap_s=0.1, jump_ahead_s=10.0, jump_back_s=1.0)
    assert classify_times(np.array(t), **bounds).tolist() == [int(k) for k in expected]
    assert scalar_kinds(t, **bounds) == expected
    assert classify_times(np.array([])).shape == (0,)
    counts = np.bincount(classify_times(np.array(t), **bounds), minlength=len(Step))
    assert fault_counts(counts) == {"invalid": 2, "repeat": 1, "backward": 1, "gap": 1, "jump": 2}


def test_every_counter_speaks_the_one_vocabulary():
    """StepClock, the drivers' TimeGuard and replay report the same kinds under the same names."""
    from imutrack.drivers.logs import Recording
    from imutrack.drivers.replay import ReplaySource
    from imutrack.drivers.timestamps import TimeGuard
    from imutrack.orientation.sample import SampleBatch

    names = [kind.name.lower() for kind in FAULTS]
    assert names == ["invalid", "repeat", "backward", "gap", "jump"]
    t = [0.0, 0.01, 0.01, 0.005, 0.02, math.nan, 0.03]  # a repeat, a step back, an invalid time
    clock, guard = StepClock(), TimeGuard()
    for x in t:
        clock.step(x)
        guard.check(x)
    gyr = np.zeros((len(t), 3))
    replay = ReplaySource(Recording(SampleBatch(np.array(t), gyr, None, None), format="test"), speed="max")
    expected = {"invalid": 1, "repeat": 1, "backward": 1, "gap": 0, "jump": 0}
    assert clock.stats() == expected
    assert {k: v for k, v in guard.stats().items() if k != "period_s"} == expected
    assert {k: v for k, v in replay.status()["time"].items() if k != "period_s"} == expected
