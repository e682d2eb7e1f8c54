"""Tuning parameters of the fusion filter: one frozen dataclass, physical units.

Every rate-dependent quantity is a time constant in seconds or a noise density, never a
per-sample gain, so one parameter set serves any sampling rate; the per-sample
coefficients are derived from these and the sample interval in ``coefficients.py``.
Angles are in degrees and angular rates in deg/s here (readable); the filter works in
radians internally.

``FusionParams.from_dict`` builds a set from plain data (a parsed JSON or TOML file, say)
and checks it: unknown keys, wrong types and values out of range are a ConfigError that
names the key. Reading files is the caller's business (the service's ``--params``).
"""

from __future__ import annotations

import difflib
import math
from dataclasses import asdict, dataclass

from imutrack.errors import ConfigError

__all__ = ["FusionParams"]


@dataclass(frozen=True)
class FusionParams:
    """Tuning of ``FusionFilter`` / ``fuse``. The defaults are the one documented set.

    Inclination (accelerometer):
        tau_acc: s, time constant of the 2nd-order Butterworth low-pass applied to the
            accelerometer in the almost-inertial frame (cut-off sqrt(2) / (2 pi tau)).
        acc_min_norm: m/s^2, readings below are "gravity-free" (zero, free fall, a
            linear-acceleration sensor) and skipped.
        acc_max_dev: m/s^2, readings whose norm differs from ``gravity`` by more are
            rejected (shocks, taps); the last accepted reading is held instead. Off by
            default: the low-pass in the almost-inertial frame already averages linear
            accelerations, while a gate that holds for long biases the inclination (on
            BROAD a 10 m/s^2 gate costs degrees in the fast-translation trials).
        gravity: m/s^2, nominal gravity for ``acc_max_dev``.
        acc_hold_time: s, how long the last accepted reading (in the almost-inertial
            frame) keeps feeding the low-pass when readings are missing.
    Heading (magnetometer):
        tau_mag: s, steady-state time constant of the heading correction (a scalar Kalman
            filter: faster while starting and after rejected readings).
        mag_soft_max_deg: deg, a rejected (disturbed) reading still pulls the heading with
            its weight times Tukey's biweight (1 - (eps / mag_soft_max)^2)^2, eps the size of
            the disturbance (relative norm change and dip change, as an angle); beyond it,
            or with 0, the reading is not used.
        mag_min_norm: uT, readings below are skipped (zero vectors).
        mag_current_tau: s, low-pass of the field norm and dip used by the detector.
        mag_ref_tau: s, adaptation time of the reference norm and dip.
        mag_norm_th: relative deviation of the norm from the reference that counts as
            a disturbance.
        mag_dip_th_deg: deg, deviation of the dip angle that counts as a disturbance.
        mag_min_undisturbed_time: s, the field must look undisturbed this long before
            it is used again.
        mag_max_rejection_time: s, a disturbance is rejected at most this long (less
            what undisturbed time has paid back), then the field is used regardless.
        mag_rejection_factor: rejection time paid back per second of undisturbed field.
        mag_new_time / mag_new_first_time: s, a new homogeneous field (constant norm and
            dip while the sensor turns faster than ``mag_new_min_gyr_dps``) is accepted
            as the reference after this long (first_time: before any reference was
            confirmed).
        mag_new_min_gyr_dps: deg/s.
    Gyroscope bias:
        bias_sigma_init_dps: deg/s, initial standard deviation (and upper bound) of the bias.
        bias_forgetting_time: s, time in which the bias standard deviation grows from 0 to
            ``bias_sigma_drift_dps`` (random-walk process noise).
        bias_sigma_drift_dps: deg/s.
        bias_sigma_motion_dps: deg/s, noise of the bias seen through the inclination
            correction during motion, for a correlation time of ``tau_acc``.
        bias_sigma_rest_dps: deg/s, noise of the low-passed rate at rest, for a
            correlation time of ``rest_tau``.
        bias_sigma_mag_dps: deg/s, noise of the vertical bias seen through the heading
            correction, for a correlation time of ``tau_mag`` (0: the magnetometer does
            not inform the bias).
        bias_clip_dps: deg/s, the estimate is clipped to +-this per axis.
        bias_motion: estimate the bias during motion (else only at rest).
    Rest detection:
        rest_tau: s, low-pass time constant for the rest detector.
        rest_min_time: s, the conditions must hold this long.
        rest_th_gyr_dps: deg/s, bound on the rate and its deviation from its low-pass.
        rest_th_acc: m/s^2, bound on the accelerometer's deviation from its low-pass.
    Offline (fuse(..., offline=True)):
        tau_mag_offline: s, longest heading time constant of the final forward and backward
            passes, which run with the smoothed (known) bias, so the gyro can bridge longer.
        offline_heading_budget_deg: deg, those passes use the heading time constant
            budget / sigma_b (sigma_b the smoothed bias deviation), in [tau_mag, tau_mag_offline].
        offline_heading_time: s, a pass that has gone this long without a heading
            correction counts its heading twice as uncertain when the passes are merged.
    Timing:
        max_dt: s, longer sample intervals are gaps: the gyro step is skipped and counted.
    """

    tau_acc: float = 3.0
    acc_min_norm: float = 2.0
    acc_max_dev: float = 1.0e6
    gravity: float = 9.81
    acc_hold_time: float = 1.0

    tau_mag: float = 20.0
    mag_soft_max_deg: float = 20.0
    mag_min_norm: float = 1.0
    mag_current_tau: float = 0.05
    mag_ref_tau: float = 20.0
    mag_norm_th: float = 0.1
    mag_dip_th_deg: float = 10.0
    mag_min_undisturbed_time: float = 0.5
    mag_max_rejection_time: float = 60.0
    mag_rejection_factor: float = 2.0
    mag_new_time: float = 20.0
    mag_new_first_time: float = 5.0
    mag_new_min_gyr_dps: float = 20.0

    bias_sigma_init_dps: float = 0.5
    bias_forgetting_time: float = 100.0
    bias_sigma_drift_dps: float = 0.1
    bias_sigma_motion_dps: float = 0.05
    bias_sigma_rest_dps: float = 0.03
    bias_sigma_mag_dps: float = 0.5
    bias_clip_dps: float = 2.0
    bias_motion: bool = True

    rest_tau: float = 0.5
    rest_min_time: float = 1.5
    rest_th_gyr_dps: float = 2.0
    rest_th_acc: float = 0.5

    tau_mag_offline: float = 45.0
    offline_heading_budget_deg: float = 2.0
    offline_heading_time: float = 20.0

    max_dt: float = 0.5

    def __post_init__(self) -> None:
        for name, value in asdict(self).items():
            if isinstance(value, bool):
                continue
            if not (math.isfinite(value) and value >= 0.0):
                raise ConfigError(f"FusionParams.{name} must be a finite number >= 0, got {value!r}")
        for name in _POSITIVE:
            if not getattr(self, name) > 0.0:
                raise ConfigError(f"FusionParams.{name} must be > 0, got {getattr(self, name)!r}")

    @classmethod
    def from_dict(cls, values: dict) -> FusionParams:
        """The parameters given by ``values`` (name -> value; missing names keep their defaults).

        The inverse of ``to_dict``. Numbers may be int or float, flags must be bool. Raises
        ConfigError naming the key: an unknown name (with the valid ones), a value of the wrong
        type, or out of range (every number finite and >= 0; time constants > 0).
        """
        if not isinstance(values, dict):
            raise ConfigError(f"FusionParams: expected a table of name = value, got {type(values).__name__}")
        kinds = {name: type(default) for name, default in asdict(cls()).items()}
        unknown = [name for name in values if name not in kinds]
        if unknown:
            name = unknown[0]
            close = difflib.get_close_matches(str(name), kinds, n=1)
            hint = f" (did you mean {close[0]}?)" if close else ""
            raise ConfigError(f"FusionParams: unknown key {name!r}{hint}; valid keys: {', '.join(kinds)}")
        checked = {}
        for name, value in values.items():
            if kinds[name] is bool:
                if not isinstance(value, bool):
                    raise ConfigError(f"FusionParams.{name} must be true or false, got {value!r}")
            else:
                if isinstance(value, bool) or not isinstance(value, (int, float)):
                    raise ConfigError(f"FusionParams.{name} must be a number, got {value!r}")
                value = float(value)
            checked[name] = value
        return cls(**checked)

    def to_dict(self) -> dict:
        """The parameters as a plain (JSON-safe) dict; ``from_dict`` reads it back."""
        return asdict(self)


#: Time constants and intervals (s) that must be strictly positive.
_POSITIVE = ("tau_acc", "tau_mag", "tau_mag_offline", "offline_heading_time",
             "mag_current_tau", "mag_ref_tau", "rest_tau", "max_dt", "bias_forgetting_time")
