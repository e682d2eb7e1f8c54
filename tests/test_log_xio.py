"""x-IMU3 GUI exports in the layouts the GUI's versions write (tests/fixtures/xio_v1.2, xio_v1.3).

Both fixtures are ``Logged Data/<device folder>/`` as the data logger writes them
(x-IMU3-Software data_logger.rs), with the headers of each API version's
``get_csv_headings``: before v1.3.0 ``X Axis (a.u.)`` and ``W Element``, from v1.3.0 ``X (a.u.)``
and ``W``; their values are the same, so both must read to the same numbers, worked out here
by hand from the files (deg/s -> rad/s, g -> m/s^2, a.u. kept, the quaternion slerped).
"""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from imutrack.drivers.logs import open_log
from imutrack.errors import LogFormatError
from support import run_imutrack

FIXTURES = Path(__file__).parent / "fixtures"
G = 9.80665
S = math.sqrt(0.5)
VARIANTS = {
    "xio_v1.2": ("x-IMU3 - 0A1B-2C3D-4E5F-6071 (USB)", "x-IMU3 0A1B-2C3D-4E5F-6071 (USB)"),
    "xio_v1.3": ("x-IMU3 1A2B3C4D (UDP)", "x-IMU3 1A2B3C4D (UDP)"),
}


def check_values(rec):
    b = rec.batch
    np.testing.assert_allclose(b.t, [0.0, 0.02, 0.04, 0.06], atol=1e-15)
    np.testing.assert_allclose(b.gyr[0], [math.pi / 2, -math.pi / 4, math.pi], rtol=1e-15)
    np.testing.assert_allclose(b.gyr[3], np.radians([1.0, 2.0, 3.0]), rtol=1e-15)
    np.testing.assert_allclose(b.acc[1], [0.5 * G, -0.5 * G, G], rtol=1e-15)
    np.testing.assert_allclose(b.acc[2], [0.0, 0.25 * G, -G], rtol=1e-15)
    # magnetometer (a.u., kept) at 0 and 40 ms: exact, half way, exact, after the end
    np.testing.assert_allclose(b.mag[:3], [[0.25, 0.5, -0.75], [0.5, 0.25, -1.0], [0.75, 0.0, -1.25]])
    assert np.isnan(b.mag[3]).all()
    assert any("a.u." in note for note in rec.metadata["notes"])
    # quaternion at 20 and 60 ms: before (NaN), identity, half way to 180 deg about x, exact
    assert np.isnan(rec.reference[0]).all()
    np.testing.assert_array_equal(rec.reference[1], [1, 0, 0, 0])
    np.testing.assert_allclose(rec.reference[2], [S, S, 0, 0], atol=1e-15)
    np.testing.assert_array_equal(rec.reference[3], [0, 1, 0, 0])


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_each_gui_version_read_from_its_export_folder_and_its_device_folder(variant):
    folder, device = VARIANTS[variant]
    export = FIXTURES / variant / "Logged Data"
    for path in (export, export / folder, export / folder / "Inertial.csv"):
        rec = open_log(path)
        assert rec.format == "xio"
        check_values(rec)
        assert rec.metadata["device"] == device  # from Command.json's ping, either naming


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a_zip_of_the_export(tmp_path, variant):
    archive = shutil.make_archive(str(tmp_path / "export"), "zip", FIXTURES / variant)
    check_values(open_log(archive))


def test_an_export_of_two_devices_names_them(tmp_path):
    for variant, (folder, _) in VARIANTS.items():
        shutil.copytree(FIXTURES / variant / "Logged Data" / folder, tmp_path / "Logged Data" / folder)
    with pytest.raises(LogFormatError, match="2 devices .*x-IMU3 - 0A1B-2C3D-4E5F-6071 \\(USB\\).*give the folder"):
        open_log(tmp_path / "Logged Data")
    check_values(open_log(tmp_path / "Logged Data" / VARIANTS["xio_v1.3"][0]))


def test_estimate_reads_the_older_export(tmp_path):
    status, _, err = run_imutrack("estimate", FIXTURES / "xio_v1.2" / "Logged Data", "-o", tmp_path / "out.csv")
    assert status == 0, err
    assert (tmp_path / "out.csv").read_text().count("\n") > 4
