"""The simulated phone the app emulators serve: one motion read by three sensors, on one clock.

``PhoneSensors``: one motion profile read by three sensors, each its own ``SimulatedImu``
with its own rate and seed (gyro ``seed``, accelerometer ``seed + 1``, magnetometer
``seed + 2``; the accelerometer and magnetometer with a timestamp jitter of 0.2 periods so
their instants never coincide with the gyro's), on one clock: phone time t (s) = (host
monotonic time since creation) x ``speed``, so sample k of a sensor at rate r is due at
t = k / r (+ jitter). Sensor values are exactly those of ``SimulatedImu(profile, r, spec,
seed_i, jitter_s, sensors={"gyr", kind})``, so a test regenerates them independently as
ground truth. The rates are the hardware's: an app that samples slower (SensorServer's
default 5 Hz) takes a subset of these events.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from ..imu import ImuSpec, SimulatedImu
from ..profiles import Profile, make_profile

__all__ = ["PhoneSensors", "SENSOR_SEED_OFFSET", "JITTER_PERIODS", "KINDS"]

#: The phone's motion sensors: gyroscope (rad/s), accelerometer (m/s^2, with gravity), magnetometer (uT).
KINDS = ("gyr", "acc", "mag")

#: Seed of each sensor's SimulatedImu relative to the phone's seed.
SENSOR_SEED_OFFSET = {"gyr": 0, "acc": 1, "mag": 2}
#: Timestamp jitter of each sensor, in periods of its own rate.
JITTER_PERIODS = {"gyr": 0.0, "acc": 0.2, "mag": 0.2}
#: Events at one instant are sent readings first, then the gyro (the merger attaches the latest).
_ORDER = {"acc": 0, "mag": 1, "gyr": 2}
_CHUNK_S = 0.25  # s of phone time generated at once


class _Series:
    """One sensor's generated events: times (n,) s and values (n, 3), grown on demand."""

    def __init__(self, imu: SimulatedImu, kind: str) -> None:
        self.imu, self.kind = imu, kind
        self.t = np.empty(0)
        self.v = np.empty((0, 3))
        self.q = np.empty((0, 4))  # true orientation at each event

    def extend_to(self, t_end: float) -> None:
        while len(self.t) == 0 or self.t[-1] < t_end:
            batch, truth = self.imu.next_batch(max(1, round(_CHUNK_S * self.imu.rate_hz)))
            self.t = np.concatenate((self.t, batch.t))
            self.v = np.concatenate((self.v, getattr(batch, self.kind)))
            self.q = np.concatenate((self.q, truth.q))

    def between(self, t0: float | None, t1: float) -> slice:
        """Rows with t0 < t <= t1 (t0 None: from the first)."""
        start = 0 if t0 is None else int(np.searchsorted(self.t, t0, side="right"))
        return slice(start, int(np.searchsorted(self.t, t1, side="right")))


class PhoneSensors:
    """A simulated phone: gyro, accelerometer and magnetometer of one motion; see the module docstring.

    profile: a simulator.profiles name or Profile. rates in Hz. spec: ImuSpec (default
    ImuSpec()). speed: phone seconds per host second.
    """

    def __init__(self, profile: str | Profile = "random", gyro_hz: float = 200.0, acc_hz: float = 100.0,
                 mag_hz: float = 50.0, spec: ImuSpec | None = None, seed: int = 0, speed: float = 1.0) -> None:
        if not speed > 0.0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self.profile = make_profile(profile, seed=seed) if isinstance(profile, str) else profile
        self.spec = spec or ImuSpec()
        self.seed = seed
        self.speed = float(speed)
        self.rates = {"gyr": float(gyro_hz), "acc": float(acc_hz), "mag": float(mag_hz)}
        self._series = {kind: _Series(self.imu(kind), kind) for kind in self.rates}
        self._lock = threading.Lock()
        self._start = time.monotonic()

    def imu(self, kind: str) -> SimulatedImu:
        """A fresh SimulatedImu producing exactly the events of sensor ``kind`` (the ground truth)."""
        rate = self.rates[kind]
        return SimulatedImu(self.profile, rate, self.spec, self.seed + SENSOR_SEED_OFFSET[kind],
                            jitter_s=JITTER_PERIODS[kind] / rate, sensors={"gyr", kind})

    def now(self) -> float:
        """Phone time (s) now."""
        return (time.monotonic() - self._start) * self.speed

    def series(self, kind: str, t0: float | None, t1: float,
               every: int = 1) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Events of ``kind`` with t0 < t <= t1: times (n,) s, values (n, 3), true q (n, 4).

        every: only events whose index k (from the sensor's first) is a multiple of it (a
        slower sampling of the same sensor)."""
        with self._lock:
            s = self._series[kind]
            s.extend_to(t1)
            rows = s.between(t0, t1)
            start = -(-rows.start // every) * every  # the first multiple of every at or after start
            rows = slice(start, rows.stop, every)
            return s.t[rows], s.v[rows], s.q[rows]

    def events(self, t0: float | None, t1: float, kinds=KINDS, every: dict[str, int] | None = None,
               ) -> list[tuple[float, str, list]]:
        """Events of ``kinds`` with t0 < t <= t1 as (t, kind, [x, y, z]), in time order (at one
        instant accelerometer and magnetometer before the gyro). every: per kind, see ``series``."""
        out: list[tuple[float, str, list]] = []
        for kind in kinds:
            t, v, _ = self.series(kind, t0, t1, (every or {}).get(kind, 1))
            out.extend(zip(t.tolist(), [kind] * len(t), v.tolist()))
        out.sort(key=lambda e: (e[0], _ORDER[e[1]]))
        return out
