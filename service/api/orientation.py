"""GET /orientation and GET /stream (also under /devices/{name}/): the latest estimate, once or as Server-Sent Events.

Both send the bytes of a state's document (service.state), rendered once per estimator update
and variant: a request costs one reference read and the write of ready bytes. The variants:
``frame`` (the earth frame: ENU, NED or NWU; the Euler angles follow it) and ``continuous`` (the
quaternion's sign continuous from one document to the next).

Streams are bounded: at most ``Settings.max_streams`` streams and WebSockets are open at once
(503 ``too_many_streams`` beyond), each looks for news at ``hz`` between 0.1 and 1000 (422
outside), and no more often than the estimator's rate (the source's sample rate; a larger
``hz`` is taken as that rate), sends a keepalive comment after ``stream_keepalive_s`` without
an event whatever ``hz`` is, and ends by itself within ``Streams.STEP_S`` once the server
stops (service.server.Server; api.streams).
"""

from __future__ import annotations

import asyncio
from collections.abc import Callable
from typing import Literal

from fastapi import APIRouter, Query, Request
from fastapi.responses import Response, StreamingResponse
from pydantic import BaseModel, ValidationError
from starlette.routing import Route

from ..state import OrientationState
from ..tracker import Tracker
from .deps import SettingsDep, StreamsDep, TrackerDep, find_device
from .errors import ApiError, error_responses
from .models import OrientationModel
from .streams import Streams

__all__ = ["CONTINUOUS_QUERY", "ESTIMATE_RESPONSES", "FRAME_QUERY", "HOT_ROUTES", "MAX_STREAM_HZ", "MIN_STREAM_HZ",
           "EarthFrame", "event_stream", "estimate_response", "router", "stream_period"]

#: Hz, the bounds of /stream?hz (a larger hz than the estimator's rate is taken as that rate).
MIN_STREAM_HZ = 0.1
MAX_STREAM_HZ = 1000.0

EarthFrame = Literal["ENU", "NED", "NWU"]
FRAME_QUERY = Query("ENU", description="earth frame: ENU (x east, y north, z up), NED (x north, y east, z down) "
                    "or NWU (x north, y west, z up); q_F = c_F * q_ENU, the Euler angles of q_F")
CONTINUOUS_QUERY = Query(False, description="true: the quaternion's sign follows the previous document's "
                         "(no jumps between q and -q); false: the estimator's own sign")

router = APIRouter(tags=["orientation"])

#: The documented responses of every route that answers with the estimate.
ESTIMATE_RESPONSES = {
    200: {"model": OrientationModel, "description": "the latest estimate"},
    **error_responses({503: "no sample received yet (error no_estimate)"}),
}
_NO_CACHE = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}


def estimate_response(tracker: Tracker, frame: str = "ENU", continuous: bool = False) -> Response:
    """The latest estimate's ready JSON bytes; ApiError 503 ``no_estimate`` before the first sample."""
    state = tracker.state
    if state is None:
        raise ApiError(503, "no_estimate", "no sample received yet", {"health": "/health"})
    return Response(state.document(frame, continuous), media_type="application/json")


@router.get("/orientation", response_class=Response, responses={
    **ESTIMATE_RESPONSES, **error_responses({422: "frame or continuous is not valid (error invalid_request)"})})
async def orientation(tracker: TrackerDep, frame: EarthFrame = FRAME_QUERY,
                      continuous: bool = CONTINUOUS_QUERY) -> Response:
    """The latest estimate: unit quaternion (w, x, y, z), sensor-to-earth (ENU unless ``frame``), and Euler angles."""
    return estimate_response(tracker, frame, continuous)


class _Variant(BaseModel):
    """The query of the hot route, checked as FastAPI checks the documented route's."""

    frame: EarthFrame = "ENU"
    continuous: bool = False


async def _hot_orientation(request: Request) -> Response:
    devices = request.app.state.devices
    name = request.path_params.get("name")
    tracker = find_device(devices, name)
    if not request.scope["query_string"]:
        return estimate_response(tracker)
    query = request.query_params
    try:
        variant = _Variant.model_validate({key: query[key] for key in ("frame", "continuous") if key in query})
    except ValidationError as exc:
        errors = [{"loc": ["query", *e["loc"]], "msg": e["msg"], "type": e["type"]} for e in exc.errors()]
        message = "; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}" for e in errors)
        raise ApiError(422, "invalid_request", message, errors) from None
    return estimate_response(tracker, variant.frame, variant.continuous)


#: The hot paths: GET /orientation and GET /devices/{name}/orientation as plain Starlette routes,
#: which ``create_app`` puts before every other route, so those requests take them. FastAPI's
#: per-request handling of an APIRoute (dependency and parameter resolution, its route tree) costs
#: more than all the rest of the request: 76 us a request through the APIRoute, 19 us through this
#: route, on the machine where bench/load.py was run. The APIRoutes stay: they document the operations.
HOT_ROUTES = [Route("/orientation", _hot_orientation, methods=["GET"], include_in_schema=False),
              Route("/devices/{name}/orientation", _hot_orientation, methods=["GET"], include_in_schema=False)]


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


async def _events(current: Callable[[], bytes | None], period_s: float, keepalive_s: float, streams: Streams):
    """Yield each new document ``current()`` gives (a new bytes object: a new document) as an SSE event,
    looking every period_s (s); a comment line after keepalive_s (s) without anything sent, so a quiet
    source is not a dead link; return when ``streams`` closes."""
    clock = asyncio.get_running_loop().time
    last = None
    now = clock()
    next_look = now
    last_sent = now
    while not streams.closing:
        if now >= next_look:
            next_look = max(next_look + period_s, now)
            document = current()
            if document is not None and document is not last:
                last = document
                last_sent = now
                yield b"data: " + document + b"\n\n"
        if now - last_sent >= keepalive_s:
            last_sent = now
            yield b": keepalive\n\n"
        await asyncio.sleep(min(next_look - now, last_sent + keepalive_s - now, Streams.STEP_S))
        now = clock()


def stream_period(hz: float, *trackers: Tracker) -> float:
    """s between looks for news: 1 / hz, no shorter than the fastest of the trackers' publications."""
    limits = [min(rate, tracker.publish_hz) for tracker in trackers if (rate := tracker.rate_hz) is not None]
    return 1.0 / min(hz, max(limits)) if limits else 1.0 / hz


def event_stream(current: Callable[[], bytes | None], period_s: float, keepalive_s: float,
                 streams: Streams) -> StreamingResponse:
    """The SSE response of ``current``'s documents (takes a place in ``streams``: 503 when none is left)."""
    streams.acquire()
    return _StreamResponse(_events(current, period_s, keepalive_s, streams), streams)


STREAM_RESPONSES = {
    200: {"content": {"text/event-stream": {}}, "description": "one `data:` event per new document"},
    **error_responses({
        422: "a query parameter out of range (error invalid_request)",
        503: "as many streams are open as the service serves (error too_many_streams), "
             "or it is stopping (shutting_down)",
    }),
}
HZ_QUERY = Query(30.0, ge=MIN_STREAM_HZ, le=MAX_STREAM_HZ,
                 description="events per second at most, Hz; above the estimator's rate (the source's sample rate, "
                 "where known, and at most publish_hz) the stream goes at that rate")


@router.get("/stream", response_class=StreamingResponse, responses=STREAM_RESPONSES)
async def stream(
    tracker: TrackerDep,
    settings: SettingsDep,
    streams: StreamsDep,
    hz: float = HZ_QUERY,
    frame: EarthFrame = FRAME_QUERY,
    continuous: bool = CONTINUOUS_QUERY,
) -> StreamingResponse:
    """Server-Sent Events: each new estimate as `data: <the /orientation document>`, at most ``hz`` a second;
    `: keepalive` comments when there is nothing new for ``stream_keepalive_s``."""

    def current() -> bytes | None:
        state: OrientationState | None = tracker.state
        return None if state is None else state.document(frame, continuous)

    return event_stream(current, stream_period(hz, tracker), settings.stream_keepalive_s, streams)
