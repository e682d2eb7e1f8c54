"""GET /relative and GET /relative/stream: the orientation of one device relative to another (service.relative).

``?from=thigh&to=shank``: q_rel = conj(q_thigh) * q_shank, the shank's sensor frame in the
thigh's, with its angle (a hinge's joint angle) and the Euler angles of ``sequence`` (intrinsic
in upper case, extrinsic in lower case). The document is rendered once per pair of states:
a request reads ready bytes. The WebSocket of the same is ``/relative/ws`` (api.sockets).
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response, StreamingResponse

from imutrack.orientation.frames import SEQUENCES

from ..devices import UnknownDeviceError
from .deps import DevicesDep, RelativeDep, SettingsDep, StreamsDep, find_device
from .errors import ApiError, error_responses
from .models import RelativeModel
from .orientation import CONTINUOUS_QUERY, HZ_QUERY, STREAM_RESPONSES, event_stream, stream_period

__all__ = ["FROM_QUERY", "SEQUENCE_QUERY", "Sequence", "TO_QUERY", "relative_or_error", "router"]

router = APIRouter(tags=["relative"])

Sequence = Literal[SEQUENCES]  # type: ignore[valid-type]
FROM_QUERY = Query(..., alias="from", description="the device whose sensor frame the result is in (the thigh)")
TO_QUERY = Query(..., alias="to", description="the device whose orientation is given in it (the shank)")
SEQUENCE_QUERY = Query("ZYX", description="the Euler or joint angle sequence: intrinsic in upper case (XYZ: about "
                       "x, then the new y, then the newest z), extrinsic in lower case (xyz: about the fixed axes)")
_RESPONSES = {
    200: {"model": RelativeModel, "description": "the relative orientation"},
    **error_responses({
        404: "from or to is not a device (error unknown_device; detail: the devices)",
        422: "a query parameter is missing or not valid (error invalid_request)",
        503: "a device has no estimate yet (error no_estimate)",
    }),
}


def relative_or_error(relative, devices, from_name: str, to_name: str, sequence: str, continuous: bool) -> bytes:
    """The relative document's bytes; ApiError 404 for an unknown device, 503 before both have an estimate."""
    try:
        document = relative.document(from_name, to_name, sequence, continuous)
    except UnknownDeviceError as exc:
        raise ApiError(404, "unknown_device", str(exc), {"devices": list(exc.known)}) from None
    if document is None:
        waiting = [name for name in (from_name, to_name) if devices.get(name).state is None]
        raise ApiError(503, "no_estimate", f"no sample received yet from {' and '.join(waiting)}",
                       {"health": [f"/devices/{name}/health" for name in waiting]})
    return document


@router.get("/relative", response_class=Response, responses=_RESPONSES)
async def relative_orientation(
    relative: RelativeDep,
    devices: DevicesDep,
    from_name: str = FROM_QUERY,
    to_name: str = TO_QUERY,
    sequence: Sequence = SEQUENCE_QUERY,
    continuous: bool = CONTINUOUS_QUERY,
) -> Response:
    """The orientation of ``to``'s sensor frame in ``from``'s, its angle and Euler or joint angles; in imu
    mode the relative heading drifts (the document's caveat says so)."""
    return Response(relative_or_error(relative, devices, from_name, to_name, sequence, continuous),
                    media_type="application/json")


@router.get("/relative/stream", response_class=StreamingResponse,
            responses={**STREAM_RESPONSES, **error_responses({404: "from or to is not a device (unknown_device)"})})
async def relative_stream(
    relative: RelativeDep,
    devices: DevicesDep,
    settings: SettingsDep,
    streams: StreamsDep,
    from_name: str = FROM_QUERY,
    to_name: str = TO_QUERY,
    sequence: Sequence = SEQUENCE_QUERY,
    continuous: bool = CONTINUOUS_QUERY,
    hz: float = HZ_QUERY,
) -> StreamingResponse:
    """Server-Sent Events: each new relative document (either device published), at most ``hz`` a second."""
    trackers = (find_device(devices, from_name), find_device(devices, to_name))

    def current() -> bytes | None:
        return relative.document(from_name, to_name, sequence, continuous)

    return event_stream(current, stream_period(hz, *trackers), settings.stream_keepalive_s, streams)
