"""The protocol registry: name -> parser factory, encoder and accepted options."""

from __future__ import annotations

from collections.abc import Callable
from functools import partial
from typing import NamedTuple

from . import imuline, motioncal, text, vectornav, witmotion, ximu3, xsens
from .auto import AutoParser
from .base import Parser

__all__ = ["Protocol", "PROTOCOLS", "make_parser", "encoder"]


class Protocol(NamedTuple):
    """One wire protocol: how to parse it, how to produce it, which options it takes."""

    name: str
    parser: Callable[..., Parser]
    encode: Callable[..., bytes] | None
    options: tuple[str, ...]
    description: str


#: Concrete protocols in the order ``auto`` tries them (checksummed binary first, generic text last).
PROTOCOLS: dict[str, Protocol] = {
    p.name: p
    for p in (
        Protocol("xsens", xsens.XsensParser, xsens.encode, xsens.OPTIONS, "Xsens MTi MTData2 binary"),
        Protocol("witmotion", witmotion.WitMotionParser, witmotion.encode, witmotion.OPTIONS,
                 "WitMotion 0x55 binary frames"),
        Protocol("vectornav", vectornav.VectorNavParser, vectornav.encode, vectornav.OPTIONS,
                 "VectorNav ASCII $VNYMR/$VNQMR/$VNIMU"),
        Protocol("imutrack", imuline.ImuLineParser, imuline.encode, imuline.OPTIONS,
                 "imutrack $IMU lines (rad/s, m/s^2, uT, XOR checksum)"),
        Protocol("motioncal", motioncal.MotionCalParser, motioncal.encode, motioncal.OPTIONS,
                 "Adafruit MotionCal Raw:/Uni: records"),
        Protocol("ximu3", ximu3.XImu3Parser, ximu3.encode, ximu3.OPTIONS, "x-io x-IMU3 ASCII"),
        Protocol("text", text.TextParser, text.encode, text.OPTIONS, "generic separated-number lines"),
    )
}
_AUTO_OPTIONS = tuple(sorted({o for p in PROTOCOLS.values() for o in p.options}))
PROTOCOLS["auto"] = Protocol("auto", AutoParser, None, _AUTO_OPTIONS, "detect the protocol from the first bytes")


def make_parser(name: str, **options) -> Parser:
    """A new parser for protocol ``name``; ``options`` are checked against what it accepts.

    For ``auto`` each option goes to the protocols that accept it (the ``text``
    protocol is a candidate only when ``columns`` is given). Raises ValueError with
    the accepted names for an unknown protocol or option, or a bad option value.
    """
    protocol = PROTOCOLS.get(name)
    if protocol is None:
        raise ValueError(f"unknown protocol {name!r}; expected one of {', '.join(PROTOCOLS)}")
    unknown = sorted(set(options) - set(protocol.options))
    if unknown:
        accepted = ", ".join(protocol.options) or "none"
        raise ValueError(f"protocol {name!r} takes no option {', '.join(map(repr, unknown))} (accepts: {accepted})")
    if name != "auto":
        return protocol.parser(**options)
    candidates: dict[str, Callable[[], Parser]] = {}
    for p in PROTOCOLS.values():
        if p.name == "auto" or (p.name == "text" and "columns" not in options):
            continue
        factory = partial(p.parser, **{k: v for k, v in options.items() if k in p.options})
        factory()  # a bad option value fails here, not at detection time
        candidates[p.name] = factory
    return AutoParser(candidates)


def encoder(name: str) -> Callable[..., bytes]:
    """The ``encode(sample, quaternion=None, **options) -> bytes`` function of protocol ``name``."""
    protocol = PROTOCOLS.get(name)
    if protocol is None or protocol.encode is None:
        names = ", ".join(n for n, p in PROTOCOLS.items() if p.encode is not None)
        raise ValueError(f"no encoder for protocol {name!r}; expected one of {names}")
    return protocol.encode
