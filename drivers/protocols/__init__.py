"""Serial IMU wire protocols: incremental parsers (bytes -> Samples) and encoders (Sample -> bytes).

Every parser: ``feed(data: bytes, t_host: float) -> list[Sample]``, ``stats() -> dict``,
``reset()``, ``name``, ``has_device_time`` (see ``base``). ``make_parser(name, **options)``
builds one from the registry ``PROTOCOLS``; ``encoder(name)`` gives the matching
``encode(sample, quaternion=None, **options) -> bytes``.
"""

from .base import Parser
from .registry import PROTOCOLS, Protocol, encoder, make_parser

__all__ = ["Parser", "PROTOCOLS", "Protocol", "encoder", "make_parser"]
