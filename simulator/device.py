"""The simulated IMU speaking a real device's wire protocol, at its real rate.

``SimulatedDevice`` takes the samples of a SimSource (and their true orientation,
for protocols that carry one), encodes each with the protocol's encoder from
drivers.protocols, and writes the bytes to a sink: a PtyDevice (so that a serial
reader can open it like hardware) or any byte writer (stdout, a file).
"""

from __future__ import annotations

import threading
from collections.abc import Callable

from imutrack.drivers.protocols import encoder
from imutrack.orientation.sample import Sample, Vec3

from .source import SimSource

__all__ = ["SimulatedDevice"]

_PROBE = Sample(0.0, Vec3(0.0, 0.0, 0.0), Vec3(0.0, 0.0, 9.8), Vec3(20.0, 0.0, -40.0))


class SimulatedDevice:
    """Streams ``source`` encoded in ``protocol`` to ``write(bytes) -> int``."""

    def __init__(self, source: SimSource, protocol: str, write: Callable[[bytes], int | None], **options) -> None:
        self.source = source
        self.protocol = protocol
        self._encode = encoder(protocol)
        self._options = options
        self._write = write
        self._encode(_PROBE, None, **options)  # unknown or bad options fail here, not mid-stream
        self.samples_sent = 0

    def _deliver(self, sample, q_true) -> bool:
        data = self._encode(sample, q_true, **self._options)
        written = self._write(data)
        self.samples_sent += 1
        return written is None or written == len(data)

    def run(self, stop: threading.Event, count: int | None = None) -> None:
        """Stream until ``stop`` is set, or ``count`` samples are sent if given."""
        self.source.stream(self._deliver, stop, count)
