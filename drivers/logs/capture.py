"""Raw serial captures: bytes recorded from a device, decoded by that device's protocol.

This package does not decode protocols. The protocol parsers (drivers' serial side)
register one reader per protocol name here; ``open_log(path, protocol=NAME)`` then calls
``reader(path, **options) -> Recording``.
"""

from __future__ import annotations

from typing import Callable

from .errors import LogFormatError
from .recording import Recording

__all__ = ["CaptureReader", "register_capture_reader", "read_capture", "capture_protocols"]

CaptureReader = Callable[..., Recording]
_READERS: dict[str, CaptureReader] = {}


def register_capture_reader(protocol: str, reader: CaptureReader) -> None:
    """Make ``open_log(path, protocol=protocol)`` use ``reader(path, **options)``."""
    _READERS[protocol.lower()] = reader


def capture_protocols() -> list[str]:
    return sorted(_READERS)


def read_capture(path, protocol: str, **options) -> Recording:
    """Decode a raw capture with the reader registered for ``protocol``."""
    reader = _READERS.get(protocol.lower())
    if reader is None:
        known = ", ".join(capture_protocols()) or "none registered"
        raise LogFormatError(path, f"no raw-capture reader for protocol '{protocol}' (known: {known})")
    return reader(path, **options)
