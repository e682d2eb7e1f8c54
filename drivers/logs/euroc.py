"""EuRoC MAV / TUM-VI ``imu0/data.csv`` with optional ground truth beside it.

IMU: ``#timestamp [ns],w_RS_S_x [rad s^-1],...,a_RS_S_x [m s^-2],...`` (rad/s, m/s^2,
specific force). Ground truth (``../state_groundtruth_estimate0/data.csv`` for EuRoC, or
``../mocap0/data.csv`` for TUM-VI): ``q_RS_w, q_RS_x, q_RS_y, q_RS_z`` = sensor-to-reference,
w first, slerped onto the IMU instants (NaN outside its span or across gaps over 2 periods).
The reference frame R is the motion-capture world frame (z up, heading arbitrary), not ENU.
Timestamps are integer ns; t = (ns - ns_0) / 1e9 with ns_0 the first IMU timestamp.
Columns are found by name (the part before ``[unit]``), so their order does not matter.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from imutrack.errors import LogFormatError
from imutrack.orientation.sample import SampleBatch

from .merge import interpolate_slerp, measured_rate
from .recording import Recording
from .table import Table, parse_table, timed

__all__ = ["read_euroc", "find_euroc_imu", "is_euroc_header"]

_GYR = ["w_RS_S_x", "w_RS_S_y", "w_RS_S_z"]
_ACC = ["a_RS_S_x", "a_RS_S_y", "a_RS_S_z"]
_QUAT = ["q_RS_w", "q_RS_x", "q_RS_y", "q_RS_z"]
_TRUTH = ("state_groundtruth_estimate0", "mocap0")


def is_euroc_header(head: str) -> bool:
    first = head.lstrip("\ufeff").split("\n", 1)[0]
    return first.startswith("#timestamp") and "w_RS_S_x" in first


def find_euroc_imu(path) -> Path | None:
    """The imu0/data.csv (recognised by its header) for a dataset, mav0 or imu0 folder, or the file itself."""
    p = Path(path)
    if p.is_file():
        return p
    for candidate in (p / "data.csv", p / "imu0" / "data.csv", p / "mav0" / "imu0" / "data.csv"):
        if candidate.is_file():
            try:
                with open(candidate, "rb") as f:
                    head = f.read(512).decode("utf-8", "replace")
            except OSError:
                continue
            if is_euroc_header(head):
                return candidate
    return None


def _read(path: Path) -> Table:
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except (OSError, UnicodeDecodeError) as exc:
        raise LogFormatError(path, f"cannot read ({exc})") from None
    table = parse_table(text, str(path))
    table.header = [h.split("[", 1)[0].strip() for h in table.header]
    return table


def read_euroc(path, *, sort: bool = False, gap_periods: float = 2.0) -> Recording:
    """Read EuRoC/TUM-VI IMU data (+ ground truth when present). ``sort``: reorder unsorted rows."""
    imu_path = find_euroc_imu(path)
    if imu_path is None:
        raise LogFormatError(path, "no imu0/data.csv found")
    imu, ns = timed(_read(imu_path), "timestamp", sort=sort, integer=True)
    if len(imu) == 0:
        raise LogFormatError(imu_path, "no data rows")
    ns0 = int(ns[0])
    t = (ns - ns0).astype(np.float64) / 1e9
    gyr = imu.vectors([imu.column(c) for c in _GYR], allow_empty=False)
    acc = imu.vectors([imu.column(c) for c in _ACC]) if _ACC[0] in imu.header else None
    notes = []
    skipped = imu.skipped
    reference = None
    frame = None
    for folder in _TRUTH:
        truth_path = imu_path.parent.parent / folder / "data.csv"
        if truth_path.is_file():
            truth, truth_ns = timed(_read(truth_path), "timestamp", sort=sort, integer=True)
            q = truth.vectors([truth.column(c) for c in _QUAT], allow_empty=False)
            t_truth = (truth_ns - ns0).astype(np.float64) / 1e9
            reference = interpolate_slerp(t, t_truth, q, gap_periods=gap_periods)
            frame = f"{folder} world frame R (z up, heading arbitrary; not ENU)"
            notes.append(f"reference from {folder}/data.csv, slerped onto IMU times")
            skipped += truth.skipped
            break
    meta = {
        "format": "euroc",
        "path": str(imu_path),
        "device": "EuRoC/TUM-VI imu0",
        "rate_hz": measured_rate(t),
        "frame": "sensor (imu0 body frame S)",
        "t0_ns": ns0,
        "notes": notes,
        "skipped_rows": skipped,
    }
    if frame:
        meta["reference_frame"] = frame
    return Recording(SampleBatch(t, gyr, acc, None), reference, None, meta, "euroc")
