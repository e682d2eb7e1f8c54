"""Derived coefficients: FusionParams (documented units) -> the flat ``c`` sequence of step.py.

The first block of ``c`` holds the parameters in internal units (rad, rad/s); the block
that depends on the sample interval (filter coefficients, Kalman noises) starts at zero
and is filled by ``step.refresh`` at the first step and whenever the interval changes.
Coefficients are never part of the saved state: they are rebuilt from the parameters and
the interval recorded in the state.
"""

from __future__ import annotations

import math

from . import step as _step
from .modes import mode_flags
from .params import FusionParams

__all__ = ["coefficients"]


def coefficients(params: FusionParams, mode: str) -> list[float]:
    """The ``c`` list for step.py (length step.N_COEF), interval-dependent part zero."""
    use_acc, use_mag = mode_flags(mode)
    rad = math.radians
    values = {
        "use_acc": float(use_acc),
        "use_mag": float(use_mag),
        "tau_acc": params.tau_acc,
        "acc_min_norm": params.acc_min_norm,
        "acc_max_dev": params.acc_max_dev,
        "gravity": params.gravity,
        "acc_hold_time": params.acc_hold_time,
        "tau_mag": params.tau_mag,
        "mag_soft_max": rad(params.mag_soft_max_deg),
        "mag_min_norm": params.mag_min_norm,
        "mag_current_tau": params.mag_current_tau,
        "mag_ref_tau": params.mag_ref_tau,
        "mag_norm_th": params.mag_norm_th,
        "mag_dip_th": rad(params.mag_dip_th_deg),
        "mag_min_undisturbed_time": params.mag_min_undisturbed_time,
        "mag_max_rejection_time": params.mag_max_rejection_time,
        "mag_rejection_factor": params.mag_rejection_factor,
        "mag_new_time": params.mag_new_time,
        "mag_new_first_time": params.mag_new_first_time,
        "mag_new_min_gyr": rad(params.mag_new_min_gyr_dps),
        "bias_sigma_init": rad(params.bias_sigma_init_dps),
        "bias_forgetting_time": params.bias_forgetting_time,
        "bias_sigma_drift": rad(params.bias_sigma_drift_dps),
        "bias_sigma_motion": rad(params.bias_sigma_motion_dps),
        "bias_sigma_rest": rad(params.bias_sigma_rest_dps),
        "bias_sigma_mag": rad(params.bias_sigma_mag_dps),
        "bias_clip": rad(params.bias_clip_dps),
        "bias_motion": float(params.bias_motion),
        "rest_tau": params.rest_tau,
        "rest_min_time": params.rest_min_time,
        "rest_th_gyr": rad(params.rest_th_gyr_dps),
        "rest_th_acc": params.rest_th_acc,
        "max_dt": params.max_dt,
    }
    return [float(values.get(name, 0.0)) for name in _step.COEF_FIELDS]
