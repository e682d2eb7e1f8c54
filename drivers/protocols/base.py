"""What every protocol parser shares: the byte buffer across chunks and the counters.

A parser is fed the bytes of a serial stream in arbitrary chunks,
``feed(data, t_host) -> list[Sample]``, where ``t_host`` (s) is the host's arrival
time of that chunk. A subclass implements ``_parse(buf, t_host, out) -> consumed``:
decode every complete record at the front of ``buf`` into ``out`` and return how many
bytes it has finished with; the rest (an incomplete record) is kept for the next
chunk. A parser that finds no record boundary in ``MAX_PENDING`` bytes drops them
(counted in ``bytes_skipped``), so memory stays bounded whatever arrives.

Counters (``stats()``), all cumulative:

* ``frames_good``: records decoded into a Sample (or, for grouped protocols, frames
  that passed every check);
* ``frames_bad``: records that failed a checksum or were malformed;
* ``bytes_skipped``: bytes discarded while resynchronising;
* ``values_rejected``: records with a non-finite or overflowed value (nan, inf, ovf,
  or a magnitude beyond ``VALUE_LIMIT``);
* ``packets_lost``: records missing according to the device's own counter;
* ``lines_skipped``: well-formed text lines that carry no sample (headers, banners,
  command replies, record types the parser does not use);
* ``mag_dropped``: magnetometer readings discarded because their unit is unknown
  (the protocol sends arbitrary units and no ``mag_scale`` was given).
"""

from __future__ import annotations

import re

from imutrack.orientation.sample import Sample

__all__ = ["Parser", "LineParser", "parse_mag_scale", "new_vec3", "NONFINITE_WORDS", "VALUE_LIMIT"]

#: ``new_vec3(Vec3, (x, y, z))`` builds a Vec3 without the NamedTuple's argument
#: handling (half the cost on the hot paths of the parsers).
new_vec3 = tuple.__new__

#: How firmware prints a value that is not a finite number (Arduino prints ``ovf``
#: for floats beyond about 4.3e9).
NONFINITE_WORDS = (b"nan", b"inf", b"ovf")
#: Bound on the Euclidean norm of a record's raw values: a record beyond it (or with a
#: nan or inf, for which ``not hypot(*values) < VALUE_LIMIT`` also holds) is rejected.
#: Far above any real reading or counter, far below where a unit conversion overflows.
VALUE_LIMIT = 1e18
_TOKEN_SPLIT = re.compile(rb"[,;:\s]+")


class Parser:
    """Base of the incremental protocol parsers: buffering and counters, nothing more."""

    #: Registry name of the protocol.
    name: str = "base"
    #: True when samples carry the device's own clock in ``t`` rather than ``t_host``.
    has_device_time: bool = False
    #: Which of "gyr", "acc", "mag" the samples can carry (as configured).
    sensors: frozenset = frozenset({"gyr", "acc"})
    #: Bytes held without finding a record boundary before they are dropped.
    MAX_PENDING: int = 4096

    def __init__(self) -> None:
        self._pending = b""
        self.frames_good = 0
        self.frames_bad = 0
        self.bytes_skipped = 0
        self.values_rejected = 0
        self.packets_lost = 0
        self.lines_skipped = 0
        self.mag_dropped = 0

    def feed(self, data: bytes, t_host: float) -> list[Sample]:
        """Decode the samples completed by ``data``, which arrived at host time ``t_host`` (s)."""
        buf = self._pending + bytes(data) if self._pending else bytes(data)
        out: list[Sample] = []
        consumed = self._parse(buf, t_host, out)
        rest = len(buf) - consumed
        if rest > self.MAX_PENDING:
            self.bytes_skipped += rest
            consumed = len(buf)
        self._pending = buf[consumed:]
        return out

    def reset(self) -> None:
        """Forget the partial record and per-stream state (after a reconnect); counters stay."""
        self.bytes_skipped += len(self._pending)
        self._pending = b""
        self._reset_stream()

    def stats(self) -> dict:
        """The counters as a JSON-serialisable dict (see the module docstring)."""
        return {
            "protocol": self.name,
            "frames_good": self.frames_good,
            "frames_bad": self.frames_bad,
            "bytes_skipped": self.bytes_skipped,
            "values_rejected": self.values_rejected,
            "packets_lost": self.packets_lost,
            "lines_skipped": self.lines_skipped,
            "mag_dropped": self.mag_dropped,
            **self._extra_stats(),
        }

    # Subclass hooks.
    def _parse(self, buf: bytes, t_host: float, out: list[Sample]) -> int:
        raise NotImplementedError

    def _reset_stream(self) -> None:
        """Clear per-stream decoding state (groups, counters to unwrap)."""

    def _extra_stats(self) -> dict:
        return {}


class LineParser(Parser):
    """Base of text protocols: hands the complete lines (terminators removed) to ``_parse_lines``.

    ``_parse_lines(text, lines, t_host, out)`` also gets ``text``, the bytes the lines
    were split from, for checksums computed over the whole chunk at once.
    """

    #: The byte that ends a record.
    TERMINATOR: bytes = b"\n"

    def _parse(self, buf: bytes, t_host: float, out: list[Sample]) -> int:
        end = buf.rfind(self.TERMINATOR)
        if end < 0:
            return 0
        text = buf[:end]
        self._parse_lines(text, text.split(self.TERMINATOR), t_host, out)
        return end + 1

    def _parse_lines(self, text: bytes, lines: list[bytes], t_host: float, out: list[Sample]) -> None:
        raise NotImplementedError

    def _skip_line(self, line: bytes) -> None:
        """Count a line that gave no sample: blank (ignored), non-finite value, banner/header, or bad."""
        text = line.strip().lower()
        if not text:
            return
        if any(token.lstrip(b"+-") in NONFINITE_WORDS for token in _TOKEN_SPLIT.split(text)):
            self.values_rejected += 1
        elif text[:1].isalpha() or text[:1] == b"#":
            self.lines_skipped += 1
        else:
            self.frames_bad += 1


def parse_mag_scale(mag_scale) -> float | None:
    """``mag_scale`` option (uT per device unit) as a positive finite float, or None."""
    if mag_scale is None:
        return None
    try:
        scale = float(mag_scale)
    except (TypeError, ValueError):
        raise ValueError(f"mag_scale must be a number (uT per count), got {mag_scale!r}") from None
    if not 0.0 < scale <= 1e6:
        raise ValueError(f"mag_scale must be positive and at most 1e6 (uT per count), got {mag_scale!r}")
    return scale
