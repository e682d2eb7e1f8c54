"""Phone source URLs -> Source objects (for ``imutrack serve --source URL``).

    sensorserver://HOST[:PORT]?sensors=gyr,acc,mag&max_age=0.1     SensorServer (port 8080)
    phyphox://HOST[:PORT]?gyro=gyrX,gyrY,gyrZ,gyr_time&acc=accX,accY,accZ,acc_time&mag=none&max_age=0.1
                                                                   phyphox remote access (port 8080;
                                                                   iOS serves on 80)
    sensorlogger:?platform=android|ios&standardised=false&max_age=0.1
                                                                   Sensor Logger HTTP push (the phone
                                                                   POSTs to the service's endpoint)

``open_phone_source(url)`` returns the Source; bad input raises ValueError naming the URL
and what is wrong. ``PHONE_SCHEMES`` lists the schemes handled here.
"""

from __future__ import annotations

import math
from urllib.parse import parse_qsl, urlsplit

from ..source import Source
from .phyphox import DEFAULT_BUFFERS, PhyphoxSource
from .sensorlogger import SensorLoggerPushSource
from .sensorserver import SensorServerSource

__all__ = ["open_phone_source", "PHONE_SCHEMES"]

PHONE_SCHEMES = ("sensorserver", "phyphox", "sensorlogger")
_DEFAULT_PORT = {"sensorserver": 8080, "phyphox": 8080}
_BOOLEANS = {"true": True, "1": True, "yes": True, "false": False, "0": False, "no": False}


def _query(url: str, query: str) -> dict[str, str]:
    options: dict[str, str] = {}
    for key, value in parse_qsl(query, keep_blank_values=True):
        if key in options:
            raise ValueError(f"{url!r}: option {key!r} given twice")
        options[key] = value
    return options


def _max_age(url: str, options: dict[str, str]) -> dict:
    if "max_age" not in options:
        return {}
    raw = options.pop("max_age")
    try:
        value = float(raw)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and value > 0.0):
        raise ValueError(f"{url!r}: max_age must be a positive number of seconds, got {raw!r}")
    return {"max_age": value}


def _host_port(url: str, scheme: str, parts) -> tuple[str, int]:
    try:
        port = parts.port
    except ValueError:
        raise ValueError(f"{url!r}: the port must be a number in 1..65535") from None
    if not parts.hostname:
        raise ValueError(f"{url!r}: no phone address, e.g. {scheme}://192.168.1.20:{_DEFAULT_PORT[scheme]}")
    return parts.hostname, port or _DEFAULT_PORT[scheme]


def _no_more(url: str, options: dict[str, str], takes: str) -> None:
    if options:
        raise ValueError(f"{url!r}: unknown option(s) {', '.join(sorted(options))} (takes {takes})")


def open_phone_source(url: str) -> Source:
    """The phone Source a URL names (see the module docstring); ValueError if it is bad."""
    parts = urlsplit(url.strip())
    scheme = parts.scheme
    if scheme not in PHONE_SCHEMES:
        raise ValueError(f"{url!r}: not a phone source URL ({', '.join(s + ':' for s in PHONE_SCHEMES)})")
    options = _query(url, parts.query)
    common = _max_age(url, options)
    try:
        if scheme == "sensorserver":
            host, port = _host_port(url, scheme, parts)
            sensors = options.pop("sensors", "gyr,acc,mag")
            _no_more(url, options, "sensors, max_age")
            return SensorServerSource(host, port, sensors=[s.strip() for s in sensors.split(",")], **common)
        if scheme == "phyphox":
            host, port = _host_port(url, scheme, parts)
            buffers = {}
            for option, kind in (("gyro", "gyr"), ("acc", "acc"), ("mag", "mag")):
                raw = options.pop(option, None)
                if raw is None:
                    buffers[option] = DEFAULT_BUFFERS[kind]
                elif raw.lower() == "none" and option != "gyro":
                    buffers[option] = None
                else:
                    buffers[option] = tuple(name.strip() for name in raw.split(","))
            _no_more(url, options, "gyro, acc, mag, max_age")
            return PhyphoxSource(host, port, **buffers, **common)
        if parts.netloc or parts.path:
            raise ValueError(f"{url!r}: sensorlogger takes no address (the phone pushes), e.g. sensorlogger:?platform=ios")
        platform = options.pop("platform", "android").lower()
        raw = options.pop("standardised", "false").lower()
        if raw not in _BOOLEANS:
            raise ValueError(f"{url!r}: standardised must be true or false, got {raw!r}")
        _no_more(url, options, "platform, standardised, max_age")
        return SensorLoggerPushSource(platform=platform, standardised=_BOOLEANS[raw], **common)
    except ValueError as exc:
        if repr(url) in str(exc):
            raise
        raise ValueError(f"{url!r}: {exc}") from None
