"""Who may use the service: the Host, the token and the origin of every request, checked before any route.

``Guard`` is the app's outermost middleware (service.app.create_app). In order:

    Host     the Host header must name loopback (127.0.0.1, ::1, localhost), the ``--host``
             value, or an ``--allow-host`` entry; on a wildcard bind (0.0.0.0, ::) also any IP
             address (the address the client dialled: DNS rebinding needs a name).
             Otherwise 400 ``bad_host``: a page of a rebound name reads nothing.
    token    when the service has a token (always beyond loopback, see Settings.token), each
             request carries it as ``Authorization: Bearer T``, ``?token=T`` (for clients that
             can only set a URL, such as Sensor Logger's push URL) or the cookie ``imutrack_token``;
             otherwise 401 ``unauthorized``. A response to a request that brought a good
             ``?token=`` sets that cookie (HttpOnly, SameSite=Strict), so the page keeps it.
    origin   a state-changing request (POST, PUT, PATCH, DELETE) whose ``Origin`` (without one,
             ``Referer``) is neither the server's own (its host and port are those of the Host
             header) nor a ``--cors`` origin gets 403 ``cross_origin``. A request with neither
             header does not come from a page (curl, a phone app) and passes.

WebSockets (``/ws``, ``/devices/NAME/ws``, ``/relative/ws``) pass the same Host and token checks,
and every WebSocket is held to the origin rule, whatever it does: browsers let a page of any
origin open a WebSocket to any server, with the cookie, and the same-origin policy does not
cover what it reads. A refused handshake gets the error body with its status (400, 401, 403) as
the HTTP response, through the ASGI WebSocket denial response (uvicorn gives it), else a close
with code 1008 (policy violation) before the handshake completes.

CORS is off unless ``--cors ORIGIN`` names origins; then Starlette's CORSMiddleware, inside
this one, answers their preflights (which carry no token and change nothing, so they pass
the token check) and marks the responses they may read.

Everything that can be is computed once, in ``__init__``; per request the guard reads the
headers once, and a Host value seen before costs one dict lookup.
"""

from __future__ import annotations

import hmac
import ipaddress
from http.cookies import SimpleCookie
from urllib.parse import parse_qs

from .api.errors import error_response
from .settings import Settings

__all__ = ["COOKIE", "STATE_CHANGING", "Guard"]

#: The cookie that keeps the token for the page.
COOKIE = "imutrack_token"
#: Methods that may change the service's state: they must come from its own origin.
STATE_CHANGING = frozenset({"POST", "PUT", "PATCH", "DELETE"})
_DEFAULT_PORT = {"http": 80, "https": 443}
_LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
_TOKEN_HINT = ("this service needs its token: send 'Authorization: Bearer TOKEN' or '?token=TOKEN' "
               "(imutrack serve prints the URL that carries it)")
_HOST_CACHE_SIZE = 1024  # Host values remembered (a client cannot grow it without bound)


def _split_host(authority: str) -> tuple[str, int | None]:
    """'Example.org:8000' -> ('example.org', 8000); '[::1]:80' -> ('::1', 80); no port -> None."""
    authority = authority.strip().lower()
    if authority.startswith("["):
        end = authority.find("]")
        name, rest = (authority[1:end], authority[end + 1:]) if end > 0 else (authority, "")
        port_text = rest[1:] if rest.startswith(":") else ""
    else:
        name, _, port_text = authority.partition(":")
    try:
        port = int(port_text) if port_text else None
    except ValueError:
        port = -1  # matches no origin
    return name, port


async def _refuse(response, scope, receive, send) -> None:
    """Answer with ``response`` (an error body): as the HTTP response, also to a WebSocket handshake
    where the server has the denial-response extension; otherwise close the WebSocket (1008)."""
    if scope["type"] == "websocket" and "websocket.http.response" not in scope.get("extensions", {}):
        await send({"type": "websocket.close", "code": 1008})
        return
    await response(scope, receive, send)


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


class Guard:
    """ASGI middleware checking Host, token and origin (see the module docstring) from ``settings``."""

    def __init__(self, app, settings: Settings) -> None:
        self.app = app
        bound = settings.host.strip("[]").lower()
        self._any_ip = bound in ("0.0.0.0", "::", "")
        self._names = frozenset((*_LOOPBACK_NAMES, bound, *settings.allow_host))
        self._host_ok: dict[bytes, bool] = {}
        self._token = None if settings.token is None else settings.token.encode()
        self._cors = frozenset(settings.cors)
        self._cookie_header = None if settings.token is None else (
            f"{COOKIE}={settings.token}; Path=/; HttpOnly; SameSite=Strict".encode())

    async def __call__(self, scope, receive, send) -> None:
        kind = scope["type"]
        if kind not in ("http", "websocket"):  # lifespan
            await self.app(scope, receive, send)
            return
        host = origin = referer = authorization = cookie = preflight = None
        for name, value in scope["headers"]:
            if name == b"host":
                host = value
            elif name == b"origin":
                origin = value
            elif name == b"referer":
                referer = value
            elif name == b"authorization":
                authorization = value
            elif name == b"cookie":
                cookie = value
            elif name == b"access-control-request-method":
                preflight = value
        if host is None or not self._host_allowed(host):
            shown = "none" if host is None else repr(host.decode("latin-1"))
            await _refuse(error_response(400, "bad_host", f"Host {shown} is not a name of this service; start it "
                                         "with --allow-host NAME to accept that name"), scope, receive, send)
            return
        method = scope.get("method", "GET")  # a WebSocket's handshake is a GET
        from_cors = origin is not None and origin.decode("latin-1").lower() in self._cors
        set_cookie = False
        if self._token is not None and not (method == "OPTIONS" and preflight is not None and from_cors):
            verdict = self._token_verdict(authorization, cookie, scope["query_string"])
            if verdict is None:
                await _refuse(error_response(401, "unauthorized", _TOKEN_HINT, headers={"WWW-Authenticate": "Bearer"}),
                              scope, receive, send)
                return
            set_cookie = verdict == "query" and kind == "http"
        if (method in STATE_CHANGING or kind == "websocket") and not from_cors:
            seen = origin if origin is not None else referer
            if seen is not None and not self._same_origin(seen.decode("latin-1"), host.decode("latin-1")):
                what = "a WebSocket" if kind == "websocket" else method
                await _refuse(error_response(403, "cross_origin", f"{what} from {seen.decode('latin-1')!r} refused: "
                                             "only this service's own pages (and --cors origins) may change its state "
                                             "or open a WebSocket"), scope, receive, send)
                return
        if not set_cookie:
            await self.app(scope, receive, send)
            return
        cookie_header = self._cookie_header

        async def send_with_cookie(message) -> None:
            if message["type"] == "http.response.start":
                message = {**message, "headers": [*message.get("headers", ()), (b"set-cookie", cookie_header)]}
            await send(message)

        await self.app(scope, receive, send_with_cookie)

    def _host_allowed(self, host: bytes) -> bool:
        known = self._host_ok.get(host)
        if known is not None:
            return known
        name, port = _split_host(host.decode("latin-1"))
        allowed = port != -1 and (name in self._names or (self._any_ip and _is_ip(name)))
        if len(self._host_ok) < _HOST_CACHE_SIZE:
            self._host_ok[host] = allowed
        return allowed

    def _token_verdict(self, authorization: bytes | None, cookie: bytes | None, query: bytes) -> str | None:
        """How the request proved the token: "header", "query", "cookie"; None if it did not."""
        token = self._token
        assert token is not None
        if authorization is not None:
            scheme, _, given = authorization.partition(b" ")
            if scheme.lower() == b"bearer" and hmac.compare_digest(given.strip(), token):
                return "header"
        if b"token=" in query:
            for value in parse_qs(query.decode("latin-1")).get("token", ()):
                if hmac.compare_digest(value.encode("latin-1"), token):
                    return "query"
        if cookie is not None and COOKIE.encode() in cookie:
            jar: SimpleCookie = SimpleCookie()
            try:
                jar.load(cookie.decode("latin-1"))
            except Exception:  # a malformed Cookie header proves nothing
                return None
            morsel = jar.get(COOKIE)
            if morsel is not None and hmac.compare_digest(morsel.value.encode("latin-1"), token):
                return "cookie"
        return None

    @staticmethod
    def _same_origin(seen: str, host: str) -> bool:
        """Origin or Referer ``seen`` (scheme://authority[/...]) is the one the Host header names."""
        scheme, sep, rest = seen.strip().lower().partition("://")
        if not sep or scheme not in _DEFAULT_PORT:
            return False  # "null" (a sandboxed or file: page), or no URL at all
        authority = rest.split("/", 1)[0].split("?", 1)[0]
        seen_name, seen_port = _split_host(authority)
        host_name, host_port = _split_host(host)
        default = _DEFAULT_PORT[scheme]
        # A Host without a port (behind a proxy on the scheme's own port) matches the scheme's default.
        return seen_name == host_name and (seen_port or default) == (host_port or default)
