"""GET /orientation and GET /stream: the latest estimate, once or as Server-Sent Events.

Both send the bytes service.state rendered once per estimator update: a request costs one
reference read and the write of ready bytes.
"""

from __future__ import annotations

import asyncio

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from ..tracker import Tracker
from .deps import SettingsDep, TrackerDep
from .errors import ApiError, error_responses
from .models import OrientationModel

__all__ = ["ESTIMATE_RESPONSES", "estimate_response", "router"]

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
async def orientation(tracker: TrackerDep) -> Response:
    """The latest estimate: unit quaternion (w, x, y, z), sensor-to-earth (ENU), and Euler angles."""
    return estimate_response(tracker)


async def _events(tracker: Tracker, period_s: float, keepalive_s: float):
    """Yield each newly published state's ready bytes as an SSE event, checking every period_s
    (s); a comment line after keepalive_s (s) without one, so a quiet source is not a dead link."""
    last = None
    quiet = 0.0
    while True:
        state = tracker.state
        if state is not None and state is not last:
            last = state
            quiet = 0.0
            yield b"data: " + state.json_bytes + b"\n\n"
        elif quiet >= keepalive_s:
            quiet = 0.0
            yield b": keepalive\n\n"
        await asyncio.sleep(period_s)
        quiet += period_s


@router.get(
    "/stream",
    response_class=StreamingResponse,
    responses={
        200: {"content": {"text/event-stream": {}}, "description": "one `data:` event per new estimate"},
        **error_responses({422: "hz out of range (error invalid_request)"}),
    },
)
async def stream(
    tracker: TrackerDep,
    settings: SettingsDep,
    hz: float = Query(30.0, gt=0.0, le=1000.0, description="maximum events per second"),
) -> StreamingResponse:
    """Server-Sent Events: each new estimate as `data: <the /orientation document>`, at most ``hz`` a second."""
    events = _events(tracker, 1.0 / hz, settings.stream_keepalive_s)
    return StreamingResponse(events, media_type="text/event-stream", headers=_NO_CACHE)
