"""Source URLs -> Source objects.

    sim                                   the simulated IMU (profile "random", 200 Hz)
    sim:PROFILE?rate=200&seed=0&speed=1   a given motion profile, rate (Hz), seed, speed
    replay:FILE?speed=1&loop=false        a recorded log, paced by its timestamps
                                          (speed=max: as fast as possible; format=, sort=;
                                          a raw serial capture: protocol=P&rate=HZ)
    serial:///dev/ttyUSB0?baud=115200&protocol=auto
                                          a serial IMU (protocols: drivers.protocols; more
                                          options in drivers.url)
    sensorserver://PHONE:8080             the Android app SensorServer (WebSocket)
    phyphox://PHONE:8080                  phyphox's remote access (REST polling)
    sensorlogger:?platform=android        Sensor Logger's HTTP push: the phone POSTs to
                                          this service's /push/sensorlogger
(phone URL options: drivers.phone.url)
"""

from __future__ import annotations

from urllib.parse import parse_qsl

from imutrack.drivers.source import Source
from imutrack.errors import SourceUrlError
from imutrack.simulator.profiles import PROFILES
from imutrack.simulator.source import SimSource

__all__ = ["SourceUrlError", "open_source"]


def _split(url: str) -> tuple[str, str, dict[str, str]]:
    """"kind:target?a=1&b=2" -> ("kind", "target", {"a": "1", "b": "2"}); target and query optional."""
    head, _, query = url.partition("?")
    scheme, _, target = head.partition(":")
    return scheme, target, dict(parse_qsl(query, keep_blank_values=True))


def _number(options: dict[str, str], key: str, default: float, url: str, kind=float):
    raw = options.pop(key, None)
    if raw is None:
        return default
    try:
        return kind(raw)
    except ValueError:
        raise SourceUrlError(f"{url}: option {key}={raw!r} is not a number") from None


def _open_sim(target: str, options: dict[str, str], url: str) -> Source:
    profile = target or "random"
    if profile not in PROFILES:
        raise SourceUrlError(f"{url}: unknown motion profile {profile!r}; known: {', '.join(PROFILES)}")
    rate = _number(options, "rate", 200.0, url)
    seed = _number(options, "seed", 0, url, int)
    speed = _number(options, "speed", 1.0, url)
    if options:
        raise SourceUrlError(f"{url}: unknown option(s) {', '.join(sorted(options))} (sim takes rate, seed, speed)")
    try:
        return SimSource(profile, rate_hz=rate, seed=seed, speed=speed)
    except ValueError as exc:
        raise SourceUrlError(f"{url}: {exc}") from None


def _open_replay(target: str, options: dict[str, str], url: str) -> Source:
    from imutrack.drivers.logs import LogFormatError, MissingDependencyError
    from imutrack.drivers.replay import ReplaySource, parse_replay_url

    try:
        return ReplaySource(**parse_replay_url(url))
    except (LogFormatError, MissingDependencyError, ValueError) as exc:
        raise SourceUrlError(str(exc)) from None
    except OSError as exc:
        raise SourceUrlError(f"{target}: {exc.strerror or exc}") from None


def _open_serial(target: str, options: dict[str, str], url: str) -> Source:
    from imutrack.drivers.serial_source import SerialSource
    from imutrack.drivers.url import parse_serial_url

    try:
        path, serial_options = parse_serial_url(url)
        return SerialSource(path, **serial_options)
    except ValueError as exc:
        raise SourceUrlError(str(exc)) from None


def _open_phone(target: str, options: dict[str, str], url: str) -> Source:
    from imutrack.drivers.phone.url import open_phone_source

    try:
        return open_phone_source(url)
    except ValueError as exc:
        raise SourceUrlError(str(exc)) from None


_OPENERS = {
    "sim": _open_sim,
    "replay": _open_replay,
    "serial": _open_serial,
    "sensorserver": _open_phone,
    "phyphox": _open_phone,
    "sensorlogger": _open_phone,
}


def open_source(url: str) -> Source:
    """The Source a URL names; SourceUrlError with the reason otherwise."""
    scheme, target, options = _split(url.strip())
    opener = _OPENERS.get(scheme)
    if opener is None:
        raise SourceUrlError(f"{url}: unknown source kind {scheme!r}; known: {', '.join(_OPENERS)}")
    return opener(target, options, url)
