"""Raw serial captures: the bytes a device sent, decoded later by its protocol parser.

A capture is the byte stream exactly as it came off the port (``imutrack record
--raw``, or ``cat /dev/ttyUSB0 > capture.bin``), with no framing of its own.
``read_capture(path, protocol, rate_hz=None, **protocol_options)`` feeds it through
``drivers.protocols.make_parser(protocol)`` (``auto`` detects the protocol) in
4 KB chunks. Sample times are the device's own where the protocol has a clock
(imutrack lines, x-IMU3, Xsens); otherwise the capture holds no time at all and
``rate_hz`` must be given: sample k is at t = k / rate_hz.
"""

from __future__ import annotations

import os

import numpy as np

from imutrack.errors import LogFormatError
from imutrack.orientation.sample import SampleBatch

from ..protocols import make_parser
from .recording import Recording

__all__ = ["read_capture"]

_CHUNK = 4096


def read_capture(path, protocol: str, rate_hz: float | None = None, **protocol_options) -> Recording:
    """Decode the raw capture at ``path`` with ``protocol``; see the module docstring."""
    name = os.fspath(path)
    try:
        parser = make_parser(protocol, **protocol_options)
    except ValueError as exc:
        raise LogFormatError(name, str(exc)) from None
    try:
        with open(name, "rb") as f:
            data = f.read()
    except OSError as exc:
        raise LogFormatError(name, f"cannot read ({exc.strerror or exc})") from None
    samples = []
    for start in range(0, len(data), _CHUNK):
        samples += parser.feed(data[start : start + _CHUNK], 0.0)
    stats = parser.stats()
    if not samples:
        raise LogFormatError(name, f"no {protocol} samples in {len(data)} bytes ({stats})")
    batch = SampleBatch.from_samples(samples)
    if not parser.has_device_time:
        if rate_hz is None:
            raise LogFormatError(name, f"protocol {parser.name} carries no device time: give the rate (rate_hz=...)")
        batch = SampleBatch(np.arange(len(batch)) / float(rate_hz), batch.gyr, batch.acc, batch.mag)
    metadata = {
        "format": "raw-capture",
        "protocol": parser.name,
        "rate_hz": rate_hz,
        "frame": "sensor",
        "path": name,
        "parser": stats,
        "notes": [] if parser.has_device_time else [f"times from the nominal rate {rate_hz} Hz"],
    }
    return Recording(batch, None, None, metadata, "raw-capture")
