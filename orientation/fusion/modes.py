"""Estimation modes: which sensors are used, and what the output orientation means."""

from __future__ import annotations

from typing import Literal, get_args

__all__ = ["MODES", "FRAMES", "Mode", "mode_flags", "resolved_mode"]

#: A requested estimation mode, as a type (for validators and type checkers), and the modes in order.
Mode = Literal["auto", "gyro", "imu", "marg"]
MODES: tuple[str, ...] = get_args(Mode)

FRAMES = {
    "gyro": "relative: gyro integration only, from the start orientation (q0, identity by "
            "default); nothing is absolute and the estimate drifts with the gyro bias",
    "imu": "earth frame with z up: inclination (roll/pitch) absolute from gravity; heading "
           "relative to the start (q0's heading, else the start heading is zero) and slowly drifting",
    "marg": "ENU (x magnetic east, y magnetic north, z up): inclination and heading absolute",
}


def mode_flags(mode: str) -> tuple[bool, bool]:
    """(use accelerometer, use magnetometer) for a requested mode; "auto" uses what arrives."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    return mode in ("auto", "imu", "marg"), mode in ("auto", "marg")


def resolved_mode(requested: str, seen_acc: bool, seen_mag: bool) -> str:
    """The effective mode: the requested one, or for "auto" the one the sensors seen so far allow."""
    if requested != "auto":
        return requested
    if seen_acc and seen_mag:
        return "marg"
    return "imu" if seen_acc else "gyro"
