"""The one error body of the HTTP API, and the handlers that give every error that shape.

Every response with a status of 400 or more has the body

    {"error": "<machine code>", "message": "<one line for a human>", "detail": <JSON or null>}

``error`` is stable and meant for programs (``no_estimate``, ``unknown_device``, ``bad_body``, ``queue_full``,
``too_large``, ``invalid_request``, ``not_found``, ``method_not_allowed``,
``unsupported_media_type``, ``internal_error``; from service.guard ``bad_host``,
``unauthorized``, ``cross_origin``; from service.server ``headers_too_large``,
``request_timeout``, ``too_many_connections``; from the streams ``too_many_streams``,
``shutting_down``; or the snake-cased ImutrackError class, e.g. ``usage_error``);
``message`` may change wording. ``detail`` carries structured extras where there are any:
the failed fields of a 422 (``[{"loc": [...], "msg": ..., "type": ...}]``), where to look
next for a 503 before the first sample.

The shapes come from ``error_response`` alone: a route raises ``ApiError`` (or any
ImutrackError); FastAPI's request validation, Starlette's HTTP exceptions (404, 405, ...)
and unexpected exceptions (500, the cause only in the server log) are handled here.
"""

from __future__ import annotations

import re
from collections.abc import Callable, Coroutine, Mapping
from http import HTTPStatus
from typing import Any

from fastapi import Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field
from starlette.exceptions import HTTPException as StarletteHTTPException

from imutrack.errors import ImutrackError, MissingDependencyError, SourceError, UsageError

__all__ = ["EXCEPTION_HANDLERS", "ApiError", "ErrorModel", "error_response", "error_responses"]


class ErrorModel(BaseModel):
    """The body of every error response."""

    error: str = Field(description="machine code of the error, stable (e.g. not_found, invalid_request)")
    message: str = Field(description="what went wrong, one line for a human")
    detail: Any = Field(None, description="structured extras, or null (e.g. the failed fields of a 422)")


class ApiError(ImutrackError):
    """A request the service refuses: HTTP ``status``, machine code ``error``, ``message``, ``detail``."""

    def __init__(self, status: int, error: str, message: str, detail: Any = None) -> None:
        super().__init__(message)
        self.status = status
        self.error = error
        self.detail = detail


def error_response(status: int, error: str, message: str, detail: Any = None,
                   headers: Mapping[str, str] | None = None) -> JSONResponse:
    """The error body (see the module docstring) with ``status``; ``message`` is folded onto one line."""
    body = ErrorModel(error=error, message=" ".join(str(message).split()), detail=detail)
    return JSONResponse(body.model_dump(), status_code=status, headers=headers)


def error_responses(descriptions: dict[int, str]) -> dict:
    """OpenAPI ``responses`` for a route: each status -> the error body and its description."""
    return {status: {"model": ErrorModel, "description": text} for status, text in descriptions.items()}


#: HTTP status of an ImutrackError (other than ApiError) raised in a request, by class (first match).
_STATUS_OF = (
    (UsageError, 400),
    (ValueError, 400),  # ConfigError, SourceUrlError, LogFormatError: a bad value the client can fix
    (MissingDependencyError, 501),
    (SourceError, 503),
    (ImutrackError, 500),
)


#: A path under one device's prefix, as the routes declare it (/devices/{name}/...).
_DEVICE_PREFIX = re.compile(r"^/devices/[^/]+/")


def _snake(name: str) -> str:
    """SourceUrlError -> source_url_error; Not Found -> not_found."""
    return re.sub(r"(?<=[a-z0-9])(?=[A-Z])", "_", name).replace(" ", "_").replace("-", "_").lower()


async def _imutrack_error(_request: Request, exc: ImutrackError) -> JSONResponse:
    if isinstance(exc, ApiError):
        return error_response(exc.status, exc.error, str(exc), exc.detail)
    status = next(code for kind, code in _STATUS_OF if isinstance(exc, kind))
    return error_response(status, _snake(type(exc).__name__), str(exc))


async def _validation_error(_request: Request, exc: RequestValidationError) -> JSONResponse:
    errors = [{"loc": list(e["loc"]), "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
    message = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors)
    return error_response(422, "invalid_request", message, errors)


async def _http_error(request: Request, exc: StarletteHTTPException) -> JSONResponse:
    phrase = HTTPStatus(exc.status_code).phrase
    headers = dict(exc.headers or {})
    if exc.status_code == 405:  # Starlette's names the first route of the path only; app.state.allow all
        allow = getattr(request.app.state, "allow", {})
        path = request.url.path
        known = allow.get(path) or allow.get(_DEVICE_PREFIX.sub("/devices/{name}/", path, count=1))
        headers["Allow"] = known or headers.get("Allow", "")
    if isinstance(exc.detail, str) and exc.detail != phrase:
        message = exc.detail
    else:  # Starlette's own 404, 405, ...: say which request
        message = f"{request.method} {request.url.path}: {phrase.lower()}"
        allowed = headers.get("Allow")
        if allowed:
            message += f" (allowed: {allowed})"
    return error_response(exc.status_code, _snake(phrase), message, headers=headers or None)


async def _internal_error(_request: Request, _exc: Exception) -> JSONResponse:
    # The exception itself goes on to the server's log; the client learns only that it happened.
    return error_response(500, "internal_error", "internal error: the cause is in the server's log")


#: The app's exception handlers (``FastAPI(exception_handlers=...)``): every error it answers has
#: the error body (see the module docstring).
EXCEPTION_HANDLERS: dict[int | type[Exception], Callable[[Request, Any], Coroutine[Any, Any, Response]]] = {
    ImutrackError: _imutrack_error,
    RequestValidationError: _validation_error,
    StarletteHTTPException: _http_error,
    Exception: _internal_error,
}
