"""imutrack's log as Parquet: the CSV log's columns (logtable.py), its metadata as key-value metadata.

Key-value metadata (text): ``format`` (``imutrack-log/1``), ``device``, ``protocol``, ``rate_hz``,
``frame``, ``start_time``, ``time_base``, ``notes`` (the CSV log's '#' lines), and ``units``, a JSON
object naming the unit of each column (``{"t_s": "s", "gyr_x_rad_s": "rad/s", ...}``). Missing
readings are nulls (NaN reads the same). A Parquet file written by any other tool reads too, as
long as it has the columns (any numeric type); without ``format`` its rate is measured.
"""

from __future__ import annotations

import json
import os
from datetime import datetime, timezone

import numpy as np

from imutrack.errors import LogFormatError
from imutrack.orientation.sample import SampleBatch

from .columnar import read_parquet, write_parquet
from .logtable import METADATA_KEYS, SIGNATURE, UNITS, columns_for, log_columns, parse_metadata, recording_from_columns
from .recording import Recording

__all__ = ["MAGIC", "is_parquet_head", "read_parquet_log", "write_parquet_log"]

#: The first (and last) four bytes of every Parquet file.
MAGIC = b"PAR1"
_LOG_COLUMNS = frozenset(UNITS)


def is_parquet_head(head: bytes) -> bool:
    return head.startswith(MAGIC)


def write_parquet_log(path, batch: SampleBatch, reference: np.ndarray | None = None, metadata: dict | None = None,
                      *, time_unit: str = "s") -> int:
    """Write a whole log as Parquet; returns the rows written (rows with a non-finite time or gyro
    are left out, as CsvLogWriter does). ``metadata``: values for METADATA_KEYS (others: ValueError)."""
    unknown = set(metadata or {}) - set(METADATA_KEYS)
    if unknown:
        raise ValueError(f"unknown metadata keys {sorted(unknown)} (known: {', '.join(METADATA_KEYS)})")
    sensors = ["gyr"] + [s for s, a in (("acc", batch.acc), ("mag", batch.mag)) if a is not None]
    names = columns_for(sensors, reference=reference is not None, time_unit=time_unit)
    columns, rejected = log_columns(names, batch, reference)
    meta = {"start_time": datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ"), "frame": "sensor",
            "time_base": "source clock, seconds"}
    meta.update({k: " ".join(str(v).split()) for k, v in (metadata or {}).items() if v is not None})
    kv = {"format": SIGNATURE, **{k: meta.get(k, "") for k in METADATA_KEYS},
          "units": json.dumps({c: UNITS[c] for c in names})}
    write_parquet(path, columns, kv)
    return len(batch) - rejected


def read_parquet_log(path, *, sort: bool = False) -> Recording:
    """Read an imutrack Parquet log (or any Parquet file with the log's columns)."""
    name = os.fspath(path)
    try:
        columns, nulls, kv = read_parquet(name, _LOG_COLUMNS)
    except OSError as exc:
        raise LogFormatError(name, f"cannot read ({exc.strerror or exc})") from None
    except Exception as exc:  # polars raises its own errors for a damaged file
        raise LogFormatError(name, f"unreadable Parquet file ({str(exc).splitlines()[0][:200]})") from None
    foreign = "format" not in kv
    meta = parse_metadata({k: v for k, v in kv.items() if k in METADATA_KEYS or k == "format"}, name,
                          required=False)
    if foreign:
        meta["notes"].append("Parquet without imutrack metadata: columns read by name")
    literal = {c: ~nulls[c] for c in nulls}
    return recording_from_columns(columns, meta, name, sort=sort, fmt="imutrack-parquet", literal=literal)
