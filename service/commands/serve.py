"""imutrack serve: track a source and serve its orientation over HTTP."""

from __future__ import annotations

import argparse
import signal
import socket

from imutrack.drivers import open_source
from imutrack.errors import ImutrackError
from imutrack.orientation.fusion import MODES, FusionFilter

__all__ = ["add_parser"]


def add_parser(commands) -> None:
    serve = commands.add_parser("serve", help="track a source and serve its orientation over HTTP")
    serve.add_argument("--source", default="sim", help="source URL (default: sim, the simulated IMU)")
    serve.add_argument("--mode", default="auto", choices=MODES, help="estimator mode (default: auto, from the sensors the source has)")
    serve.add_argument("--host", default="127.0.0.1", help="address to listen on (default: 127.0.0.1)")
    serve.add_argument("--port", type=int, default=8000, help="TCP port (default: 8000; 0 picks a free one)")
    serve.add_argument("--log-level", default="warning", choices=["critical", "error", "warning", "info", "debug"])
    serve.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    import uvicorn

    from ..app import create_app
    from ..tracker import Tracker

    source = open_source(args.source)
    tracker = Tracker(source, FusionFilter(mode=args.mode))
    # Bind here, so that --port 0 picks a free port and the real one is printed.
    try:
        sock = socket.create_server((args.host, args.port))
    except OSError as exc:
        raise ImutrackError(f"cannot listen on {args.host}:{args.port}: {exc.strerror}") from None
    host, port = sock.getsockname()[:2]
    print(f"imutrack: serving {source.name} on http://{host}:{port} (GET /, /orientation, /stream, /health, /docs)", flush=True)
    # Live streams never end by themselves: give them 2 s to go when the server stops.
    config = uvicorn.Config(create_app(tracker), log_level=args.log_level, access_log=False, timeout_graceful_shutdown=2)
    # uvicorn shuts down gracefully on SIGINT/SIGTERM and then re-raises the signal
    # to the handlers that were there before; make those a no-op so that a requested
    # stop ends the command with status 0 instead of a KeyboardInterrupt.
    for stop_signal in (signal.SIGINT, signal.SIGTERM):
        signal.signal(stop_signal, lambda *_: None)
    uvicorn.Server(config).run(sockets=[sock])
    print("imutrack: stopped", flush=True)
    return 0
