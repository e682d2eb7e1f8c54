"""Per-sensor phone events -> Samples: the gyroscope drives, the others are attached.

A phone app reports each sensor as its own event stream (its own instants and rate).
``SensorMerger.add(kind, t, xyz)`` takes one event, kind "gyr" (rad/s), "acc" (specific
force, m/s^2) or "mag" (uT), t in seconds on the phone's clock (any origin, the same
for all three streams), and returns a Sample for every gyro event:

    Sample(t_gyro, gyr, acc, mag)

where acc (mag) is the latest accelerometer (magnetometer) event received so far if
|t_gyro - t_acc| <= ``max_age`` seconds, else None (a stale reading is worse than none).
"Latest received" is the latest in arrival order, so feed events in time order (the
sources sort what arrives together, e.g. one HTTP batch, by time, readings at the same
instant before the gyro).

Dropped and counted, never raised:

* non-finite time or value (NaN, inf): ``nonfinite``;
* an event not later than the previous one of its own stream (a repeat, or out of
  order): ``out_of_order``;
* except when two events in a row (in order with each other) are both more than
  ``restart_s`` seconds behind: that stream's clock restarted (the app restarted its
  experiment, the phone rebooted), so the stream starts again from the second
  (``restarts``) instead of dropping everything that follows; a single stray old event is
  just dropped.

Units are not converted here: each source converts its app's units first.
"""

from __future__ import annotations

import math

from imutrack.orientation.sample import Sample, Vec3

__all__ = ["SensorMerger", "KINDS"]

#: The event kinds, with their units: gyro rad/s, accelerometer m/s^2, magnetometer uT.
KINDS = ("gyr", "acc", "mag")


class SensorMerger:
    """Streaming merger of gyro/acc/mag events into Samples (see the module docstring).

    max_age: s, the largest |t_gyro - t_reading| at which an acc/mag reading is attached.
    restart_s: s, a step back larger than this restarts a stream instead of being dropped.
    """

    def __init__(self, max_age: float = 0.1, restart_s: float = 1.0) -> None:
        if not (math.isfinite(max_age) and max_age > 0.0):
            raise ValueError(f"max_age must be a positive number of seconds, got {max_age!r}")
        if not (math.isfinite(restart_s) and restart_s > 0.0):
            raise ValueError(f"restart_s must be a positive number of seconds, got {restart_s!r}")
        self.max_age = float(max_age)
        self.restart_s = float(restart_s)
        self.events = dict.fromkeys(KINDS, 0)
        self.nonfinite = 0
        self.out_of_order = 0
        self.restarts = 0
        self.samples = 0
        self.without_acc = 0
        self.without_mag = 0
        self.reset()

    def reset(self) -> None:
        """Forget the streams (a new connection or session); the counters are kept."""
        self._last_t: dict[str, float | None] = dict.fromkeys(KINDS)
        self._latest: dict[str, tuple[float, Vec3] | None] = {"acc": None, "mag": None}
        self._behind: dict[str, float | None] = dict.fromkeys(KINDS)  # a first event far behind

    def add(self, kind: str, t: float, xyz) -> Sample | None:
        """One event: kind in KINDS, t (s), xyz three numbers; a Sample for an accepted gyro event."""
        if kind not in KINDS:
            raise ValueError(f"unknown sensor kind {kind!r}; expected one of {', '.join(KINDS)}")
        x, y, z = xyz
        if not (math.isfinite(t) and math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
            self.nonfinite += 1
            return None
        last = self._last_t[kind]
        if last is not None and t <= last:
            if not self._confirms_restart(kind, t, last):
                self.out_of_order += 1
                return None
            self.restarts += 1
            if kind != "gyr":
                self._latest[kind] = None
        self._behind[kind] = None
        self._last_t[kind] = t
        self.events[kind] += 1
        v = Vec3(float(x), float(y), float(z))
        if kind != "gyr":
            self._latest[kind] = (t, v)
            return None
        acc = self._reading("acc", t)
        mag = self._reading("mag", t)
        self.samples += 1
        if acc is None:
            self.without_acc += 1
        if mag is None:
            self.without_mag += 1
        return Sample(float(t), v, acc, mag)

    def _confirms_restart(self, kind: str, t: float, last: float) -> bool:
        """True for the second of two events in order, both more than restart_s behind ``last``."""
        if last - t <= self.restart_s:
            return False
        behind = self._behind[kind]
        self._behind[kind] = t
        return behind is not None and behind < t <= behind + self.restart_s

    def _reading(self, kind: str, t: float) -> Vec3 | None:
        latest = self._latest[kind]
        if latest is None or abs(t - latest[0]) > self.max_age:
            return None
        return latest[1]

    def stats(self) -> dict:
        """Counters as a JSON-serialisable dict."""
        return {
            "events": dict(self.events),
            "samples": self.samples,
            "without_acc": self.without_acc,
            "without_mag": self.without_mag,
            "nonfinite": self.nonfinite,
            "out_of_order": self.out_of_order,
            "restarts": self.restarts,
            "max_age_s": self.max_age,
        }
