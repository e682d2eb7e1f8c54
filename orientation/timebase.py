"""Timestamp faults: one vocabulary, one classifier, and the tracker's step clock.

The integrator needs dt_k = t_k - t_{k-1} > 0 and not much longer than a sample period.
Real streams break that, and every part of imutrack that looks at sample times (the
serial and phone time guard ``drivers.timestamps.TimeGuard``, log replay, the tracker's
``StepClock``) names what it finds with the same five kinds, ``FAULTS``:

* ``invalid``: the time is not finite (NaN, +-inf);
* ``repeat``: the time equals the reference (dt = 0);
* ``backward``: the time is before the reference, by at most ``jump_back_s``;
* ``gap``: a step ahead longer than ``gap_s`` (samples lost, a paused source: the time
  really elapsed);
* ``jump``: the clock itself moved: ahead by more than ``jump_ahead_s`` or back by more
  than ``jump_back_s`` (a device reset, a reconnect, a clock resynchronisation).

Anything else is ``OK``, as is the first finite time (there is no reference yet). The
reference is the caller's: its policy decides which times become the reference and what
happens to a fault (drop it, rebase the stream, or use the sample with dt = 0); bounds are
parameters of the policy, in seconds, and default to infinity (that kind never occurs).

``classify_step(t, reference, ...)`` classifies one time; ``classify_times(t, ...)``
classifies a whole array at once (vectorised), each time against the latest earlier
finite time that advanced the stream, i.e. the reference of a policy that drops what does
not advance; it gives the same kinds as ``classify_step`` applied in sequence with that
policy. ``fault_counts(counts)`` turns per-kind counts (indexed by ``Step``) into the dict
every counter reports, ``{"invalid": n, "repeat": n, "backward": n, "gap": n, "jump": n}``.

``StepClock.step(t)`` (the tracker's policy) returns the dt to integrate or None:

* first sample: dt = 0 (nothing to integrate over; its accelerometer and magnetometer can
  still initialise an estimator);
* invalid, repeat, backward: the sample is dropped (None), the time base does not move;
* jump back (by more than ``resync_s``, a clock reset): the time base moves to the new
  clock and the sample is used with dt = 0;
* gap (dt > ``max_gap_s``): the motion in between is unknown, so nothing is integrated over
  it: dt = 0 (the sample still corrects the estimate). The fusion filter treats a longer
  interval the same way offline (FusionParams.max_dt), so a log gives the same result
  replayed live and processed as a whole. A step ahead is never a jump here (it would be
  treated as a gap anyway).

The typical period is a running mean of accepted steps (seeded with the nominal period
when one is given). Times in seconds.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from enum import IntEnum

import numpy as np

__all__ = ["Step", "FAULTS", "classify_step", "classify_times", "fault_counts", "StepClock"]

_INF = math.inf


class Step(IntEnum):
    """What a sample time is relative to its reference: OK, or one of the faults."""

    OK = 0
    INVALID = 1
    REPEAT = 2
    BACKWARD = 3
    GAP = 4
    JUMP = 5


#: The fault kinds, in the order counters report them; their names are ``kind.name.lower()``.
FAULTS = (Step.INVALID, Step.REPEAT, Step.BACKWARD, Step.GAP, Step.JUMP)

# The members as plain globals: the per-sample path reads them without an Enum lookup.
_OK, _INVALID, _REPEAT, _BACKWARD, _GAP, _JUMP = Step
_isfinite = math.isfinite


def classify_step(t: float, reference: float | None, gap_s: float = _INF, jump_ahead_s: float = _INF,
                  jump_back_s: float = _INF) -> Step:
    """The kind of time ``t`` (s) against ``reference`` (s; None before the first time); bounds in s."""
    if not _isfinite(t):
        return _INVALID
    if reference is None:
        return _OK
    dt = t - reference
    if dt > 0.0:
        if dt > jump_ahead_s:
            return _JUMP
        return _GAP if dt > gap_s else _OK
    if dt == 0.0:
        return _REPEAT
    return _JUMP if -dt > jump_back_s else _BACKWARD


def classify_times(t: np.ndarray, gap_s: float = _INF, jump_ahead_s: float = _INF,
                   jump_back_s: float = _INF) -> np.ndarray:
    """Kinds (``Step`` values, int8, shape (N,)) of times ``t`` (s, shape (N,)), vectorised.

    Each time is classified against the latest earlier finite time that was later than all
    before it (a running maximum): the reference of a stream that drops repeats and
    backward steps, as replay does.
    """
    t = np.asarray(t, dtype=np.float64)
    finite = np.isfinite(t)
    latest = np.maximum.accumulate(np.where(finite, t, -np.inf)) if t.size else t
    reference = np.concatenate(([-np.inf], latest[:-1])) if t.size else t
    has_reference = reference > -np.inf
    with np.errstate(invalid="ignore"):
        dt = t - reference
    kinds = np.full(t.shape, Step.OK, dtype=np.int8)
    kinds[has_reference & (dt > gap_s)] = Step.GAP
    kinds[has_reference & (dt > jump_ahead_s)] = Step.JUMP
    kinds[dt == 0.0] = Step.REPEAT
    kinds[dt < 0.0] = Step.BACKWARD
    kinds[-dt > jump_back_s] = Step.JUMP
    kinds[~finite] = Step.INVALID
    return kinds


def fault_counts(counts: Sequence[int] | np.ndarray) -> dict[str, int]:
    """``{"invalid": n, "repeat": n, "backward": n, "gap": n, "jump": n}`` from counts indexed by Step."""
    return {kind.name.lower(): int(counts[kind]) for kind in FAULTS}


class StepClock:
    """Validates timestamps (s) of one stream and yields integration steps dt (s)."""

    __slots__ = ("max_gap_s", "resync_s", "period", "t_last", "faults")

    #: Weight of a new step in the running period estimate.
    _PERIOD_GAIN = 0.01

    def __init__(self, nominal_period_s: float | None = None, max_gap_s: float = 0.5, resync_s: float = 1.0) -> None:
        self.max_gap_s = max_gap_s
        self.resync_s = resync_s
        self.period = nominal_period_s
        self.t_last: float | None = None
        self.faults = [0] * len(Step)  # per Step kind

    def stats(self) -> dict[str, int]:
        """Fault counts by kind (see ``FAULTS``)."""
        return fault_counts(self.faults)

    def step(self, t: float) -> float | None:
        """dt (s) >= 0 to integrate the sample at time t over, or None to drop the sample."""
        t_last = self.t_last
        kind = classify_step(t, t_last, self.max_gap_s, _INF, self.resync_s)
        if kind is _OK:
            self.t_last = t
            if t_last is None:
                return 0.0
            dt = t - t_last
            period = self.period
            self.period = dt if period is None else period + self._PERIOD_GAIN * (dt - period)
            return dt
        self.faults[kind] += 1
        if kind is _GAP or kind is _JUMP:
            self.t_last = t
            return 0.0
        return None
