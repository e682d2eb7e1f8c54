"""phyphox exports: a zip (or folder) of per-sensor CSVs, or one CSV.

Every CSV has its own time column ``Time (s)`` (seconds since the experiment started, one
clock for all files) and value columns named with their unit, e.g. ``"Gyroscope x (rad/s)"``.
Five dialects occur: comma, tab or semicolon separators with a decimal point, and tab or
semicolon with a decimal comma; the separator is recognised from the header and the decimal
comma from the data. Recognised columns (by name, any order, any file):

* ``Gyroscope x|y|z`` in rad/s, deg/s or degree sign per second (converted to rad/s);
* ``Acceleration x|y|z`` in m/s^2 (or m/s²) or g (x 9.80665): phyphox's "Acceleration with g",
  specific force. ``Linear Acceleration`` (gravity removed) is not used;
* ``Magnetic field x|y|z`` in µT/uT, mT or nT (converted to uT).

``meta/device.csv`` (property, value rows) gives the device name when present. The file with
the gyroscope columns is the timeline; other sensors are interpolated onto it.
"""

from __future__ import annotations

import math
import re

import numpy as np

from imutrack.errors import LogFormatError
from imutrack.orientation.sample import SampleBatch

from .bundle import Bundle
from .merge import interpolate_linear, measured_rate
from .recording import Recording
from .table import STANDARD_GRAVITY, Table, parse_table, timed

__all__ = ["read_phyphox", "is_phyphox_header", "is_phyphox_bundle"]

_TIME = re.compile(r"^time\s*\(s\)$", re.IGNORECASE)
_SENSORS = {
    "gyr": (re.compile(r"^gyroscope\s+([xyz])\s*\((.+)\)$", re.IGNORECASE),
            {"rad/s": 1.0, "deg/s": math.pi / 180.0, "°/s": math.pi / 180.0}),
    "acc": (re.compile(r"^acceleration\s+([xyz])\s*\((.+)\)$", re.IGNORECASE),
            {"m/s^2": 1.0, "m/s²": 1.0, "g": STANDARD_GRAVITY}),
    "mag": (re.compile(r"^magnetic field\s+([xyz])\s*\((.+)\)$", re.IGNORECASE),
            {"µt": 1.0, "μt": 1.0, "ut": 1.0, "mt": 1000.0, "nt": 0.001}),
}


def is_phyphox_header(head: str) -> bool:
    first = head.lstrip("\ufeff").split("\n", 1)[0]
    names = [n.strip().strip('"') for n in re.split(r"[,;\t]", first)]
    return bool(names) and bool(_TIME.match(names[0])) and any(
        rx.match(n) for n in names[1:] for rx, _ in _SENSORS.values()
    )


def is_phyphox_bundle(bundle: Bundle) -> bool:
    if any(m.lower().endswith("meta/device.csv") for m in bundle.members):
        return True
    return any(
        m.lower().endswith(".csv") and is_phyphox_header(bundle.read_head(m)) for m in bundle.members[:20]
    )


def _group(table: Table, sensor: str) -> tuple[list[int], float] | None:
    """Column indices (x, y, z) and the scale to imutrack units of one sensor in a table."""
    rx, units = _SENSORS[sensor]
    found: dict[str, tuple[int, str]] = {}
    for j, name in enumerate(table.header):
        m = rx.match(name)
        if m:
            found[m.group(1).lower()] = (j, m.group(2).strip())
    if not found:
        return None
    if set(found) != {"x", "y", "z"}:
        raise LogFormatError(table.name, f"{sensor}: axes {sorted(found)} found, need x, y, z")
    unit_names = {u for _, u in found.values()}
    if len(unit_names) != 1:
        raise LogFormatError(table.name, f"{sensor}: mixed units {sorted(unit_names)}")
    unit = unit_names.pop()
    scale = units.get(unit.lower() if sensor == "mag" else unit)
    if scale is None:
        raise LogFormatError(table.name, f"{sensor}: unknown unit '{unit}' (known: {', '.join(units)})")
    return [found[a][0] for a in "xyz"], scale


def _device(bundle: Bundle) -> str:
    member = next((m for m in bundle.members if m.lower().endswith("meta/device.csv")), None)
    if member is None:
        return ""
    table = parse_table(bundle.read_text(member), bundle.label(member), numeric=False)
    if len(table) == 0 or len(table.header) < 2:
        return ""
    props = {str(r[0]).strip(): str(r[1]).strip() for r in table.cells}
    return " ".join(v for v in (props.get("deviceBrand", ""), props.get("deviceModel", "")) if v)


def read_phyphox(path, *, sort: bool = False, gap_periods: float = 2.0) -> Recording:
    """Read a phyphox export (zip, folder, or a single CSV)."""
    bundle = Bundle(path)
    streams: dict[str, tuple[np.ndarray, np.ndarray]] = {}
    skipped = 0
    for member in bundle.members:
        if not member.lower().endswith(".csv") or "meta/" in member.lower():
            continue
        table = parse_table(bundle.read_text(member), bundle.label(member))
        groups = {s: g for s in _SENSORS if s not in streams and (g := _group(table, s)) is not None}
        if not groups:
            continue
        time_col = next((n for n in table.header if _TIME.match(n)), None)
        if time_col is None:
            raise LogFormatError(table.name, "missing column 'Time (s)'")
        table, t = timed(table, time_col, sort=sort, integer=False)
        skipped += table.skipped
        for sensor, (cols, scale) in groups.items():
            streams[sensor] = (t, table.vectors(cols, allow_empty=False) * scale)
    if "gyr" not in streams:
        raise LogFormatError(path, "no gyroscope columns ('Gyroscope x (rad/s)' ...) in any CSV")
    t, gyr = streams["gyr"]
    if len(t) == 0:
        raise LogFormatError(path, "no gyroscope rows")
    extra = {
        s: interpolate_linear(t, *streams[s], gap_periods=gap_periods) if s in streams else None for s in ("acc", "mag")
    }
    meta: dict[str, object] = {
        "format": "phyphox",
        "path": str(path),
        "device": _device(bundle),
        "rate_hz": measured_rate(t),
        "frame": "sensor (phone: x right, y up the screen, z out of the screen)",
        "notes": [],
        "skipped_rows": skipped,
    }
    return Recording(SampleBatch(t, gyr, extra["acc"], extra["mag"]), None, None, meta, "phyphox")
