"""imutrack's own log format: CSV with '#' metadata lines, written crash-safely.

Layout (readable by numpy.loadtxt(comments='#', delimiter=','), pandas.read_csv(comment='#')
and spreadsheets)::

    # format: imutrack-log/1
    # device: WT901
    # protocol: witmotion
    # rate_hz: 200
    # frame: sensor
    # start_time: 2026-12-12T08:00:00.000000Z
    # time_base: source clock, seconds
    # notes:
    t_s,gyr_x_rad_s,gyr_y_rad_s,gyr_z_rad_s,acc_x_m_s2,acc_y_m_s2,acc_z_m_s2,mag_x_uT,mag_y_uT,mag_z_uT
    0.005,0.01,-0.002,0.0,0.1,0.0,9.81,20.1,5.0,-40.2

The eight metadata lines are always present (a value may be empty), so the header is
always line 9. Columns: time ``t_s`` (seconds, written with repr precision so a round trip is bit exact)
or ``t_ns`` (integer nanoseconds); gyro always; acc and mag only when the source has them;
optionally ``ref_qw,ref_qx,ref_qy,ref_qz`` (reference orientation w, x, y, z, sensor-to-earth,
e.g. simulator truth). An empty field is a missing reading. Every row ends in a newline.

Crash safety of CsvLogWriter: rows are formatted completely in memory, then written and
fsync'ed together every ``flush_interval_s`` seconds or ``flush_rows`` rows (checked on each
write). After kill -9 the file holds every row flushed so far plus at most one partial last
line, which readers drop and count, and which the writer truncates when it reopens the file
to append. ``close()`` may be called from a SIGTERM/SIGINT handler or a ``finally``, also while
a flush is under way (it then lets that flush finish the job).
"""

from __future__ import annotations

import math
import os
import time
import warnings
from collections.abc import Callable, Iterable
from datetime import datetime, timezone

import numpy as np

from imutrack.errors import LogFormatError
from imutrack.orientation.sample import Sample, SampleBatch

from .merge import measured_rate
from .recording import Recording
from .table import parse_table, timed

__all__ = ["FORMAT", "VERSION", "METADATA_LINES", "HEADER_LINE", "CsvLogWriter", "columns_for", "read_imutrack_csv",
           "is_imutrack_csv"]

FORMAT = "imutrack-log"
VERSION = 1
_SIGNATURE = f"# format: {FORMAT}/"
_GYR = ["gyr_x_rad_s", "gyr_y_rad_s", "gyr_z_rad_s"]
_ACC = ["acc_x_m_s2", "acc_y_m_s2", "acc_z_m_s2"]
_MAG = ["mag_x_uT", "mag_y_uT", "mag_z_uT"]
_REF = ["ref_qw", "ref_qx", "ref_qy", "ref_qz"]
_METADATA_KEYS = ("device", "protocol", "rate_hz", "frame", "start_time", "time_base", "notes")
#: Lines before the header row, always the same: numpy.loadtxt(path, delimiter=",", skiprows=HEADER_LINE)
#: reads the numbers of a log without missing readings; genfromtxt(skip_header=METADATA_LINES, names=True) any log.
METADATA_LINES = 1 + len(_METADATA_KEYS)
HEADER_LINE = METADATA_LINES + 1


def columns_for(sensors: Iterable[str], *, reference: bool = False, time_unit: str = "s") -> list[str]:
    """Header names for a source delivering ``sensors`` (a subset of "gyr", "acc", "mag")."""
    sensors = set(sensors)
    unknown = sensors - {"gyr", "acc", "mag"}
    if unknown or "gyr" not in sensors:
        raise ValueError(f"sensors must include 'gyr' and only 'gyr', 'acc', 'mag'; got {sorted(sensors)}")
    if time_unit not in ("s", "ns"):
        raise ValueError("time_unit must be 's' or 'ns'")
    cols = ["t_s" if time_unit == "s" else "t_ns"] + _GYR
    cols += _ACC if "acc" in sensors else []
    cols += _MAG if "mag" in sensors else []
    return cols + (_REF if reference else [])


def _utc_now_iso() -> str:
    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%S.%fZ")


def _one_line(value) -> str:
    return " ".join(str(value).split())


def _fields(v, n: int) -> list[str]:
    """repr-precision fields of a vector; all empty if it is None or has a non-finite component."""
    if v is None:
        return [""] * n
    values = [float(x) for x in v]
    return [repr(x) for x in values] if all(map(math.isfinite, values)) else [""] * n


def _truncate_partial_line(fd: int) -> int:
    """Cut an unterminated last line off the file open as ``fd``; return the remaining size."""
    size = os.fstat(fd).st_size
    if size == 0:
        return 0
    chunk = min(size, 1 << 16)
    tail = os.pread(fd, chunk, size - chunk)
    while not tail.endswith(b"\n"):
        cut = tail.rfind(b"\n")
        if cut >= 0 or chunk == size:
            keep = size - chunk + cut + 1
            os.ftruncate(fd, keep)
            os.fsync(fd)
            return keep
        chunk = min(size, chunk * 4)
        tail = os.pread(fd, chunk, size - chunk)
    return size


class CsvLogWriter:
    """Append Samples to an imutrack CSV log.

    ``sensors``: which of "gyr", "acc", "mag" get columns. ``metadata``: optional values for
    device, protocol, rate_hz, frame, start_time (ISO-8601 UTC; default now), time_base, notes;
    other keys are a ValueError. ``reference``: add the ref_q* columns. ``time_unit``: "s" (exact) or "ns" (rounded).
    An existing file is appended to if its header matches (else ValueError); a partial
    last line in it is truncated first. A file this writer created (``created``) is removed
    again when its header cannot be written (a full disk): no empty file is left behind.
    ``rows_kept`` counts the rows known to be on disk (written and fsynced). A sample with a
    non-finite time or gyro value is not written (it would make the log unreadable) and is
    counted in ``rows_rejected``; an acc/mag/reference vector with a non-finite component is
    written as missing (empty fields).
    """

    def __init__(
        self,
        path,
        sensors: Iterable[str] = ("gyr", "acc", "mag"),
        metadata: dict | None = None,
        *,
        reference: bool = False,
        time_unit: str = "s",
        flush_interval_s: float = 0.5,
        flush_rows: int = 1000,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        unknown = set(metadata or {}) - set(_METADATA_KEYS)
        if unknown:
            raise ValueError(f"unknown metadata keys {sorted(unknown)} (known: {', '.join(_METADATA_KEYS)})")
        self.path = os.fspath(path)
        self.columns = columns_for(sensors, reference=reference, time_unit=time_unit)
        self._has_acc = "acc_x_m_s2" in self.columns
        self._has_mag = "mag_x_uT" in self.columns
        self._reference = reference
        self._ns = time_unit == "ns"
        self.flush_interval_s = float(flush_interval_s)
        self.flush_rows = int(flush_rows)
        self._clock = clock
        # (bytes of the file known to be on disk, rows not yet known to be): one attribute, so a
        # single assignment updates both and an interruption anywhere leaves them consistent.
        self._state: tuple[int, list[str]] = (0, [])
        self._in_flush = False
        self._close_requested = False
        self.rows_written = 0
        self.rows_rejected = 0
        self.rows_kept = 0
        self._header_pending = 0  # 1 while the first buffered chunk is the header, not a row
        header = ",".join(self.columns) + "\n"
        flags = os.O_RDWR | os.O_CREAT | os.O_APPEND
        try:
            fd = os.open(self.path, flags | os.O_EXCL, 0o644)
            self.created = True
        except FileExistsError:
            fd = os.open(self.path, flags, 0o644)
            self.created = False
        self._fd: int | None = fd
        try:
            existing = _truncate_partial_line(fd)
            self._state = (existing, [])
            if existing:
                self._check_header(fd, header)
            else:
                meta = {"start_time": _utc_now_iso(), "frame": "sensor", "time_base": "source clock, seconds"}
                meta.update({k: v for k, v in (metadata or {}).items() if v is not None})
                lines = [f"{_SIGNATURE}{VERSION}\n"]
                lines += [f"# {k}: {_one_line(meta.get(k, ''))}\n" for k in _METADATA_KEYS]
                self._state[1].append("".join(lines) + header)
                self._header_pending = 1
                self.flush()
        except BaseException:
            os.close(fd)
            self._fd = None
            if self.created:
                os.unlink(self.path)
            raise
        self._last_flush = self._clock()

    def _check_header(self, fd: int, header: str) -> None:
        head = os.pread(fd, 1 << 16, 0).decode("utf-8", "replace")
        lines = head.split("\n")
        if not lines[0].startswith(_SIGNATURE):
            raise ValueError(f"{self.path}: exists and is not an imutrack log; not appending")
        found = next((ln for ln in lines if ln and not ln.startswith("#")), None)
        if found is not None and found + "\n" != header:
            raise ValueError(f"{self.path}: existing columns {found!r} differ from {header.strip()!r}; not appending")
        if found is None:
            self._state[1].append(header)
            self._header_pending = 1

    @property
    def closed(self) -> bool:
        return self._fd is None

    def write(self, sample: Sample, reference=None) -> None:
        """Buffer one sample (and its reference quaternion w, x, y, z, if the log has ref columns)."""
        if self._fd is None:
            raise ValueError("write to a closed CsvLogWriter")
        if not (math.isfinite(sample.t) and all(map(math.isfinite, sample.gyr))):
            self.rows_rejected += 1
            return
        t = str(int(round(sample.t * 1e9))) if self._ns else repr(float(sample.t))
        parts = [t] + _fields(sample.gyr, 3)
        if self._has_acc:
            parts += _fields(sample.acc, 3)
        if self._has_mag:
            parts += _fields(sample.mag, 3)
        if self._reference:
            parts += _fields(reference, 4)
        rows = self._state[1]
        rows.append(",".join(parts) + "\n")  # one append: the buffer only ever holds whole rows
        self.rows_written += 1
        if len(rows) >= self.flush_rows or self._clock() - self._last_flush >= self.flush_interval_s:
            self.flush()

    def write_batch(self, batch: SampleBatch, reference: np.ndarray | None = None) -> None:
        """Buffer every row of a batch (reference: (N, 4) or None)."""
        refs = reference.tolist() if reference is not None else [None] * len(batch)
        for sample, ref in zip(batch.samples(), refs):
            self.write(sample, ref)

    def flush(self) -> None:
        """Write the buffered rows and fsync. A call re-entered from a signal handler returns at once.

        How much is already written is taken from the file size, not from os.write's return
        value, so a flush interrupted anywhere (KeyboardInterrupt, SystemExit from a handler)
        neither loses nor repeats bytes when the next flush or close() resumes it.
        """
        if self._fd is None or self._in_flush:
            return
        self._in_flush = True
        try:
            base, rows = self._state
            k = len(rows)
            data = "".join(rows[:k]).encode()
            try:
                while (done := os.fstat(self._fd).st_size - base) < len(data):
                    os.write(self._fd, data[done:])
                os.fsync(self._fd)
            except OSError:  # a full disk: keep the whole rows that made it, and say so
                self._keep_whole_rows(base, rows[:k])
                raise
            self._state = (base + len(data), rows[k:])
            self.rows_kept += k - self._header_pending
            self._header_pending = 0
            self._last_flush = self._clock()
        finally:
            self._in_flush = False
            if self._close_requested:
                self._close_requested = False
                self.close()

    def _keep_whole_rows(self, base: int, rows: list[str]) -> None:
        """After a failed write: cut the file back to the last whole row written, count those rows
        as kept and drop them from the buffer (the rest stays buffered for a later flush)."""
        assert self._fd is not None
        try:
            done = os.fstat(self._fd).st_size - base
            whole, size = 0, 0
            for row in rows:
                length = len(row.encode())
                if size + length > done:
                    break
                whole, size = whole + 1, size + length
            os.ftruncate(self._fd, base + size)
            os.fsync(self._fd)
        except OSError:
            return  # the file is as it is; rows_kept stays what is known
        if whole:
            self.rows_kept += whole - self._header_pending
            self._header_pending = 0
        self._state = (base + size, self._state[1][whole:])

    def close(self) -> None:
        """Flush and close; idempotent, safe from a signal handler or finally block."""
        if self._fd is None:
            return
        if self._in_flush:
            self._close_requested = True
            return
        try:
            self.flush()
        finally:
            fd, self._fd = self._fd, None
            if fd is not None:
                os.close(fd)

    def __enter__(self) -> CsvLogWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def is_imutrack_csv(head: str) -> bool:
    """Whether text starting with ``head`` is an imutrack log."""
    return head.lstrip("\ufeff").startswith(_SIGNATURE)


def _metadata(lines: list[str], name: str) -> dict:
    meta: dict = {}
    for line in lines:
        key, sep, value = line[1:].partition(":")
        if sep:
            meta[key.strip()] = value.strip()
    fmt = meta.pop("format", "")
    if not fmt.startswith(f"{FORMAT}/"):
        raise LogFormatError(name, f"not an imutrack log (first line must start with '{_SIGNATURE}')", 1)
    try:
        meta["version"] = int(fmt.split("/", 1)[1])
    except ValueError:
        raise LogFormatError(name, f"bad format version in '{fmt}'", 1) from None
    if meta["version"] > VERSION:
        raise LogFormatError(name, f"format version {meta['version']} is newer than this reader ({VERSION})", 1)
    meta = {k: v for k, v in meta.items() if v != ""}
    meta["notes"] = [meta["notes"]] if "notes" in meta else []
    if "rate_hz" in meta:
        try:
            rate = float(meta["rate_hz"])
        except ValueError:
            rate = math.nan
        if not (math.isfinite(rate) and rate > 0.0):
            raise LogFormatError(name, f"rate_hz '{meta['rate_hz']}' is not a positive number of Hz")
        meta["rate_hz"] = rate
    return meta


#: Letters of 'nan' and 'inf', which numpy's parser takes but the format forbids. Any other
#: stray character stops that parser early, which the row count then reveals.
_FORBIDDEN_LETTERS = ("n", "N", "i", "I")


def _fast_rows(text: str) -> tuple[list[str], list[str], np.ndarray] | None:
    """(metadata lines, header, (N, C) floats) parsed at C speed, or None to take the careful path.

    Only a log as CsvLogWriter writes it, timed in seconds, qualifies (integer t_ns needs
    exact int64 parsing): the eight metadata lines, the header,
    rows of plain numbers (empty fields for missing readings) ending in a newline, time
    never decreasing and gyro finite. Anything else (a partial last row, text, 'nan',
    unsorted time) goes to parse_table, which names the file and line of the problem.
    """
    lines = text.split("\n", METADATA_LINES + 1)
    if len(lines) <= METADATA_LINES + 1 or not text.endswith("\n") or "\r" in text:
        return None
    metadata, header, body = lines[:METADATA_LINES], lines[METADATA_LINES].split(","), lines[-1]
    if header[0] != "t_s" or not all(m.startswith("#") for m in metadata) or any(c in body for c in _FORBIDDEN_LETTERS):
        return None
    # Missing readings are empty fields; numpy's parser wants a number in every field.
    if ",," in body or ",\n" in body:
        body = body.replace(",,", ",nan,").replace(",,", ",nan,").replace(",\n", ",nan\n")
    rows_count = body.count("\n")
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)  # older numpy warns where it stops early
            values = np.fromstring(body.replace("\n", ","), dtype=np.float64, sep=",")
    except ValueError:  # newer numpy raises there
        return None
    if values.size != rows_count * len(header):  # a row of the wrong length, or text
        return None
    rows = values.reshape(rows_count, len(header))
    if not np.all(np.isfinite(rows[:, :4])) or np.any(np.diff(rows[:, 0]) < 0):
        return None
    return metadata, header, rows


def read_imutrack_csv(path, *, sort: bool = False) -> Recording:
    """Read an imutrack CSV log. Unsorted time is an error unless ``sort=True`` (stable reorder)."""
    name = os.fspath(path)
    try:
        with open(name, "rb") as f:
            text = f.read().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise LogFormatError(name, f"cannot read ({exc})") from None
    fast = _fast_rows(text)
    if fast is not None:
        metadata_lines, header, rows = fast
        reordered, skipped = False, 0

        def column(j: int, allow_empty: bool) -> np.ndarray:
            return rows[:, j]

    else:
        table = parse_table(text, name, metadata_prefix="#", strict_last_line=True)
        metadata_lines, header, skipped = table.metadata_lines, table.header, table.skipped
        time_column = "t_s" if "t_s" in header else "t_ns" if "t_ns" in header else None
        if time_column is None:
            raise LogFormatError(name, "missing time column 't_s' or 't_ns'")
        table, _ = timed(table, time_column, sort=sort, integer=time_column == "t_ns")
        reordered = table.reordered

        def column(j: int, allow_empty: bool) -> np.ndarray:
            return table.ints(j) if header[j] == "t_ns" else table.floats(j, allow_empty=allow_empty)

    meta = _metadata(metadata_lines, name)
    if "t_s" in header:
        t = column(header.index("t_s"), False)
    elif "t_ns" in header:
        ns = column(header.index("t_ns"), False).astype(np.int64)
        t = (ns - ns[0]).astype(np.float64) / 1e9 if len(ns) else np.zeros(0)
        meta["t0_ns"] = int(ns[0]) if len(ns) else None
    else:
        raise LogFormatError(name, "missing time column 't_s' or 't_ns'")
    if reordered:
        meta["notes"].append("rows reordered by time (sort=True)")

    def group(cols, required=False):
        present = [c in header for c in cols]
        if not any(present) and not required:
            return None
        missing = [c for c, p in zip(cols, present) if not p]
        if missing:
            raise LogFormatError(name, f"missing column(s) {', '.join(missing)}")
        return np.stack([column(header.index(c), not required) for c in cols], axis=1)

    gyr = group(_GYR, required=True)
    batch = SampleBatch(t, gyr, group(_ACC), group(_MAG))
    ref = group(_REF)
    meta.update(path=name, skipped_rows=skipped, format="imutrack-csv")
    meta.setdefault("device", "")
    meta.setdefault("frame", "sensor")
    meta.setdefault("notes", [])
    if "rate_hz" not in meta:
        meta["rate_hz"] = measured_rate(t)
    if ref is not None:
        meta.setdefault("reference_frame", "ENU")
    if skipped:
        meta["notes"].append(f"dropped {skipped} partial last row")
    return Recording(batch, ref, None, meta, "imutrack-csv")
