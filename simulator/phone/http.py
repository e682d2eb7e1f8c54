"""The small HTTP server the phone emulators answer with (phyphox's remote access, SensorServer's web page).

``HttpServer(respond, host, port)`` serves HTTP/1.1 on a thread; each request is handed to
``respond(method, target, body)`` with ``target`` exactly as sent in the request line (not
parsed or decoded: each emulator parses it the way its app does), which returns
``(status, content_type, body bytes, extra headers)``. Bound to 127.0.0.1 by default (port 0:
any free port; ``port`` is the bound one). ``stop()`` then ``start()`` again serves on the
same port (the phone left the network and came back).
"""

from __future__ import annotations

import contextlib
import socket
import sys
import threading
from collections.abc import Callable
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer

__all__ = ["HttpServer", "Reply"]

#: What a responder returns: (HTTP status, Content-Type, body, extra headers).
Reply = tuple[int, str, bytes, dict[str, str]]
_MAX_BODY = 1 << 20  # bytes read of a request body


class _Server(ThreadingHTTPServer):
    request_queue_size = 64  # a listen backlog for concurrent clients (socketserver's default is 5)

    def handle_error(self, request, client_address) -> None:
        """A client that went away mid-reply (a timeout, the phone "leaving") is not an error."""
        error = sys.exc_info()[1]
        if not isinstance(error, (ConnectionError, TimeoutError)):
            super().handle_error(request, client_address)


class HttpServer:
    """Serves ``respond`` over HTTP on ``host:port`` from a thread; see the module docstring."""

    def __init__(self, respond: Callable[[str, str, bytes], Reply], host: str = "127.0.0.1", port: int = 0) -> None:
        self.respond = respond
        self.host = host
        self.port = port
        self.requests = 0
        self._server: ThreadingHTTPServer | None = None
        self._thread: threading.Thread | None = None
        self._open: set[socket.socket] = set()  # connections being served (closed by stop)
        self._lock = threading.Lock()

    def start(self) -> HttpServer:
        owner = self

        class Handler(BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def setup(self) -> None:
                super().setup()
                with owner._lock:
                    owner._open.add(self.connection)

            def finish(self) -> None:
                with owner._lock:
                    owner._open.discard(self.connection)
                super().finish()

            def _answer(self) -> None:
                owner.requests += 1
                length = min(int(self.headers.get("Content-Length") or 0), _MAX_BODY)
                body = self.rfile.read(length) if length else b""
                status, content_type, payload, headers = owner.respond(self.command, self.path, body)
                self.send_response(status)
                self.send_header("Content-Type", content_type)
                self.send_header("Content-Length", str(len(payload)))
                for name, value in headers.items():
                    self.send_header(name, value)
                self.end_headers()
                self.wfile.write(payload)
                if headers.get("Connection", "").lower() == "close":
                    self.close_connection = True

            do_GET = do_POST = _answer

            def log_message(self, *args) -> None:
                pass

        server = self._server = _Server((self.host, self.port), Handler)
        server.daemon_threads = True
        self.port = server.server_address[1]
        self._thread = threading.Thread(target=server.serve_forever, args=(0.05,), daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        server, self._server = self._server, None
        if server is not None:
            server.shutdown()
            server.server_close()
        with self._lock:
            for connection in self._open:  # keep-alive connections go too: the phone left
                with contextlib.suppress(OSError):
                    connection.shutdown(socket.SHUT_RDWR)
            self._open.clear()
        if self._thread is not None:
            self._thread.join(10.0)
            self._thread = None
