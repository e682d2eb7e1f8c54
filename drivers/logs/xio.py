"""x-io x-IMU3 GUI CSV exports: a folder (or zip) with Inertial.csv, Magnetometer.csv, Quaternion.csv.

The GUI's data logger (x-IMU3-Software, ``x-IMU3-API/Rust/src/data_logger.rs``) writes
``DESTINATION/NAME/<device>/`` with one folder per device, named from the device's ping
response: ``x-IMU3 - F7E4-5410-EC7B-D7E7 (USB)`` in older versions, ``x-IMU3 673B204B (UDP)``
in newer ones; each holds a CSV per data message and ``Command.json``. Given the export
folder (``NAME``), a device's folder, a zip of either, or one of its CSVs, the reader reads
the device folder holding ``Inertial.csv`` (an export of several devices must name one).
The headers are each message's ``get_csv_headings`` (``data_messages/*_message.rs``); they
changed at API v1.3.0 (commit f6d8cb2f "Rename data message arguments"), and both are read:

* ``Inertial.csv`` (both): ``Timestamp (us),Gyroscope X (deg/s),...,Accelerometer X (g),...``:
  deg/s -> rad/s, g -> m/s^2 (x 9.80665; specific force, +1 g up at rest).
* ``Magnetometer.csv``: ``Timestamp (us),X (a.u.),Y (a.u.),Z (a.u.)`` (v1.3 on),
  ``X Axis (a.u.),...`` (before). uT, Gauss (x 100) and mT (x 1000) are converted; the
  x-IMU3's own unit ``a.u.`` (arbitrary, about 1 = the local field after calibration) cannot
  be, so it is kept as is and a note says so: fine for the field's direction, not its magnitude.
* ``Quaternion.csv``: ``Timestamp (us),W,X,Y,Z`` (v1.3 on), ``W Element,X Element,...``
  (before): the device's own AHRS output, sensor to the AHRS earth frame (NWU unless the
  device is configured otherwise), kept as the reference without frame conversion
  (``metadata["reference_frame"]`` says so).
* ``Command.json``: the ping response names the device (``name``/``sn`` from v1.3 on,
  ``deviceName``/``serialNumber`` before), reported as ``metadata["device"]``.

Columns are matched by name and unit, ignoring case; the gyroscope's instants are the
timeline. t = (timestamp - first gyro timestamp) / 1e6 s.
"""

from __future__ import annotations

import json
import math
import re
from pathlib import PurePosixPath

import numpy as np

from imutrack.errors import LogFormatError
from imutrack.orientation.sample import SampleBatch

from .bundle import Bundle
from .merge import interpolate_linear, interpolate_slerp, measured_rate
from .recording import Recording
from .table import STANDARD_GRAVITY, Table, parse_table, timed

__all__ = ["read_xio", "is_xio_header"]

# "[Sensor ]AXIS[ Element| Axis][ (unit)]": "Gyroscope X (deg/s)", "W", "W Element", "X Axis (a.u.)"
_NAME = re.compile(r"^(?:(gyroscope|accelerometer|magnetometer)\s+)?([wxyz])(?:\s+(?:element|axis))?\s*(?:\((.+)\))?$",
                   re.IGNORECASE)
_SCALES = {
    "gyroscope": {"deg/s": math.pi / 180.0, "rad/s": 1.0},
    "accelerometer": {"g": STANDARD_GRAVITY, "m/s^2": 1.0},
    "magnetometer": {"ut": 1.0, "µt": 1.0, "gauss": 100.0, "g": 100.0, "mt": 1000.0, "a.u.": 1.0},
    "quaternion": {"": 1.0},
}


def is_xio_header(head: str) -> bool:
    first = head.lstrip("\ufeff").split("\n", 1)[0].lower()
    return first.startswith("timestamp (us)") and "gyroscope x" in first


def _columns(table: Table, kind: str, axes: str) -> tuple[list[int], float, str]:
    """Indices of the ``axes`` columns of sensor ``kind`` in table, the scale to imutrack units, the unit."""
    found: dict[str, tuple[int, str]] = {}
    for j, name in enumerate(table.header):
        m = _NAME.match(name.strip())
        if m and (m.group(1) or kind).lower() == kind:
            found[m.group(2).lower()] = (j, (m.group(3) or "").strip())
    missing = [a for a in axes if a not in found]
    if missing:
        raise LogFormatError(table.name, f"missing {kind} column(s) {', '.join(a.upper() for a in missing)}")
    units = {found[a][1] for a in axes}
    if len(units) != 1:
        raise LogFormatError(table.name, f"{kind}: mixed units {sorted(units)}")
    unit = units.pop()
    scale = _SCALES[kind].get(unit.lower())
    if scale is None:
        raise LogFormatError(table.name, f"{kind}: unknown unit '{unit}'")
    return [found[a][0] for a in axes], scale, unit


def _timed(bundle: Bundle, member: str, sort: bool) -> tuple[Table, np.ndarray]:
    return timed(parse_table(bundle.read_text(member), bundle.label(member)), "Timestamp (us)", sort=sort, integer=True)


def _device_folder(bundle: Bundle, path) -> str:
    """The folder (within the bundle, "" for its top) of the one device whose Inertial.csv it holds."""
    folders = sorted({str(PurePosixPath(m).parent) for m in bundle.members if PurePosixPath(m).name.lower()
                      == "inertial.csv"})
    if not folders:
        raise LogFormatError(path, "no Inertial.csv in the export")
    if len(folders) > 1:
        names = ", ".join(repr(PurePosixPath(f).name) for f in folders)
        raise LogFormatError(path, f"the export holds {len(folders)} devices ({names}): give the folder of one")
    return "" if folders[0] == "." else folders[0]


def _member(bundle: Bundle, folder: str, name: str) -> str | None:
    """The member ``name`` (any case) of ``folder``, or None."""
    want = name.lower()
    for m in bundle.members:
        p = PurePosixPath(m)
        if p.name.lower() == want and str(p.parent) == (folder or "."):
            return m
    return None


def _device_name(bundle: Bundle, folder: str) -> str:
    """The device named by Command.json's ping response, else by its folder, else "x-IMU3"."""
    member = _member(bundle, folder, "Command.json")
    fallback = PurePosixPath(folder).name or "x-IMU3"
    if member is None:
        return fallback
    try:
        responses = json.loads(bundle.read_text(member))
    except (ValueError, LogFormatError):
        return fallback
    for response in responses if isinstance(responses, list) else []:
        ping = response.get("ping") if isinstance(response, dict) else None
        if isinstance(ping, dict):
            name = ping.get("name") or ping.get("deviceName")
            serial = ping.get("sn") or ping.get("serialNumber")
            if isinstance(name, str) and isinstance(serial, str):
                interface = ping.get("interface")
                return f"{name} {serial}" + (f" ({interface})" if isinstance(interface, str) else "")
    return fallback


def read_xio(path, *, sort: bool = False, gap_periods: float = 2.0) -> Recording:
    """Read an x-IMU3 GUI export: its folder, one device's folder, a zip of either, or one of its CSVs."""
    bundle = Bundle(path)
    folder = _device_folder(bundle, path)
    inertial = _member(bundle, folder, "Inertial.csv")
    assert inertial is not None
    table, us = _timed(bundle, inertial, sort)
    if len(table) == 0:
        raise LogFormatError(bundle.label(inertial), "no data rows")
    us0 = int(us[0])
    t = (us - us0).astype(np.float64) / 1e6
    cols, scale, _ = _columns(table, "gyroscope", "xyz")
    gyr = table.vectors(cols, allow_empty=False) * scale
    cols, scale, _ = _columns(table, "accelerometer", "xyz")
    acc = table.vectors(cols, allow_empty=False) * scale
    notes = []
    skipped = table.skipped
    mag = reference = None
    member = _member(bundle, folder, "Magnetometer.csv")
    if member is not None:
        mtable, mus = _timed(bundle, member, sort)
        cols, scale, unit = _columns(mtable, "magnetometer", "xyz")
        mag = interpolate_linear(t, (mus - us0) / 1e6, mtable.vectors(cols, allow_empty=False) * scale,
                                 gap_periods=gap_periods)
        skipped += mtable.skipped
        if unit.lower() == "a.u.":
            notes.append("magnetometer in the x-IMU3's arbitrary units (a.u.), not uT: direction only")
    member = _member(bundle, folder, "Quaternion.csv")
    if member is not None:
        qtable, qus = _timed(bundle, member, sort)
        cols, _, _ = _columns(qtable, "quaternion", "wxyz")
        reference = interpolate_slerp(t, (qus - us0) / 1e6, qtable.vectors(cols, allow_empty=False),
                                      gap_periods=gap_periods)
        skipped += qtable.skipped
    meta = {
        "format": "xio",
        "path": str(path),
        "device": _device_name(bundle, folder),
        "rate_hz": measured_rate(t),
        "frame": "sensor",
        "t0_us": us0,
        "notes": notes,
        "skipped_rows": skipped,
    }
    if reference is not None:
        meta["reference_frame"] = "x-IMU3 AHRS earth frame (NWU by default; not converted)"
    return Recording(SampleBatch(t, gyr, acc, mag), reference, None, meta, "xio")
