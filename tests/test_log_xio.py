"""x-IMU3 GUI exports in the layouts the GUI's versions write (tests/fixtures/xio_v1.2, xio_v1.3).

Both fixtures are ``Logged Data/<device folder>/`` as the data logger writes them
(x-IMU3-Software data_logger.rs), with the headers of each API version's
``get_csv_headings``: before v1.3.0 ``X Axis (a.u.)`` and ``W Element``, from v1.3.0 ``X (a.u.)``
and ``W``; their values are the same, so both must read to the same numbers, worked out here
by hand from the files (deg/s -> rad/s, g -> m/s^2, a.u. kept, the quaternion slerped).
"""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from imutrack.drivers.logs import open_log
from imutrack.errors import LogFormatError
from support import run_imutrack
from support.xio import check_xio_values

FIXTURES = Path(__file__).parent / "fixtures"
VARIANTS = {
    "xio_v1.2": ("x-IMU3 - 0A1B-2C3D-4E5F-6071 (USB)", "x-IMU3 0A1B-2C3D-4E5F-6071 (USB)"),
    "xio_v1.3": ("x-IMU3 1A2B3C4D (UDP)", "x-IMU3 1A2B3C4D (UDP)"),
}


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_each_gui_version_read_from_its_export_folder_and_its_device_folder(variant):
    folder, device = VARIANTS[variant]
    export = FIXTURES / variant / "Logged Data"
    for path in (export, export / folder, export / folder / "Inertial.csv"):
        rec = open_log(path)
        assert rec.format == "xio"
        check_xio_values(rec, 0.02)
        assert rec.metadata["device"] == device  # from Command.json's ping, either naming


@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_a_zip_of_the_export(tmp_path, variant):
    archive = shutil.make_archive(str(tmp_path / "export"), "zip", FIXTURES / variant)
    check_xio_values(open_log(archive), 0.02)


def test_an_export_of_two_devices_names_them(tmp_path):
    for variant, (folder, _) in VARIANTS.items():
        shutil.copytree(FIXTURES / variant / "Logged Data" / folder, tmp_path / "Logged Data" / folder)
    with pytest.raises(LogFormatError, match="2 devices .*x-IMU3 - 0A1B-2C3D-4E5F-6071 \\(USB\\).*give the folder"):
        open_log(tmp_path / "Logged Data")
    check_xio_values(open_log(tmp_path / "Logged Data" / VARIANTS["xio_v1.3"][0]), 0.02)


def test_estimate_reads_the_older_export(tmp_path):
    status, _, err = run_imutrack("estimate", FIXTURES / "xio_v1.2" / "Logged Data", "-o", tmp_path / "out.csv")
    assert status == 0, err
    assert (tmp_path / "out.csv").read_text().count("\n") > 4
