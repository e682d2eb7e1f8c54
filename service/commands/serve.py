"""imutrack serve: track a source and serve its orientation over HTTP.

Every flag is a setting of service.settings.Settings (``--buffer-capacity`` is
``buffer_capacity``, also ``IMUTRACK_BUFFER_CAPACITY``): a flag given wins over the
environment, the environment over the default. ``--params FILE`` tunes the estimator.
"""

from __future__ import annotations

import argparse
import signal
import socket
import typing

from imutrack.drivers import open_source
from imutrack.errors import ImutrackError
from imutrack.orientation.fusion import FusionFilter

from ..params_file import load_params
from ..settings import DEFAULTS, ENV_PREFIX, Settings, flag

__all__ = ["add_parser"]


def add_parser(commands) -> None:
    serve = commands.add_parser(
        "serve",
        help="track a source and serve its orientation over HTTP",
        description="Track a source and serve its orientation over HTTP. Each flag may also be given as the "
        f"environment variable {ENV_PREFIX}<NAME> (e.g. {ENV_PREFIX}PORT); a flag wins over the environment.",
    )
    for name, field in Settings.model_fields.items():
        choices = typing.get_args(field.annotation) if typing.get_origin(field.annotation) is typing.Literal else None
        what = f"{field.description}; one of {', '.join(choices)}" if choices else field.description
        default = getattr(DEFAULTS, name)
        # No argparse default and no type: Settings validates flags and environment alike.
        serve.add_argument(
            flag(name),
            dest=name,
            metavar="FILE" if name == "params" else name.rsplit("_", 1)[-1].upper(),
            help=f"{what} (default: {'none' if default is None else default}; "
            f"env {ENV_PREFIX}{name.upper()})".replace("%", "%%"),
        )
    serve.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from ..app import create_app
    from ..tracker import Tracker

    settings = Settings.resolve(**{name: getattr(args, name) for name in Settings.model_fields})
    params = None if settings.params is None else load_params(settings.params)
    source = open_source(settings.source)
    estimator = FusionFilter(params, mode=settings.mode)
    tracker = Tracker(source, estimator, buffer_capacity=settings.buffer_capacity, stale_after_s=settings.stale_after_s)
    # Bind here, so that --port 0 picks a free port and the real one is printed.
    try:
        sock = socket.create_server((settings.host, settings.port))
    except OSError as exc:
        raise ImutrackError(f"cannot listen on {settings.host}:{settings.port}: {exc.strerror}") from None
    host, port = sock.getsockname()[:2]
    print(f"imutrack: serving {source.name} on http://{host}:{port} (GET /, /orientation, /stream, /health, /docs)",
          flush=True)
    # Live streams never end by themselves: they are given shutdown_grace_s to go when the server stops.
    config = uvicorn.Config(
        create_app(tracker, settings),
        log_level=settings.log_level,
        access_log=False,
        # uvicorn annotates this int, but hands it to asyncio.timeout, which takes seconds as a float
        timeout_graceful_shutdown=settings.shutdown_grace_s,  # type: ignore[arg-type]
    )
    # uvicorn shuts down gracefully on SIGINT/SIGTERM and then re-raises the signal
    # to the handlers that were there before; make those a no-op so that a requested
    # stop ends the command with status 0 instead of a KeyboardInterrupt.
    for stop_signal in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop_signal, lambda *_: None)
    uvicorn.Server(config).run(sockets=[sock])
    print("imutrack: stopped", flush=True)
    return 0
