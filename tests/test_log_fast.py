"""The imutrack CSV log at C speed: bulk writing equals row-by-row writing value for value, the fast reader
equals the careful one bit for bit, decimal text parses correctly rounded, irregular files fall back."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from imutrack.drivers.logs import CsvLogWriter, LogFormatError, csvlog, read_imutrack_csv
from imutrack.orientation.sample import Sample, SampleBatch, Vec3

META = {"device": "test", "rate_hz": 100, "start_time": "2026-01-01T00:00:00.000000Z"}
any_double = st.floats(width=64)  # NaN, infinities, subnormals, -0.0 included


def _careful_only(monkeypatch):
    """Make the fast reader the only one: the careful path raising proves the fast one answered."""
    def refuse(*_args, **_kwargs):
        raise AssertionError("the careful path was taken")
    monkeypatch.setattr(csvlog, "_careful_read", refuse)


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_bulk_writing_writes_the_bytes_of_row_by_row_writing(tmp_path_factory, data):
    n = data.draw(st.integers(0, 12))
    t = np.sort(data.draw(hnp.arrays(np.float64, n, elements=st.floats(-4e9, 4e9))))
    blocks = [data.draw(hnp.arrays(np.float64, (n, k), elements=any_double)) for k in (3, 3, 3, 4)]
    batch = SampleBatch(t, *blocks[:3])
    folder = tmp_path_factory.mktemp("bulk")
    for unit in ("s", "ns"):
        with CsvLogWriter(folder / f"bulk_{unit}.csv", ("gyr", "acc", "mag"), META, reference=True,
                          time_unit=unit) as w:
            w.write_batch(batch, blocks[3])
            bulk = (w.rows_written, w.rows_rejected)
        with CsvLogWriter(folder / f"rows_{unit}.csv", ("gyr", "acc", "mag"), META, reference=True,
                          time_unit=unit) as w:
            for k in range(n):
                w.write(Sample(float(t[k]), Vec3(*batch.gyr[k]), Vec3(*batch.acc[k]), Vec3(*batch.mag[k])),
                        blocks[3][k].tolist())
            rows = (w.rows_written, w.rows_rejected)
        assert bulk == rows
        # The same preamble and rows; numbers in the same value (the exponent may be spelled e-7 or e-07).
        bulk_text, rows_text = ((folder / f"{kind}_{unit}.csv").read_text() for kind in ("bulk", "rows"))
        assert bulk_text.count("\n") == rows_text.count("\n")
        assert bulk_text.split("\n")[:9] == rows_text.split("\n")[:9]  # metadata lines and header
        if rows[0]:
            a, b = (read_imutrack_csv(folder / f"{kind}_{unit}.csv") for kind in ("bulk", "rows"))
            for name in ("t", "gyr", "acc", "mag"):
                assert getattr(a.batch, name).tobytes() == getattr(b.batch, name).tobytes()
            assert a.reference.tobytes() == b.reference.tobytes()


@settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(values=hnp.arrays(np.float64, (6, 13), elements=st.floats(allow_nan=False, allow_infinity=False, width=64)))
def test_fast_reader_round_trips_every_double_and_equals_the_careful_reader(tmp_path_factory, values, monkeypatch):
    t = np.sort(values[:, 0])
    batch = SampleBatch(t, values[:, 1:4], values[:, 4:7], values[:, 7:10])
    ref = np.column_stack((values[:, 10:13], values[:, :1]))
    ref[2] = np.nan  # a missing reading
    path = tmp_path_factory.mktemp("rt") / "log.csv"
    with CsvLogWriter(path, ("gyr", "acc", "mag"), META, reference=True) as w:
        w.write_batch(batch, ref)
    careful = csvlog._careful_read(path.read_text(), str(path), False)
    with monkeypatch.context() as m:
        _careful_only(m)
        fast = read_imutrack_csv(path)
    for got in (fast, careful):
        for name in ("t", "gyr", "acc", "mag"):
            assert getattr(got.batch, name).tobytes() == getattr(batch, name).tobytes()
        assert np.isnan(got.reference[2]).all()
        np.testing.assert_array_equal(got.reference[[0, 1, 3, 4, 5]], ref[[0, 1, 3, 4, 5]])
    assert fast.metadata == careful.metadata


def _log(tmp_path, body: str, name="log.csv") -> str:
    """A log with the writer's own preamble and header, then ``body`` as given."""
    path = tmp_path / name
    with CsvLogWriter(path, ("gyr", "acc"), META):
        pass
    with open(path, "a", newline="") as f:
        f.write(body)
    return str(path)


def test_decimal_text_parses_correctly_rounded(tmp_path, monkeypatch):
    """17 and 25 significant digits, shortest reprs of random bit patterns, subnormals, underflow: each cell
    reads as Python's float() (correctly rounded) reads it."""
    rng = np.random.default_rng(3)
    x = rng.integers(0, 2**64, 3000, dtype=np.uint64).view(np.float64)
    x = np.concatenate([x[np.isfinite(x)], [5e-324, 2.2250738585072014e-308, 1.7976931348623157e308, -0.0, 0.1]])
    texts = [f"{v:.17g}" for v in x] + [f"{v:.25g}" for v in x] + [repr(float(v)) for v in x]
    texts += ["0.30000000000000004", "9007199254740993", "2.4703282292062328e-324", "1e-400"]
    texts = texts[: len(texts) // 6 * 6]
    body = "".join(f"{k},{a},{b},{c},{d},{e},{f}\n" for k, (a, b, c, d, e, f) in
                   enumerate(zip(*[iter(texts)] * 6)))
    path = _log(tmp_path, body)
    _careful_only(monkeypatch)
    rec = read_imutrack_csv(path)
    got = np.column_stack((rec.batch.gyr, rec.batch.acc)).ravel()
    want = np.array([float(s) for s in texts])
    assert got.view(np.uint64).tolist() == want.view(np.uint64).tolist()


def test_non_finite_cells_on_the_fast_path(tmp_path, monkeypatch):
    body = "0,0.1,0.2,0.3,0,0,9.8\n0.01,0.1,inf,0.3,0,0,9.8\n0.02,0.1,0.2,0.3,nan,0,9.8\n0.03,0.1,0.2,0.3,,,\n"
    _careful_only(monkeypatch)
    rec = read_imutrack_csv(_log(tmp_path, body))
    assert rec.batch.t.tolist() == [0, 0.02, 0.03]
    assert np.isnan(rec.batch.acc[1:]).all()
    # The empty reading is missing as always; only the 'nan' one is counted as a non-finite reading.
    assert rec.metadata["skipped_rows"] == 1 and rec.metadata["missing_readings"] == 1


@pytest.mark.parametrize("body, line, fragment", [
    ("0,0.1,0.2,0.3,0,0,9.8\n0.01,0.1,0.2\n0.02,0.1,0.2,0.3,0,0,9.8\n", 11, "expected 7 fields, found 3"),
    ("0,0.1,0.2,0.3,0,0,9.8\n0.01,0.1,0.2,0.3,0,0\n0.02,0.1,0.2,0.3,0,0,9.8\n", 11, "expected 7 fields, found 6"),
    ("0,0.1,0.2,0.3,0,0,9.8\n0.01,0.1,0.2,0.3,0,0,9.8,1\n", 11, "expected 7 fields, found 8"),
    ("0,0.1,0.2,0.3,0,0,9.8\n0.01,0.1,x,0.3,0,0,9.8\n0.02,0.1,0.2,0.3,0,0,9.8\n", 11, "'x' is not a number"),
    ("0.01,0.1,0.2,0.3,0,0,9.8\n0,0.1,0.2,0.3,0,0,9.8\n", 11, "goes backwards"),
    ("0,,0.2,0.3,0,0,9.8\n", 10, "empty field"),
])
def test_irregular_files_get_the_careful_readers_error(tmp_path, body, line, fragment):
    path = _log(tmp_path, body)
    with pytest.raises(LogFormatError) as info:
        read_imutrack_csv(path)
    assert info.value.line == line and fragment in str(info.value)


@pytest.mark.parametrize("body", [
    "0,0.1,0.2,0.3,0,0,9.8\n\n0.01,0.1,0.2,0.3,0,0,9.8\n",  # a blank line
    "0,0.1,0.2,0.3,0,0,9.8\r\n0.01,0.1,0.2,0.3,0,0,9.8\r\n",  # CRLF
    "0,0.1,0.2,0.3,0,0,9.8\n# a note\n0.01,0.1,0.2,0.3,0,0,9.8\n",  # a comment line
    "0,0.1,0.2,0.3,0,0,9.8\n0.01, 0.1,0.2,0.3,0,0,9.8\n",  # a space
    "0,0.1,0.2,0.3,0,0,9.8\n0.01,0.1,0.2,0.3,0,0,9.8\n0.02,0.1,0.2",  # a crash mid-row (fast path too)
])
def test_files_the_fast_path_declines_still_read(tmp_path, body):
    rec = read_imutrack_csv(_log(tmp_path, body))
    assert rec.batch.t.tolist() == [0, 0.01] and rec.batch.gyr[1].tolist() == [0.1, 0.2, 0.3]
    assert rec.metadata["skipped_rows"] == (1 if body.endswith("0.2") else 0)


def test_sort_reorders_on_the_fast_path(tmp_path, monkeypatch):
    _careful_only(monkeypatch)
    rec = read_imutrack_csv(_log(tmp_path, "0.02,2,0,0,,,\n0,0,0,0,,,\n0.01,1,0,0,,,\n"), sort=True)
    assert rec.batch.t.tolist() == [0, 0.01, 0.02] and rec.batch.gyr[:, 0].tolist() == [0, 1, 2]
    assert rec.batch.acc is not None and math.isnan(rec.batch.acc[0, 0])
