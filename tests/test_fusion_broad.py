"""Regression guard on a recorded BROAD trial (skipped when the data is absent).

BROAD: D. Laidig, M. Caruso, A. Cereatti, T. Seel, Data 6(7), 2021, CC BY 4.0.
"""

from __future__ import annotations

import numpy as np
import pytest

from imutrack.orientation.fusion import fuse
from imutrack.orientation.metrics import error_angles, rmse_deg
from imutrack.orientation.sample import SampleBatch
from support import BROAD

TRIAL = BROAD / "05_undisturbed_slow_rotation_with_breaks_B.hdf5"


@pytest.fixture(scope="module")
def trial():
    if not TRIAL.exists():
        pytest.skip(f"BROAD trial not found at {TRIAL}")
    h5py = pytest.importorskip("h5py")
    with h5py.File(TRIAL, "r") as h:
        rate = float(h.attrs["sampling_rate"])
        gyr, acc, mag = (np.asarray(h[k], dtype=np.float64) for k in ("imu_gyr", "imu_acc", "imu_mag"))
        ref = np.asarray(h["opt_quat"], dtype=np.float64)
        movement = np.asarray(h["movement"], dtype=bool)
    return SampleBatch(np.arange(len(gyr)) / rate, gyr, acc, mag), ref, movement


@pytest.mark.parametrize("offline", [False, True])
def test_marg_error_on_a_broad_trial(trial, offline):
    batch, ref, movement = trial
    r = fuse(batch, offline=offline)
    assert r.mode == "marg"
    assert rmse_deg(error_angles(r.q, ref).total, movement) < 5.0


def test_imu_inclination_on_a_broad_trial(trial):
    batch, ref, movement = trial
    r = fuse(SampleBatch(batch.t, batch.gyr, batch.acc), mode="imu")
    assert rmse_deg(error_angles(r.q, ref).inclination, movement) < 2.0
