"""GET /history (and its SSE and WebSocket feeds): the recent past of a device, decimated per time bucket.

    GET /history?window_s=10&series=euler,gyr&frame=ENU     the whole window, once (a batch)
    GET /history/stream?...&hz=10                           SSE: the window, then each new batch
    WS  /history/ws?...&hz=10                               the same batches as WebSocket text frames

also under /devices/{name}/. A batch (service.history) holds per series the min, max and last
value of each bucket of the window's width (10 s: 20 ms, 60 s: 100 ms, 300 s: 500 ms), folded
in as the estimator steps each chunk; a feed sends the whole window first and then, at most
``hz`` a second, only the buckets that are new or grew. The live page plots them.
"""

from __future__ import annotations

from fastapi import APIRouter, Query, WebSocket
from fastapi.responses import Response, StreamingResponse

from ..history import GROUPS, SERIES, WINDOWS, HistoryFeed, series_of
from ..tracker import Tracker
from .deps import SettingsDep, StreamsDep, TrackerDep, find_device
from .errors import ApiError, error_response, error_responses
from .models import HistoryBatchModel
from .orientation import FRAME_QUERY, STREAM_RESPONSES, EarthFrame, event_stream
from .sockets import serve_documents

__all__ = ["router", "sockets"]

router = APIRouter(tags=["history"])
#: The WebSocket feeds (create_app includes them once, with both paths).
sockets = APIRouter()

WINDOW_QUERY = Query(10.0, description="s, the window: " + ", ".join(f"{w:g}" for w in WINDOWS))
SERIES_QUERY = Query("euler", description="comma-separated groups (" + ", ".join(
    f"{name}: {' '.join(members)}" for name, members in GROUPS.items()) + ") or single series")
#: Hz, the batches a feed sends a second at most, unless asked otherwise.
DEFAULT_HZ = 10.0
HZ_QUERY = Query(DEFAULT_HZ, ge=0.5, le=60.0, description="batches a second at most, Hz")
_RESPONSES = {200: {"model": HistoryBatchModel, "description": "the window's buckets"},
              **error_responses({422: "window_s, series or frame is not valid (error invalid_request)"})}


def _feed(tracker: Tracker, window_s: float, series: str, frame: str, hz: float) -> HistoryFeed:
    """A feed of the device's history; ApiError 422 for a window or series it does not have."""
    if window_s not in WINDOWS:
        raise ApiError(422, "invalid_request", f"window_s must be one of {', '.join(f'{w:g}' for w in WINDOWS)}, "
                       f"got {window_s:g}")
    try:
        names = series_of([name.strip() for name in series.split(",") if name.strip()])
    except ValueError as exc:
        raise ApiError(422, "invalid_request", str(exc), {"series": list(SERIES), "groups": list(GROUPS)}) from None
    return HistoryFeed(tracker.history, window_s, names, frame, hz)


@router.get("/history", response_class=Response, responses=_RESPONSES)
def history(tracker: TrackerDep, window_s: float = WINDOW_QUERY, series: str = SERIES_QUERY,
                  frame: EarthFrame = FRAME_QUERY) -> Response:
    """The window's buckets of the series asked for: per series [min, max, last] over the buckets (a plain
    function: FastAPI runs it in its thread pool, off the event loop, as a whole window takes ms)."""
    feed = _feed(tracker, window_s, series, frame, DEFAULT_HZ)
    document, _ = tracker.history.batch(feed.window_s, feed.series, frame)
    return Response(document, media_type="application/json")


@router.get("/history/stream", response_class=StreamingResponse, responses=STREAM_RESPONSES)
async def history_stream(tracker: TrackerDep, settings: SettingsDep, streams: StreamsDep,
                         window_s: float = WINDOW_QUERY, series: str = SERIES_QUERY,
                         frame: EarthFrame = FRAME_QUERY, hz: float = HZ_QUERY) -> StreamingResponse:
    """Server-Sent Events: the window's batch, then each batch of new or grown buckets, at most ``hz`` a second."""
    feed = _feed(tracker, window_s, series, frame, hz)
    return event_stream(feed.next, feed.min_interval_s, settings.stream_keepalive_s, streams)


async def _history_socket(websocket: WebSocket, name: str | None, window_s: float, series: str, frame: str,
                          hz: float) -> None:
    devices = websocket.app.state.devices
    try:
        tracker = devices.first if name is None else find_device(devices, name)
        feed = _feed(tracker, window_s, series, frame, hz)
    except ApiError as exc:
        await websocket.send_denial_response(error_response(exc.status, exc.error, str(exc), exc.detail))
        return
    # A feed is one client's (its batches are the news since its own last one): a fan-out group of its own.
    await serve_documents(websocket, ("history", feed), (tracker,), feed.next)


@sockets.websocket("/history/ws")
async def history_socket(websocket: WebSocket, window_s: float = WINDOW_QUERY, series: str = SERIES_QUERY,
                         frame: EarthFrame = FRAME_QUERY, hz: float = HZ_QUERY) -> None:
    """The first device's history batches."""
    await _history_socket(websocket, None, window_s, series, frame, hz)


@sockets.websocket("/devices/{name}/history/ws")
async def device_history_socket(websocket: WebSocket, name: str, window_s: float = WINDOW_QUERY,
                                series: str = SERIES_QUERY, frame: EarthFrame = FRAME_QUERY,
                                hz: float = HZ_QUERY) -> None:
    """The device's history batches."""
    await _history_socket(websocket, name, window_s, series, frame, hz)
