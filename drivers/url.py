"""``serial://`` URLs: ``serial:///dev/ttyUSB0?baud=115200&protocol=witmotion&mag_scale=0.15``.

``parse_serial_url(url) -> (path, options)``, where ``options`` are keyword arguments
of ``SerialSource(path, **options)``. The path is everything after ``serial://``
(``serial:///dev/ttyUSB0``, ``serial:///dev/serial/by-id/usb-...-if00-port0``,
``serial://COM3``), percent-decoded. Query options:

* ``baud``: positive integer (default 115200);
* ``parity``: ``N``, ``E``, ``O``, ``M``, ``S`` or ``none``/``even``/``odd``/``mark``/``space``;
* ``protocol``: a name from ``drivers.protocols.PROTOCOLS`` (default ``auto``);
* ``rate``: nominal sample rate, Hz (for the host clock of protocols without device time);
* anything else: an option of the protocol (e.g. ``mag_scale``, ``columns``), checked here.

Bad input raises ValueError naming the URL and what is wrong with it.
"""

from __future__ import annotations

from urllib.parse import parse_qsl, unquote, urlsplit

from .protocols import PROTOCOLS, make_parser

__all__ = ["parse_serial_url"]

_PARITY_NAMES = {"none": "N", "even": "E", "odd": "O", "mark": "M", "space": "S"}


def parse_serial_url(url: str) -> tuple[str, dict]:
    """``(path, options)`` for ``SerialSource`` from a ``serial://`` URL (see the module docstring)."""
    parts = urlsplit(url)
    if parts.scheme != "serial":
        raise ValueError(f"{url!r}: expected a serial:// URL, e.g. serial:///dev/ttyUSB0?baud=115200")
    path = unquote(parts.netloc + parts.path)
    if not path:
        raise ValueError(f"{url!r}: no port path, e.g. serial:///dev/ttyUSB0")
    query: dict[str, str] = {}
    for key, value in parse_qsl(parts.query, keep_blank_values=True):
        if key in query:
            raise ValueError(f"{url!r}: option {key!r} given twice")
        query[key] = value
    options: dict = {}
    if "baud" in query:
        baud = query.pop("baud")
        if not baud.isdigit() or int(baud) <= 0:
            raise ValueError(f"{url!r}: baud must be a positive integer, got {baud!r}")
        options["baud"] = int(baud)
    if "parity" in query:
        parity = query.pop("parity")
        code = _PARITY_NAMES.get(parity.lower(), parity.upper())
        if code not in ("N", "E", "O", "M", "S"):
            raise ValueError(f"{url!r}: parity must be N, E, O, M or S (or none/even/odd/mark/space), got {parity!r}")
        options["parity"] = code
    if "rate" in query:
        rate = query.pop("rate")
        try:
            rate_hz = float(rate)
        except ValueError:
            rate_hz = float("nan")
        if not 0.0 < rate_hz < float("inf"):
            raise ValueError(f"{url!r}: rate must be a positive number of Hz, got {rate!r}")
        options["rate_hz"] = rate_hz
    protocol = query.pop("protocol", "auto")
    if protocol not in PROTOCOLS:
        raise ValueError(f"{url!r}: unknown protocol {protocol!r}; expected one of {', '.join(PROTOCOLS)}")
    options["protocol"] = protocol
    try:
        make_parser(protocol, **query)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{url!r}: {exc}") from None
    options.update(query)
    return path, options
