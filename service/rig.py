"""``--config rig.toml``: the devices of a rig, each with its own estimator settings, and the server's settings.

    # rig.toml
    [server]                       # any setting of imutrack serve by its name (service.settings)
    port = 8000
    publish_hz = 100
    mode = "imu"                   # the devices' mode and params unless one sets its own

    [devices.thigh]                # the first device: the one /orientation means
    source = "serial:///dev/serial/by-id/usb-FTDI_A-if00?protocol=imuline"
    mode = "marg"                  # gyro, imu, marg or auto
    params = "thigh-params.toml"   # a --params file (relative to this file) ...
    calibration = "thigh-cal.toml" # a calibration file (imutrack calibrate), relative to this file

    [devices.shank]
    source = "sim:random"
    [devices.shank.params]         # ... or the parameters themselves (FusionParams names)
    tau_acc = 2.0

Devices keep the order of the file. Flags and ``IMUTRACK_*`` variables win over ``[server]``,
which wins over the defaults; ``--source`` and a rig's devices cannot be given together.
Everything is checked before any device is opened: an unknown table or key, a wrong type, a
value out of range, a bad mode, a params or calibration file that cannot be read is a
ConfigError that names the file and, where it can be found, the line
(``rig.toml:12: devices.shank: unknown key 'sorce'; the keys are ...``). TOML syntax errors carry
the line and column the parser reports.
"""

from __future__ import annotations

import re
import sys
from dataclasses import dataclass
from pathlib import Path

from pydantic import ValidationError

from imutrack.errors import ConfigError
from imutrack.orientation.fusion import FusionParams
from imutrack.orientation.fusion.modes import MODES

from .devices import DeviceSpec, check_name
from .params_file import load_params
from .settings import Settings

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["DEVICE_KEYS", "Rig", "SERVER_KEYS", "load_rig"]

#: The keys of a [devices.NAME] table.
DEVICE_KEYS = ("source", "mode", "params", "calibration")
#: The keys of [server]: every setting but those that say which devices there are.
SERVER_KEYS = tuple(name for name in Settings.model_fields if name not in ("source", "config"))
_HEADER = re.compile(r"^\s*\[\[?\s*([^\]]+?)\s*\]\]?\s*(#.*)?$")
_KEY = re.compile(r"^\s*([A-Za-z0-9_\-.\"' ]+?)\s*=")


@dataclass(frozen=True)
class Rig:
    """What a rig file gives: the [server] values (validated, not yet over flags and environment) and
    the devices in file order."""

    path: Path
    server: dict
    devices: tuple[DeviceSpec, ...]


class _Lines:
    """Where a table or key is in the text: the line of ``[a.b]`` or of ``key =`` under it (dotted keys
    and quoted names of the plain kind included), or None."""

    def __init__(self, text: str) -> None:
        self._lines: dict[tuple[str, ...], int] = {}
        table: tuple[str, ...] = ()
        for number, line in enumerate(text.splitlines(), start=1):
            header = _HEADER.match(line)
            if header:
                table = _path(header.group(1))
                self._lines.setdefault(table, number)
                continue
            key = _KEY.match(line)
            if key:
                self._lines.setdefault((*table, *_path(key.group(1))), number)

    def of(self, *path: str) -> int | None:
        return self._lines.get(path)


def _path(dotted: str) -> tuple[str, ...]:
    return tuple(part.strip().strip("\"'") for part in dotted.split("."))


class _Problems:
    """Errors of one file, each with its line where known."""

    def __init__(self, path: Path, lines: _Lines) -> None:
        self.path = path
        self.lines = lines

    def error(self, message: str, *where: str) -> ConfigError:
        line = None
        for depth in range(len(where), 0, -1):  # the key's line, else its table's
            line = self.lines.of(*where[:depth])
            if line is not None:
                break
        place = f"{self.path}:{line}" if line is not None else str(self.path)
        return ConfigError(f"{place}: {message}")


def load_rig(path: str | Path) -> Rig:
    """The Rig a TOML file describes (see the module docstring); ConfigError naming file and line."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        document = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    problems = _Problems(path, _Lines(text))
    unknown = [key for key in document if key not in ("server", "devices")]
    if unknown:
        raise problems.error(f"unknown table or key {unknown[0]!r}; a rig file has [server] and [devices.NAME] "
                             "tables", unknown[0])
    server = _server(document.get("server", {}), path.parent, problems)
    devices = document.get("devices")
    if not isinstance(devices, dict) or not devices:
        raise problems.error("no devices: give at least one [devices.NAME] table with a source", "devices")
    specs = tuple(_device(name, table, path.parent, problems) for name, table in devices.items())
    return Rig(path, server, specs)


def _server(table, base: Path, problems: _Problems) -> dict:
    if not isinstance(table, dict):
        raise problems.error("server must be a table ([server])", "server")
    for key in table:
        if key not in SERVER_KEYS:
            hint = " (devices are [devices.NAME] tables)" if key in ("source", "config") else ""
            raise problems.error(f"server: unknown key {key!r}{hint}; the keys are {', '.join(SERVER_KEYS)}",
                                 "server", key)
    try:  # the values alone: model_validate reads no environment
        Settings.model_validate(table)
    except ValidationError as exc:
        first = exc.errors()[0]
        key = str(first["loc"][0]) if first["loc"] else ""
        raise problems.error(f"server.{key}: {first['msg']}, got {first.get('input')!r}", "server", key) from None
    values = dict(table)
    if "params" in values:  # a file name in a rig file is relative to the rig file
        values["params"] = base / values["params"]
    return values


def _device(name: str, table, base: Path, problems: _Problems) -> DeviceSpec:
    where = ("devices", name)
    try:
        check_name(name, "a [devices.NAME] table")
    except ConfigError as exc:
        raise problems.error(str(exc), *where) from None
    if not isinstance(table, dict):
        raise problems.error(f"devices.{name} must be a table ([devices.{name}])", *where)
    for key in table:
        if key not in DEVICE_KEYS:
            raise problems.error(f"devices.{name}: unknown key {key!r}; the keys are {', '.join(DEVICE_KEYS)}",
                                 *where, key)
    source = table.get("source")
    if not isinstance(source, str) or not source.strip():
        raise problems.error(f"devices.{name}: source must be a source URL (text), e.g. \"sim\"",
                             *where, "source")
    mode = table.get("mode")
    if mode is not None and mode not in MODES:
        raise problems.error(f"devices.{name}.mode must be one of {', '.join(MODES)}, got {mode!r}", *where, "mode")
    params = None
    if "params" in table:
        params = _params(table["params"], base, problems, *where, "params")
    calibration = None
    if "calibration" in table:
        given = table["calibration"]
        if not isinstance(given, str) or not given:
            raise problems.error(f"devices.{name}.calibration must be a file name", *where, "calibration")
        calibration = base / given
        if not calibration.is_file():
            raise problems.error(f"devices.{name}.calibration: no file {str(calibration)!r}", *where, "calibration")
    line = problems.lines.of(*where)
    origin = f"{problems.path}:{line}" if line is not None else str(problems.path)
    return DeviceSpec(name, source.strip(), mode, params, calibration, origin)


def _params(value, base: Path, problems: _Problems, *where: str) -> FusionParams:
    label = ".".join(where)
    try:
        if isinstance(value, str):
            return load_params(base / value)
        if isinstance(value, dict):
            return FusionParams.from_dict(value)
    except ConfigError as exc:
        raise problems.error(f"{label}: {exc}", *where) from None
    raise problems.error(f"{label} must be a parameter file's name or a table of parameters", *where)
