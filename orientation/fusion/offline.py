"""Offline (acausal) fusion: placeholder until the forward-backward smoother lands."""

from __future__ import annotations

from .batch import run_online

__all__ = ["run_offline"]


def run_offline(t, gyr, acc, mag, params, mode):
    return run_online(t, gyr, acc, mag, params, mode)
