"""Each reader on a small file in its real layout, with exact expected values in imutrack units."""

from __future__ import annotations

import json
import math
import shutil
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from imutrack.drivers.logs import LogFormatError, open_log
from imutrack.drivers.logs.broad import read_broad
from imutrack.drivers.logs.detect import detect_format
from imutrack.drivers.logs.euroc import read_euroc
from imutrack.drivers.logs.phyphox import read_phyphox
from imutrack.drivers.logs.sensorlogger import read_sensorlogger
from support.xio import check_xio_values

FIXTURES = Path(__file__).parent / "fixtures"
G = 9.80665
S = math.sqrt(0.5)
NAN = np.nan


def zip_folder(folder: Path, target: Path, top: str = "export") -> Path:
    with zipfile.ZipFile(target, "w") as z:
        for p in sorted(folder.rglob("*")):
            if p.is_file():
                z.write(p, f"{top}/{p.relative_to(folder).as_posix()}")
    return target


# ---------------------------------------------------------------- EuRoC / TUM-VI


def test_euroc_imu_and_ground_truth():
    rec = read_euroc(FIXTURES / "euroc")
    b = rec.batch
    np.testing.assert_array_equal(b.t, [0.0, 0.005, 0.01, 0.015])
    assert b.gyr[0].tolist() == [-0.0006981317, 0.0195476876, 0.0767944871]
    assert b.acc[0].tolist() == [9.218251, 0.3023717083, -3.1544724167]
    assert b.mag is None
    assert rec.metadata["t0_ns"] == 1403715523912140000
    assert rec.metadata["rate_hz"] == pytest.approx(200.0)
    # Ground truth at 5 ms and 15 ms: row 0 before it (NaN), row 1 and 3 exact, row 2 slerp half way.
    assert np.isnan(rec.reference[0]).all()
    np.testing.assert_array_equal(rec.reference[1], [1.0, 0.0, 0.0, 0.0])
    half = math.radians(45.0) / 2
    np.testing.assert_allclose(rec.reference[2], [math.cos(half), 0, 0, math.sin(half)], atol=1e-15)
    np.testing.assert_allclose(rec.reference[3], [S, 0, 0, S], atol=1e-15)
    assert "not ENU" in rec.metadata["reference_frame"]


def test_euroc_paths_all_lead_to_the_same_data():
    a = read_euroc(FIXTURES / "euroc" / "mav0" / "imu0" / "data.csv")
    b = open_log(FIXTURES / "euroc" / "mav0")
    assert b.format == "euroc"
    np.testing.assert_array_equal(a.batch.gyr, b.batch.gyr)


def test_euroc_without_ground_truth(tmp_path):
    (tmp_path / "imu0").mkdir()
    shutil.copy(FIXTURES / "euroc/mav0/imu0/data.csv", tmp_path / "imu0" / "data.csv")
    rec = open_log(tmp_path / "imu0" / "data.csv")
    assert rec.reference is None and len(rec) == 4


# ---------------------------------------------------------------- Sensor Logger


def _check_android(rec):
    b = rec.batch
    np.testing.assert_allclose(b.t, [0.0, 0.01, 0.02, 0.03], rtol=0, atol=1e-15)
    # Gyroscope.csv is z, y, x: read by name.
    np.testing.assert_array_equal(b.gyr[:, 0], [0.125, 0.25, 0.375, 0.5])
    np.testing.assert_array_equal(b.gyr[:, 2], [0.5, 0.75, 1.0, 1.25])
    # TotalAcceleration at -5, 5, 15, 25 ms: each gyro instant (0..20 ms) is half way; 30 ms is after the end.
    np.testing.assert_allclose(b.acc[:3], [[0.5, 0.5, 9.75], [1.0, 1.5, 9.5], [1.5, 2.5, 9.25]], atol=1e-12)
    assert np.isnan(b.acc[3]).all()
    # Magnetometer at 0 and 20 ms: exact, half way, exact, after (NaN).
    np.testing.assert_allclose(b.mag[:3], [[20, 10, -40], [21, 10.5, -41], [22, 11, -42]], atol=1e-12)
    assert np.isnan(b.mag[3]).all()
    # Orientation qw, qx, qy, qz read by name from a file that stores them z, y, x, w.
    np.testing.assert_array_equal(rec.reference[0], [1, 0, 0, 0])
    q45 = [math.cos(math.pi / 8), 0, 0, math.sin(math.pi / 8)]
    np.testing.assert_allclose(rec.reference[1], q45, atol=1e-15)
    assert np.isnan(rec.reference[3]).all()
    assert rec.metadata["device"] == "Pixel 7"
    assert rec.metadata["t0_ns"] == 1698501144400000000
    assert rec.metadata["reference_frame"] == "ENU"


def test_sensorlogger_android_folder():
    rec = open_log(FIXTURES / "sensorlogger_android")
    assert rec.format == "sensorlogger"
    _check_android(rec)


def test_sensorlogger_zip_with_top_folder(tmp_path):
    rec = open_log(zip_folder(FIXTURES / "sensorlogger_android", tmp_path / "Recording 2023.zip"))
    _check_android(rec)


def test_sensorlogger_single_csv_reads_its_folder():
    rec = open_log(FIXTURES / "sensorlogger_android" / "Gyroscope.csv")
    _check_android(rec)


JSON_EXPORT = FIXTURES / "sensorlogger_2023-10-28_13-52-24.json"


def test_sensorlogger_json_export_reads_as_its_csv_export():
    """The JSON export (one array of records, values as strings) holds the CSV export's rows: same numbers."""
    assert detect_format(JSON_EXPORT) == ("sensorlogger", JSON_EXPORT)
    rec, csv_rec = open_log(JSON_EXPORT), open_log(FIXTURES / "sensorlogger_android")
    _check_android(rec)
    for name in ("t", "gyr", "acc", "mag"):
        np.testing.assert_array_equal(getattr(rec.batch, name), getattr(csv_rec.batch, name))
    np.testing.assert_array_equal(rec.reference, csv_rec.reference)
    assert (rec.metadata["device"], rec.metadata["platform"]) == ("Pixel 7", "android")
    assert rec.metadata["t0_ns"] == csv_rec.metadata["t0_ns"]


def test_sensorlogger_json_out_of_order_and_malformed(tmp_path):
    records = json.loads(JSON_EXPORT.read_text())
    gyro = [k for k, r in enumerate(records) if r["sensor"] == "Gyroscope"]
    records[gyro[0]], records[gyro[1]] = records[gyro[1]], records[gyro[0]]
    path = tmp_path / "export.json"
    path.write_text(json.dumps(records))
    with pytest.raises(LogFormatError, match="Gyroscope: time goes backwards"):
        open_log(path)
    np.testing.assert_array_equal(open_log(path, sort=True).batch.gyr, open_log(JSON_EXPORT).batch.gyr)
    records[gyro[0]]["x"] = "abc"
    path.write_text(json.dumps(records))
    with pytest.raises(LogFormatError, match="Gyroscope"):
        open_log(path)
    path.write_text('[{"sensor": "Gyroscope", "time": "1", "x": "0.1"')
    with pytest.raises(LogFormatError, match="export.json"):
        open_log(path, format="sensorlogger")


def _ios_export(folder: Path) -> Path:
    folder.mkdir()
    (folder / "Metadata.csv").write_text(
        "version,device name,recording time,platform,appVersion,device id,sensors,sampleRateMs\n"
        '3,"iPhone 13, work",2023-10-28_13-52-24,ios,1.27.0,X,Accelerometer|Gravity|Gyroscope,10\n'
    )
    (folder / "Gyroscope.csv").write_text(
        "time,seconds_elapsed,z,y,x\n1000000000,0.0,0.0,0.0,0.5\n1010000000,0.01,0.0,0.0,0.5\n"
    )
    # iOS (not standardised): flat and still, gravity reads -1 g on z; user acceleration adds on.
    (folder / "Accelerometer.csv").write_text(
        "time,seconds_elapsed,z,y,x\n1000000000,0.0,-0.5,0.0,0.25\n1010000000,0.01,0.5,0.0,0.25\n"
    )
    (folder / "Gravity.csv").write_text(
        "time,seconds_elapsed,z,y,x\n1000000000,0.0,-9.80665,0.0,0.0\n1010000000,0.01,-9.80665,0.0,0.0\n"
    )
    return folder


def test_sensorlogger_ios_sums_user_and_gravity_and_flips_sign(tmp_path):
    rec = open_log(_ios_export(tmp_path / "ios"))
    np.testing.assert_allclose(rec.batch.acc, [[-0.25, 0.0, 9.80665 + 0.5], [-0.25, 0.0, 9.80665 - 0.5]])
    assert rec.metadata["device"] == "iPhone 13, work"
    assert rec.batch.mag is None and rec.reference is None


def test_sensorlogger_ios_standardised_keeps_sign(tmp_path):
    rec = read_sensorlogger(_ios_export(tmp_path / "ios"), standardised=True)
    np.testing.assert_allclose(rec.batch.acc[:, 2], [-9.80665 - 0.5, -9.80665 + 0.5])


# ---------------------------------------------------------------- phyphox

PHY_ROWS = [
    # time s, gyro x y z (deg/s), acc x y z (m/s^2), mag x y z (uT)
    (0.0, 90.0, -45.0, 180.0, 0.0, 0.0, 9.81, 20.0, 0.0, -40.0),
    (0.01, 0.0, 7.314666669e-3, 0.0, 1.0, -1.0, 9.5, 21.0, 1.0, -41.0),
    (0.02, -90.0, 45.0, -180.0, 0.5, 0.25, 10.0, 22.0, 2.0, -42.0),
]
DIALECTS = [(",", "."), ("\t", "."), (";", "."), ("\t", ","), (";", ",")]


def _phyphox_file(names, rows, sep, dec) -> str:
    def num(v):
        return f"{v:.9E}".replace(".", dec)

    header = sep.join(f'"{n}"' for n in names)
    return header + "\n" + "".join(sep.join(num(v) for v in r) + "\n" for r in rows)


def _phyphox_export(folder: Path, sep: str, dec: str) -> Path:
    (folder / "meta").mkdir(parents=True)
    gyr = ["Time (s)", "Gyroscope x (deg/s)", "Gyroscope y (deg/s)", "Gyroscope z (deg/s)"]
    acc = ["Time (s)", "Acceleration x (m/s^2)", "Acceleration y (m/s^2)", "Acceleration z (m/s^2)"]
    mag = ["Time (s)", "Magnetic field x (µT)", "Magnetic field y (µT)", "Magnetic field z (µT)"]
    (folder / "Gyroscope.csv").write_text(_phyphox_file(gyr, [r[0:4] for r in PHY_ROWS], sep, dec), encoding="utf-8")
    (folder / "Accelerometer.csv").write_text(
        _phyphox_file(acc, [(r[0], *r[4:7]) for r in PHY_ROWS], sep, dec), encoding="utf-8"
    )
    (folder / "Magnetometer.csv").write_text(
        _phyphox_file(mag, [(r[0], *r[7:10]) for r in PHY_ROWS], sep, dec), encoding="utf-8"
    )
    (folder / "meta" / "device.csv").write_text(
        sep.join(['"property"', '"value"']) + "\n" + f'"deviceBrand"{sep}"Google"\n"deviceModel"{sep}"Pixel 7"\n'
    )
    (folder / "meta" / "time.csv").write_text(
        sep.join(['"event"', '"experiment time"', '"system time"']) + "\n"
        + sep.join(['"START"', "0", "1698501144.400".replace(".", dec)]) + "\n"
    )
    return folder


@pytest.mark.parametrize(
    "sep,dec", DIALECTS, ids=["comma", "tab", "semicolon", "tab-decimal-comma", "semicolon-decimal-comma"]
)
def test_phyphox_every_dialect(tmp_path, sep, dec):
    rec = open_log(zip_folder(_phyphox_export(tmp_path / "exp", sep, dec), tmp_path / "exp.zip"))
    assert rec.format == "phyphox"
    d = math.pi / 180
    np.testing.assert_array_equal(rec.batch.t, [0.0, 0.01, 0.02])
    np.testing.assert_allclose(
        rec.batch.gyr, [[90 * d, -45 * d, 180 * d], [0, 7.314666669e-3 * d, 0], [-90 * d, 45 * d, -180 * d]], rtol=1e-15
    )
    np.testing.assert_array_equal(rec.batch.acc, [r[4:7] for r in PHY_ROWS])
    np.testing.assert_array_equal(rec.batch.mag, [r[7:10] for r in PHY_ROWS])
    assert rec.metadata["device"] == "Google Pixel 7"


def test_phyphox_single_raw_data_csv_in_rad_s():
    rec = open_log(FIXTURES / "phyphox" / "Raw Data.csv")
    assert rec.format == "phyphox"
    np.testing.assert_array_equal(rec.batch.gyr[0], [7.314666669e-3, -0.125, 0.25])
    np.testing.assert_array_equal(rec.batch.t, [0.0, 0.01, 0.02])
    assert rec.batch.acc is None and rec.batch.mag is None


def test_phyphox_acceleration_in_g(tmp_path):
    f = tmp_path / "Raw Data.csv"
    f.write_text(
        '"Time (s)","Gyroscope x (rad/s)","Gyroscope y (rad/s)","Gyroscope z (rad/s)",'
        '"Acceleration x (g)","Acceleration y (g)","Acceleration z (g)"\n0,0,0,0,0,0.5,1\n'
    )
    rec = read_phyphox(f)
    np.testing.assert_array_equal(rec.batch.acc, [[0.0, 0.5 * G, G]])


# ---------------------------------------------------------------- x-IMU3


def test_xio_gui_export():
    rec = open_log(FIXTURES / "xio")
    assert rec.format == "xio"
    check_xio_values(rec, 0.0025)


def test_xio_zip_and_single_file(tmp_path):
    a = open_log(zip_folder(FIXTURES / "xio", tmp_path / "x.zip"))
    b = open_log(FIXTURES / "xio" / "Inertial.csv")
    np.testing.assert_array_equal(a.batch.gyr, b.batch.gyr)
    np.testing.assert_array_equal(a.batch.mag, b.batch.mag)


# ---------------------------------------------------------------- BROAD


def _broad_arrays(n=5, rate=285.7142857142857):
    rng = np.random.default_rng(1)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[0] = np.nan
    return {
        "imu_gyr": rng.normal(size=(n, 3)),
        "imu_acc": rng.normal(size=(n, 3)) + [0, 0, 9.81],
        "imu_mag": rng.normal(size=(n, 3)) * 40,
        "opt_quat": q,
        "opt_pos": rng.normal(size=(n, 3)),
        "movement": np.arange(n) % 2 == 1,
    }, rate


def _check_broad(rec, arrays, rate):
    n = len(arrays["imu_gyr"])
    np.testing.assert_array_equal(rec.batch.t, np.arange(n) / rate)
    np.testing.assert_array_equal(rec.batch.gyr, arrays["imu_gyr"])
    np.testing.assert_array_equal(rec.batch.acc, arrays["imu_acc"])
    np.testing.assert_array_equal(rec.batch.mag, arrays["imu_mag"])
    np.testing.assert_array_equal(rec.reference, arrays["opt_quat"])
    np.testing.assert_array_equal(rec.reference_valid, arrays["movement"])
    assert rec.metadata["rate_hz"] == rate


def test_broad_hdf5(tmp_path):
    h5py = pytest.importorskip("h5py")
    arrays, rate = _broad_arrays()
    path = tmp_path / "trial.hdf5"
    with h5py.File(path, "w") as f:
        for k, v in arrays.items():
            f[k] = v
        f.attrs["sampling_rate"] = rate
    rec = open_log(path)
    assert rec.format == "broad"
    _check_broad(rec, arrays, rate)


@pytest.mark.parametrize("transposed", [False, True])
def test_broad_mat(tmp_path, transposed):
    scipy_io = pytest.importorskip("scipy.io")
    arrays, rate = _broad_arrays()
    stored = {k: (v.T if transposed and v.ndim == 2 else v) for k, v in arrays.items()}
    path = tmp_path / "trial.mat"
    scipy_io.savemat(path, {**stored, "sampling_rate": rate})
    _check_broad(read_broad(path), arrays, rate)


def test_broad_missing_dependency_names_the_extra(tmp_path, monkeypatch):
    from imutrack.drivers.logs import MissingDependencyError

    path = tmp_path / "t.hdf5"
    path.write_bytes(b"\x89HDF\r\n\x1a\n" + bytes(64))
    monkeypatch.setitem(sys.modules, "h5py", None)  # makes "import h5py" fail
    with pytest.raises(MissingDependencyError, match=r"pip install 'imutrack\[h5\]'"):
        read_broad(path)


def test_real_broad_trial(broad_trials):
    pytest.importorskip("h5py")
    path = next(p for p in broad_trials if p.suffix == ".hdf5")
    rec = open_log(path)
    n = len(rec)
    assert n > 10000
    assert rec.batch.gyr.shape == rec.batch.acc.shape == rec.batch.mag.shape == (n, 3)
    assert rec.reference.shape == (n, 4) and rec.reference_valid.shape == (n,)
    assert rec.metadata["rate_hz"] == pytest.approx(285.714, abs=0.01)
    assert np.diff(rec.batch.t) == pytest.approx(1 / 285.7142857142857)
    known = np.isfinite(rec.reference).all(axis=1)
    assert known.mean() > 0.5
    np.testing.assert_allclose(np.linalg.norm(rec.reference[known], axis=1), 1.0, atol=1e-6)
    # Still at the start: the accelerometer reads about +1 g (specific force, m/s^2).
    assert np.linalg.norm(rec.batch.acc[:50].mean(axis=0)) == pytest.approx(9.81, abs=0.3)


def test_broad_matlab_v73_hdf5_with_user_block(tmp_path):
    """MATLAB -v7.3 files are HDF5 after a 512-byte text header, with arrays stored transposed."""
    h5py = pytest.importorskip("h5py")
    arrays, rate = _broad_arrays()
    path = tmp_path / "trial_v73.bin"
    with h5py.File(path, "w", userblock_size=512) as f:
        for k, v in arrays.items():
            f[k] = v.T if v.ndim == 2 else v.astype(np.uint8)[None, :]
        f["sampling_rate"] = np.array([[rate]])
    with open(path, "r+b") as f:
        f.write(b"MATLAB 7.3 MAT-file, Platform: GLNXA64, Created on: Sat Dec 12 08:00:00 2026 HDF5 schema 1.00 .")
    rec = open_log(path)
    assert rec.format == "broad"
    _check_broad(rec, arrays, rate)
