"""Checksums of the text protocols, computed without a Python loop over bytes."""

from __future__ import annotations

import binascii

import numpy as np

__all__ = ["xor8", "xor_prefix", "crc16_xmodem"]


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


def crc16_xmodem(data: bytes) -> int:
    """CRC-16 with polynomial 0x1021, initial value 0, no reflection (VectorNav's ``*HHHH``)."""
    return binascii.crc_hqx(data, 0)
