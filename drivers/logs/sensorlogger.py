"""Sensor Logger (Android / iOS app) exports: a folder or zip of per-sensor CSVs.

Each sensor file has ``time`` (UTC epoch ns, shared by all files), ``seconds_elapsed`` and
value columns in varying order (``Gyroscope.csv`` is ``time,seconds_elapsed,z,y,x``), so
every column is read by name. Sensors are not sample-aligned: the gyroscope's instants
are the timeline and the others are interpolated onto them (see merge.py).

What is read, in imutrack units (calibrated streams only, m/s^2 on both platforms):

* gyro: ``Gyroscope.csv`` x, y, z, rad/s (required).
* accelerometer, specific force: ``TotalAcceleration.csv`` (includes gravity) if present;
  otherwise ``Accelerometer.csv`` (gravity removed) + ``Gravity.csv``, each interpolated onto
  the gyro instants and summed. ``Accelerometer.csv`` alone is not used (no gravity).
* magnetometer: ``Magnetometer.csv`` x, y, z, uT.
* reference: ``Orientation.csv`` qw, qx, qy, qz, slerped onto the gyro instants.

Platform (``Metadata.csv`` column ``platform``): Android axes and signs match imutrack (flat
and still reads +9.81 on z). On iOS, with the app's "Standardise Units & Frames" option OFF
(the app's default), acceleration and gravity have the opposite sign on all three axes, so
the reader negates them; pass ``standardised=True`` for a recording made with the option on.
The iOS Orientation quaternion's earth frame is Apple's (heading from true north), not
verified to be ENU: it is returned as is and ``metadata["reference_frame"]`` says so.
Time: t = (time - time of the first gyro row) / 1e9 s; ``metadata["t0_ns"]`` keeps the epoch.
"""

from __future__ import annotations

import numpy as np

from imutrack.errors import LogFormatError
from imutrack.orientation.sample import SampleBatch

from .bundle import Bundle
from .merge import interpolate_linear, interpolate_slerp, measured_rate
from .recording import Recording
from .table import parse_table, timed

__all__ = ["read_sensorlogger", "is_sensorlogger_bundle", "is_sensorlogger_header"]

_XYZ = ["x", "y", "z"]
_QUAT = ["qw", "qx", "qy", "qz"]


def is_sensorlogger_header(head: str) -> bool:
    first = head.lstrip("\ufeff").split("\n", 1)[0].replace('"', "")
    return first.startswith("time,seconds_elapsed")


def is_sensorlogger_bundle(bundle: Bundle) -> bool:
    gyro = bundle.find("Gyroscope.csv")
    return gyro is not None and is_sensorlogger_header(bundle.read_head(gyro))


class _Stream:
    """One sensor file: times (ns, sorted) and its value columns by name."""

    def __init__(self, bundle: Bundle, member: str, columns: list[str], sort: bool) -> None:
        table = parse_table(bundle.read_text(member), bundle.label(member))
        table, self.ns = timed(table, "time", sort=sort, integer=True)
        self.values = table.vectors([table.column(c) for c in columns], allow_empty=False)
        self.skipped = table.skipped

    def times(self, ns0: int) -> np.ndarray:
        return (self.ns - ns0).astype(np.float64) / 1e9


def _platform(bundle: Bundle) -> tuple[str, str]:
    member = bundle.find("Metadata.csv")
    if member is None:
        return "", ""
    table = parse_table(bundle.read_text(member), bundle.label(member), numeric=False)
    if len(table) == 0:
        return "", ""
    row = dict(zip(table.header, (str(c).strip() for c in table.cells[0])))
    return row.get("platform", ""), row.get("device name", "")


def acceleration_sign(platform: str, standardised: bool) -> float:
    """Factor that brings Sensor Logger acceleration to the Android/imutrack sign.

    iOS reports acceleration with the opposite sign unless the app's "Standardise Units
    & Frames" option is on; Android (and standardised iOS) already match."""
    return -1.0 if platform.strip().lower() == "ios" and not standardised else 1.0


def read_sensorlogger(path, *, standardised: bool = False, sort: bool = False, gap_periods: float = 2.0) -> Recording:
    """Read a Sensor Logger export (folder, zip, or its Gyroscope.csv's folder)."""
    bundle = Bundle(path)
    gyro_member = bundle.find("Gyroscope.csv")
    if gyro_member is None:
        raise LogFormatError(path, "no Gyroscope.csv in the export")

    def stream(basename: str, columns: list[str]) -> _Stream | None:
        member = bundle.find(basename)
        return None if member is None else _Stream(bundle, member, columns, sort)

    gyro = _Stream(bundle, gyro_member, _XYZ, sort)
    if len(gyro.ns) == 0:
        raise LogFormatError(bundle.label(gyro_member), "no data rows")
    ns0 = int(gyro.ns[0])
    t = gyro.times(ns0)
    platform, device = _platform(bundle)
    ios = platform.strip().lower() == "ios"
    notes = []
    streams = [gyro]

    def onto_gyro(s: _Stream) -> np.ndarray:
        streams.append(s)
        return interpolate_linear(t, s.times(ns0), s.values, gap_periods=gap_periods)

    acc = None
    total = stream("TotalAcceleration.csv", _XYZ)
    if total is not None:
        acc = onto_gyro(total)
    else:
        user, gravity = stream("Accelerometer.csv", _XYZ), stream("Gravity.csv", _XYZ)
        if user is not None and gravity is not None:
            acc = onto_gyro(user) + onto_gyro(gravity)
            notes.append("acc = Accelerometer + Gravity (no TotalAcceleration.csv)")
        elif user is not None:
            notes.append("Accelerometer.csv excludes gravity and there is no Gravity.csv: acc not used")
    if acc is not None and acceleration_sign(platform, standardised) < 0.0:
        acc = -acc
        notes.append("iOS acceleration negated to the Android/imutrack sign (standardised=False)")
    mag_stream = stream("Magnetometer.csv", _XYZ)
    mag = onto_gyro(mag_stream) if mag_stream is not None else None
    orientation = stream("Orientation.csv", _QUAT)
    reference = None
    if orientation is not None:
        streams.append(orientation)
        reference = interpolate_slerp(t, orientation.times(ns0), orientation.values, gap_periods=gap_periods)
    meta = {
        "format": "sensorlogger",
        "path": str(path),
        "device": device,
        "platform": platform,
        "rate_hz": measured_rate(t),
        "frame": "sensor (phone: x right, y up the screen, z out of the screen)",
        "t0_ns": ns0,
        "notes": notes,
        "skipped_rows": sum(s.skipped for s in streams),
    }
    if reference is not None:
        meta["reference_frame"] = "ENU" if not ios else "iOS attitude frame as exported (not verified ENU)"
    return Recording(SampleBatch(t, gyro.values, acc, mag), reference, None, meta, "sensorlogger")
