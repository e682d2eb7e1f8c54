"""The service's settings: one pydantic-settings object, from flags, environment and defaults.

Every setting is read, in order of precedence, from

1. the flag of ``imutrack serve`` (``--buffer-capacity 4096``),
2. the environment variable ``IMUTRACK_<NAME>`` (``IMUTRACK_BUFFER_CAPACITY=4096``),
3. the default below.

Each field's description gives its unit. ``DEFAULTS`` holds the defaults alone (no
environment read), for the service's classes to default to. ``Settings.resolve`` validates
the whole set and turns a bad value into one line that names the flag and the variable.
"""

from __future__ import annotations

from pathlib import Path
from typing import Literal

from pydantic import Field, ValidationError
from pydantic_settings import BaseSettings, SettingsConfigDict

from imutrack.errors import ConfigError
from imutrack.orientation.fusion.modes import Mode

__all__ = ["DEFAULTS", "ENV_PREFIX", "Settings"]

ENV_PREFIX = "IMUTRACK_"


class Settings(BaseSettings):
    """How ``imutrack serve`` runs: what it tracks, where it listens, and its bounds."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, frozen=True)

    source: str = Field("sim", description="source URL (README: Sources)")
    mode: Mode = Field("auto", description="estimator mode; auto: from the sensors the source has")
    params: Path | None = Field(None, description="estimator parameters: a JSON or TOML file of FusionParams names "
                                "and values (none: the documented set)")
    host: str = Field("127.0.0.1", description="address to listen on (loopback unless told otherwise)")
    port: int = Field(8000, ge=0, le=65535, description="TCP port; 0 picks a free one")
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        "warning", description="uvicorn's log level")
    buffer_capacity: int = Field(8192, ge=1, description="samples queued between the source and the estimator; "
                                 "more are refused and counted")
    stale_after_s: float = Field(1.0, gt=0.0,
                                 description="s without a sample after which the source is reported not live")
    push_max_bytes: int = Field(8 * 1024 * 1024, ge=1,
                                description="bytes, the largest pushed body accepted (413 above)")
    stream_keepalive_s: float = Field(10.0, gt=0.0,
                                      description="s without an estimate after which /stream sends a keepalive comment")
    shutdown_grace_s: float = Field(2.0, ge=0.0,
                                    description="s that open streams are given to end when the server stops")

    @classmethod
    def resolve(cls, **flags) -> Settings:
        """Flags (None: not given) over ``IMUTRACK_*`` over defaults; ConfigError in one line if invalid."""
        try:
            return cls(**{name: value for name, value in flags.items() if value is not None})
        except ValidationError as exc:
            problems = []
            for error in exc.errors():
                name = str(error["loc"][0]) if error["loc"] else "settings"
                problems.append(f"{flag(name)} ({ENV_PREFIX}{name.upper()}): {error['msg']}, "
                                f"got {error.get('input')!r}")
            raise ConfigError("; ".join(problems)) from None


def flag(name: str) -> str:
    """The command-line flag of setting ``name``: buffer_capacity -> --buffer-capacity."""
    return "--" + name.replace("_", "-")


#: The defaults alone, read from no environment.
DEFAULTS = Settings.model_construct()
