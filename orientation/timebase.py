"""From sample timestamps to integration steps, refusing the steps that would be wrong.

The integrator needs dt_k = t_k - t_{k-1} > 0 and not much longer than a sample
period. Real streams break that: timestamps repeat (dt = 0), go backwards (out of
order packets, clock resynchronisation) or jump ahead (lost samples, a paused
source). ``StepClock.step(t)`` returns the dt to integrate or None, and counts
every fault by kind so it can be reported:

* first sample: dt = 0 (nothing to integrate over; its accelerometer and
  magnetometer can still initialise an estimator);
* non-finite t: the sample is dropped (None);
* repeat (dt = 0) and small backward step: the sample is dropped (None), the time
  base does not move;
* backward jump larger than ``resync_s`` (a clock reset): the time base is moved to
  the new clock and the sample used with dt = 0;
* gap (dt > ``max_gap_s``): samples were lost and the motion in between is unknown,
  so nothing is integrated over it: dt = 0 (the sample still corrects the estimate).
  The fusion filter treats a longer interval the same way offline (FusionParams.max_dt),
  so a log gives the same result replayed live and processed as a whole.

The typical period is a running mean of accepted steps (seeded with the nominal
period when one is given). Times in seconds.
"""

from __future__ import annotations

import math

__all__ = ["StepClock"]


class StepClock:
    """Validates timestamps (s) of one stream and yields integration steps dt (s)."""

    __slots__ = ("max_gap_s", "resync_s", "period", "t_last", "repeats", "backwards", "gaps", "resyncs", "bad_times")

    #: Weight of a new step in the running period estimate.
    _PERIOD_GAIN = 0.01

    def __init__(self, nominal_period_s: float | None = None, max_gap_s: float = 0.5, resync_s: float = 1.0) -> None:
        self.max_gap_s = max_gap_s
        self.resync_s = resync_s
        self.period = nominal_period_s
        self.t_last: float | None = None
        self.repeats = self.backwards = self.gaps = self.resyncs = self.bad_times = 0

    def counters(self) -> dict[str, int]:
        """Fault counts by kind."""
        return {
            "repeated": self.repeats,
            "backwards": self.backwards,
            "gaps": self.gaps,
            "clock_resets": self.resyncs,
            "bad_time": self.bad_times,
        }

    def step(self, t: float) -> float | None:
        """dt (s) >= 0 to integrate the sample at time t over, or None to drop the sample."""
        if not math.isfinite(t):
            self.bad_times += 1
            return None
        if self.t_last is None:
            self.t_last = t
            return 0.0
        dt = t - self.t_last
        if dt <= 0.0:
            if dt == 0.0:
                self.repeats += 1
                return None
            if -dt < self.resync_s:
                self.backwards += 1
                return None
            self.resyncs += 1
            self.t_last = t
            return 0.0
        self.t_last = t
        if dt > self.max_gap_s:
            self.gaps += 1
            return 0.0
        self.period = dt if self.period is None else self.period + self._PERIOD_GAIN * (dt - self.period)
        return dt
