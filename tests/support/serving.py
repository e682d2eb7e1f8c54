"""Test helpers: a real uvicorn server on 127.0.0.1 in a background thread."""

from __future__ import annotations

import json
import socket
import threading
import urllib.error
import urllib.request
from contextlib import contextmanager

import uvicorn

from . import wait_for


@contextmanager
def running_server(app):
    """Serve ``app`` with uvicorn on a free 127.0.0.1 port; yields the base URL."""
    sock = socket.create_server(("127.0.0.1", 0))
    port = sock.getsockname()[1]
    server = uvicorn.Server(uvicorn.Config(app, log_level="warning", access_log=False, timeout_graceful_shutdown=2))
    thread = threading.Thread(target=server.run, kwargs={"sockets": [sock]}, daemon=True)
    thread.start()
    try:
        wait_for(lambda: server.started, "uvicorn to start")
        yield f"http://127.0.0.1:{port}"
    finally:
        server.should_exit = True
        thread.join(10)
        sock.close()


def get_json(url: str) -> tuple[int, dict]:
    """(status, decoded JSON body) of GET url."""
    status, body, _ = request_json(url)
    return status, body


def post_json(url: str, body: bytes = b"", method: str = "POST") -> tuple[int, dict]:
    """(status, decoded JSON body) of a POST (or ``method``) of ``body`` to url."""
    status, answer, _ = request_json(url, method, body)
    return status, answer


def request_json(url: str, method: str = "GET", body: bytes | None = None) -> tuple[int, dict, dict]:
    """(status, decoded JSON body, headers) of any request, error statuses included."""
    headers = {} if body is None else {"Content-Type": "application/json"}
    request = urllib.request.Request(url, data=body, method=method, headers=headers)
    try:
        with urllib.request.urlopen(request, timeout=10) as response:
            return response.status, json.loads(response.read()), dict(response.headers)
    except urllib.error.HTTPError as error:
        return error.code, json.loads(error.read()), dict(error.headers)
