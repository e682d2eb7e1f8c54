"""Fixtures shared by the whole suite.

Helpers that are not fixtures (waiting, the installed command, servers, browsers, synthetic
data) live in the ``support`` package beside this file; no test module imports another.
"""

from __future__ import annotations

from pathlib import Path

import pytest

from support import BROAD


@pytest.fixture(scope="session")
def broad_trials() -> list[Path]:
    """Every BROAD trial file (HDF5 and MATLAB v5), sorted by name; the test is skipped without them."""
    trials = sorted(p for p in BROAD.glob("*") if p.suffix in (".hdf5", ".mat"))
    if not trials:
        pytest.skip(f"BROAD recordings not present at {BROAD}")
    return trials


@pytest.fixture
def mosquitto(tmp_path):
    """A real mosquitto broker on a free 127.0.0.1 port, with a config file of its own, stopped after
    the test (support.mqtt.Mosquitto); skipped, saying why, where mosquitto is not installed."""
    from support.mqtt import MISSING, Mosquitto

    if MISSING:
        pytest.skip(MISSING)
    with Mosquitto(tmp_path) as broker:
        yield broker
