"""GET /orientation and GET /stream: the latest estimate, once or as Server-Sent Events.

Both send the bytes service.state rendered once per estimator update: a request costs one
reference read and the write of ready bytes.

Streams are bounded: at most ``Settings.max_streams`` are open at once (503 ``too_many_streams``
beyond), each looks for news at ``hz`` between 0.1 and 1000 (422 outside), and no more often
than the estimator's rate (the source's sample rate; a larger ``hz`` is taken as that rate),
sends a keepalive comment after ``stream_keepalive_s`` without an event whatever ``hz`` is, and
ends by itself within ``Streams.STEP_S`` once the server stops (service.server.Server; api.streams).
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response, StreamingResponse
from starlette.routing import Route

from ..tracker import Tracker
from .deps import SettingsDep, StreamsDep, TrackerDep
from .errors import ApiError, error_responses
from .models import OrientationModel
from .streams import Streams

__all__ = ["ESTIMATE_RESPONSES", "HOT_ROUTE", "MAX_STREAM_HZ", "MIN_STREAM_HZ", "estimate_response", "router"]

#: Hz, the bounds of /stream?hz (a larger hz than the estimator's rate is taken as that rate).
MIN_STREAM_HZ = 0.1
MAX_STREAM_HZ = 1000.0

router = APIRouter(tags=["orientation"])

#: The documented responses of every route that answers with the estimate.
ESTIMATE_RESPONSES = {
    200: {"model": OrientationModel, "description": "the latest estimate"},
    **error_responses({503: "no sample received yet (error no_estimate)"}),
}
_NO_CACHE = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}


def estimate_response(tracker: Tracker) -> Response:
    """The latest estimate's ready JSON bytes; ApiError 503 ``no_estimate`` before the first sample."""
    state = tracker.state
    if state is None:
        raise ApiError(503, "no_estimate", "no sample received yet", {"health": "/health"})
    return Response(state.json_bytes, media_type="application/json")


@router.get("/orientation", response_class=Response, responses=ESTIMATE_RESPONSES)
async def orientation(request: Request) -> Response:
    """The latest estimate: unit quaternion (w, x, y, z), sensor-to-earth (ENU), and Euler angles."""
    return estimate_response(request.app.state.tracker)


#: The hot path: the same endpoint as a plain Starlette route, which ``create_app`` puts before
#: every other route, so GET /orientation requests take it. FastAPI's per-request handling of an
#: APIRoute (dependency and parameter resolution, its route tree) costs more than all the rest of
#: the request: 76 us a request through the APIRoute, 19 us through this route, on the machine
#: where bench/load.py was run. The APIRoute above stays: it documents the operation.
HOT_ROUTE = Route("/orientation", orientation, methods=["GET"], include_in_schema=False)


class _StreamResponse(StreamingResponse):
    """A StreamingResponse that gives its place in ``streams`` back however it ends."""

    def __init__(self, content, streams: Streams) -> None:
        super().__init__(content, media_type="text/event-stream", headers=_NO_CACHE)
        self._streams = streams

    async def __call__(self, scope, receive, send) -> None:
        try:
            await super().__call__(scope, receive, send)
        finally:
            self._streams.release()


async def _events(tracker: Tracker, period_s: float, keepalive_s: float, streams: Streams):
    """Yield each newly published state's ready bytes as an SSE event, looking every period_s (s);
    a comment line after keepalive_s (s) without anything sent, so a quiet source is not a dead
    link; return when ``streams`` closes."""
    clock = asyncio.get_running_loop().time
    last = None
    now = clock()
    next_look = now
    last_sent = now
    while not streams.closing:
        if now >= next_look:
            next_look = max(next_look + period_s, now)
            state = tracker.state
            if state is not None and state is not last:
                last = state
                last_sent = now
                yield b"data: " + state.json_bytes + b"\n\n"
        if now - last_sent >= keepalive_s:
            last_sent = now
            yield b": keepalive\n\n"
        await asyncio.sleep(min(next_look - now, last_sent + keepalive_s - now, Streams.STEP_S))
        now = clock()


@router.get(
    "/stream",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "one `data:` event per new estimate"},
        **error_responses({
            422: "hz out of range (error invalid_request)",
            503: "as many streams are open as the service serves (error too_many_streams), "
                 "or it is stopping (shutting_down)",
        }),
    },
)
async def stream(
    tracker: TrackerDep,
    settings: SettingsDep,
    streams: StreamsDep,
    hz: float = Query(30.0, ge=MIN_STREAM_HZ, le=MAX_STREAM_HZ,
                      description="events per second at most, Hz; above the estimator's rate (the source's "
                      "sample rate, where known) the stream goes at that rate"),
) -> StreamingResponse:
    """Server-Sent Events: each new estimate as `data: <the /orientation document>`, at most ``hz`` a second;
    `: keepalive` comments when there is nothing new for ``stream_keepalive_s``."""
    rate = tracker.rate_hz
    if rate is not None and hz > rate:  # no more new estimates a second than that: no need to look more often
        hz = rate
    streams.acquire()
    return _StreamResponse(_events(tracker, 1.0 / hz, settings.stream_keepalive_s, streams), streams)
