"""``--params FILE``: FusionParams from a JSON or TOML file.

The file is one table of FusionParams names and values (units as in
orientation/fusion/params.py); names left out keep their defaults:

    # params.toml                       // params.json
    tau_acc = 2.0     # s               {"tau_acc": 2.0, "bias_motion": false}
    bias_motion = false

The format follows the extension (.json, .toml). Anything wrong (the file missing or
unreadable, not valid JSON/TOML, an unknown key, a wrong type, a value out of range) is a
ConfigError that names the file and the key.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from imutrack.errors import ConfigError
from imutrack.orientation.fusion import FusionParams

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

__all__ = ["load_params"]


def load_params(path: str | Path) -> FusionParams:
    """The FusionParams a .json or .toml file gives; ConfigError naming the file and key otherwise."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in (".json", ".toml"):
        raise ConfigError(f"{path}: a parameter file is .json or .toml, not {suffix or 'without an extension'}")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{path}: {getattr(exc, 'strerror', None) or exc}") from None
    try:
        values = json.loads(text, object_pairs_hook=_unique_keys) if suffix == ".json" else tomllib.loads(text)
        return FusionParams.from_dict(values)
    except json.JSONDecodeError as exc:
        raise ConfigError(f"{path}:{exc.lineno}:{exc.colno}: not valid JSON: {exc.msg}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{path}: not valid TOML: {exc}") from None
    except ConfigError as exc:
        raise ConfigError(f"{path}: {exc}") from None


def _unique_keys(pairs: list[tuple[str, object]]) -> dict:
    """A JSON object as a dict; a key given twice is an error (TOML refuses it too)."""
    values: dict = {}
    for key, value in pairs:
        if key in values:
            raise ConfigError(f"key {key!r} is given twice")
        values[key] = value
    return values
