"""imutrack logs as Parquet: exact round trip, metadata in key-value metadata, files written by pyarrow read."""

from __future__ import annotations

import json

import numpy as np
import pytest

from imutrack.drivers.logs import CsvLogWriter, LogFormatError, open_log, write_parquet_log
from imutrack.drivers.logs.detect import detect_format
from imutrack.orientation.sample import SampleBatch

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")

META = {"device": "WT901", "rate_hz": 200, "frame": "sensor", "notes": "bench run"}


def batch(n=50, seed=1):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.uniform(0.004, 0.006, n)) + 1 / 3
    b = SampleBatch(t, rng.normal(size=(n, 3)), rng.normal(size=(n, 3)) * 9.8, rng.normal(size=(n, 3)) * 40)
    b.acc[3] = np.nan  # missing readings
    b.mag[[5, 6]] = np.nan
    q = rng.normal(size=(n, 4))
    return b, q / np.linalg.norm(q, axis=1, keepdims=True)


def test_round_trip_is_bit_exact_and_metadata_is_key_value(tmp_path):
    b, q = batch()
    path = tmp_path / "log.parquet"
    assert write_parquet_log(path, b, q, META) == len(b)
    assert detect_format(path) == ("imutrack-parquet", path)
    rec = open_log(path)
    for name in ("t", "gyr", "acc", "mag"):
        assert getattr(rec.batch, name).tobytes() == getattr(b, name).tobytes()
    assert rec.reference.tobytes() == q.tobytes()
    assert (rec.metadata["device"], rec.metadata["rate_hz"], rec.metadata["version"]) == ("WT901", 200.0, 1)
    assert rec.metadata["notes"] == ["bench run"] and rec.metadata["missing_readings"] == 0
    # What another tool sees: the CSV log's columns, nulls for missing readings, the metadata and the units.
    table = pq.read_table(path)
    kv = {k.decode(): v.decode() for k, v in pq.read_metadata(path).metadata.items()}
    assert kv["format"] == "imutrack-log/1" and kv["rate_hz"] == "200" and kv["device"] == "WT901"
    assert kv["frame"] == "sensor"
    units = json.loads(kv["units"])
    assert units["t_s"] == "s" and units["gyr_x_rad_s"] == "rad/s" and units["mag_z_uT"] == "uT"
    assert table.column_names[:4] == ["t_s", "gyr_x_rad_s", "gyr_y_rad_s", "gyr_z_rad_s"]
    assert table.column("acc_x_m_s2").null_count == 1 and table.column("mag_y_uT").null_count == 2


def test_csv_and_parquet_logs_of_one_batch_read_the_same(tmp_path):
    b, q = batch(seed=4)
    write_parquet_log(tmp_path / "log.parquet", b, q, META)
    with CsvLogWriter(tmp_path / "log.csv", ("gyr", "acc", "mag"), META, reference=True) as w:
        w.write_batch(b, q)
    a, c = open_log(tmp_path / "log.parquet"), open_log(tmp_path / "log.csv")
    for name in ("t", "gyr", "acc", "mag"):
        assert getattr(a.batch, name).tobytes() == getattr(c.batch, name).tobytes()
    assert a.reference.tobytes() == c.reference.tobytes()


def test_a_parquet_file_written_by_pyarrow_reads(tmp_path):
    """No imutrack metadata, other numeric types, nulls and NaN, an extra text column, another column order."""
    t = np.arange(6) * 0.01
    table = pa.table({
        "label": pa.array(["a"] * 6),
        "gyr_z_rad_s": pa.array([0.5, 0.25, 0.125, 1.0, 2.0, 4.0], type=pa.float32()),
        "gyr_x_rad_s": pa.array([1, 2, 3, 4, 5, 6], type=pa.int32()),
        "gyr_y_rad_s": pa.array(np.zeros(6)),
        "t_s": pa.array(t),
        "acc_x_m_s2": pa.array([0.0, None, 0.0, np.nan, 0.0, 0.0]),
        "acc_y_m_s2": pa.array(np.zeros(6)),
        "acc_z_m_s2": pa.array([9.8] * 6),
    })
    path = tmp_path / "other.parquet"
    pq.write_table(table, path)
    rec = open_log(path)
    assert rec.batch.t.tolist() == t.tolist() and rec.batch.mag is None and rec.reference is None
    assert rec.batch.gyr[:, 0].tolist() == [1, 2, 3, 4, 5, 6] and rec.batch.gyr[:, 2].tolist()[:3] == [0.5, 0.25, 0.125]
    assert np.isnan(rec.batch.acc[[1, 3]]).all() and rec.batch.acc[2].tolist() == [0.0, 0.0, 9.8]
    assert rec.metadata["rate_hz"] == pytest.approx(100.0)  # measured: the file states none
    assert rec.metadata["missing_readings"] == 1  # the NaN; the null is simply missing
    assert any("without imutrack metadata" in note for note in rec.metadata["notes"])


def test_bad_parquet_files_are_clear_errors(tmp_path):
    pq.write_table(pa.table({"t_s": [0.0, 1.0], "gyr_x_rad_s": [0.0, 0.0]}), tmp_path / "few.parquet")
    with pytest.raises(LogFormatError, match="gyr_y_rad_s"):
        open_log(tmp_path / "few.parquet")
    pq.write_table(pa.table({"t_s": [1.0, 0.0], "gyr_x_rad_s": [0.0, 0.0], "gyr_y_rad_s": [0.0, 0.0],
                             "gyr_z_rad_s": [0.0, 0.0]}), tmp_path / "back.parquet")
    with pytest.raises(LogFormatError, match="goes backwards"):
        open_log(tmp_path / "back.parquet")
    assert open_log(tmp_path / "back.parquet", sort=True).batch.t.tolist() == [0.0, 1.0]
    (tmp_path / "cut.parquet").write_bytes((tmp_path / "few.parquet").read_bytes()[:40])
    with pytest.raises(LogFormatError, match="cut.parquet"):
        open_log(tmp_path / "cut.parquet")
    newer = pa.table({"t_s": [0.0]}).replace_schema_metadata({"format": "imutrack-log/9"})
    pq.write_table(newer, tmp_path / "newer.parquet")
    with pytest.raises(LogFormatError, match="newer"):
        open_log(tmp_path / "newer.parquet")
