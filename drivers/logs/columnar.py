"""Tables of numeric columns to and from bytes at C speed: CSV rows and Parquet files, through polars.

polars is imported on first use (the command line starts without it). It parses decimal text
correctly rounded (so a float written with its shortest repr reads back bit for bit) and writes
floats in their shortest round-trip form; NaN is written as an empty CSV field / a Parquet null, and
both read back as NaN.
"""

from __future__ import annotations

import io
import os
from typing import Any

import numpy as np

__all__ = ["csv_rows", "read_csv_rows", "write_parquet", "read_parquet", "CsvParseError"]


class CsvParseError(ValueError):
    """The text is not plain numbers in the expected shape (the caller then finds and names the problem)."""


def _frame(columns: dict[str, np.ndarray]) -> Any:
    import polars as pl

    # NaN -> null (an empty CSV field, a Parquet null), as each column is built.
    return pl.DataFrame([pl.Series(name, np.asarray(values), nan_to_null=True) for name, values in columns.items()])


def csv_rows(columns: dict[str, np.ndarray]) -> bytes:
    """The rows of ``columns`` (equal lengths) as CSV text without a header: shortest round-trip
    floats, integers as integers, NaN as an empty field, every row ending in a newline."""
    if not columns or len(next(iter(columns.values()))) == 0:
        return b""
    out = io.BytesIO()
    _frame(columns).write_csv(out, include_header=False, line_terminator="\n")
    return out.getvalue()


def read_csv_rows(data: str | bytes, header: list[str], skip_lines: int,
                  integer: frozenset[str] = frozenset()) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Parse ``data`` (the bytes, or a file's path) after its first ``skip_lines`` lines and the header
    line: plain numbers, ``len(header)`` fields a row, empty fields allowed; no quoting, no comments.
    Returns ({name: float64 (or int64 for ``integer`` names) array}, {name: bool array where the field
    was empty}); CsvParseError otherwise."""
    import polars as pl

    schema = {c: (pl.Int64 if c in integer else pl.Float64) for c in header}
    try:
        frame = pl.read_csv(data, has_header=True, skip_rows=skip_lines, schema=schema, quote_char=None,
                            raise_if_empty=False)
    except (pl.exceptions.PolarsError, ValueError) as exc:
        raise CsvParseError(str(exc).split("\n", 1)[0]) from None
    empty = {c: frame[c].is_null().to_numpy() for c in header if frame[c].null_count()}
    values = {}
    for c in header:
        s = frame[c]
        values[c] = s.to_numpy() if c in integer else s.fill_null(np.nan).to_numpy()
    return values, empty


def write_parquet(path, columns: dict[str, np.ndarray], metadata: dict[str, str]) -> None:
    """Write ``columns`` to a Parquet file with ``metadata`` as its key-value metadata (NaN -> null)."""
    # lz4: about as small as zstd on these numbers and several times faster to read back.
    _frame(columns).write_parquet(os.fspath(path), metadata=dict(metadata), statistics=False, compression="lz4")


def read_parquet(path, wanted: frozenset[str] | None = None
                 ) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], dict[str, str]]:
    """({name: numeric column as float64, or int64 for integer columns}, {name: null mask}, key-value metadata).

    Only the columns named in ``wanted`` (all if None) are read; those that are not numbers (text,
    dates) are left out."""
    import polars as pl

    name = os.fspath(path)
    columns = None if wanted is None else [c for c in pl.read_parquet_schema(name) if c in wanted]
    frame = pl.read_parquet(name, columns=columns)
    meta = pl.read_parquet_metadata(name)
    values, nulls = {}, {}
    for c in frame.columns:
        s = frame[c]
        if s.dtype.is_integer():
            values[c] = s.to_numpy() if not s.null_count() else s.cast(pl.Float64).fill_null(np.nan).to_numpy()
        elif s.dtype.is_float():
            values[c] = s.cast(pl.Float64).fill_null(np.nan).to_numpy()
        else:
            continue
        if s.null_count():
            nulls[c] = s.is_null().to_numpy()
    return values, nulls, {str(k): str(v) for k, v in meta.items()}
