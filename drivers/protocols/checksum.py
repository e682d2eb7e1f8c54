"""Checksums of the text protocols, computed without a Python loop over bytes."""

from __future__ import annotations

import binascii

import numpy as np

__all__ = ["xor8", "xor_prefix", "crc16_xmodem", "HEX_BYTE", "parse_hex"]

_DIGITS = "0123456789abcdefABCDEF"
_DIGIT_BYTES = frozenset(_DIGITS.encode())
#: Two hex digits (either case) as bytes -> their value; one dict lookup checks and parses.
HEX_BYTE = {f"{a}{b}".encode(): int(a + b, 16) for a in _DIGITS for b in _DIGITS}


def xor8(data: bytes) -> int:
    """XOR of all bytes of ``data`` (0 for empty data), as used by NMEA-style ``*HH`` checksums.

    The bytes are read as one little-endian integer whose halves are XOR-ed together
    until one byte is left: log2(len) big-integer operations instead of len byte steps.
    """
    x = int.from_bytes(data, "little")
    width = len(data)  # bytes still significant in x
    while width > 1:
        half = width >> 1
        x = (x >> (8 * half)) ^ (x & ((1 << (8 * half)) - 1))
        width -= half
    return x


def xor_prefix(data: bytes) -> bytes:
    """Running XOR: byte k of the result is data[0] ^ ... ^ data[k].

    The XOR of data[a:b] (a < b) is then ``prefix[b - 1] ^ prefix[a - 1]`` (or
    ``prefix[b - 1]`` for a = 0): one pass in numpy checks every line of a chunk.
    """
    return np.bitwise_xor.accumulate(np.frombuffer(data, dtype=np.uint8)).tobytes()


def parse_hex(digits: bytes) -> int | None:
    """The value of a string of hex digits (either case), or None if it is not one."""
    if not digits or any(d not in _DIGIT_BYTES for d in digits):
        return None
    return int(digits, 16)


def crc16_xmodem(data: bytes) -> int:
    """CRC-16 with polynomial 0x1021, initial value 0, no reflection (VectorNav's ``*HHHH``)."""
    return binascii.crc_hqx(data, 0)
