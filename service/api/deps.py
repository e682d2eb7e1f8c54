"""What routes depend on, through ``Depends``: the devices, a device's tracker, the settings, the streams.

``create_app`` puts the devices and the settings on ``app.state``; these read them back. A
route under ``/devices/{name}/`` is about the device of that name (404 ``unknown_device``,
naming the known ones, for another name); the same route without the prefix is about the
first device.
They are ``async`` because they never block: FastAPI runs a plain ``def`` dependency in its
thread pool, which would cost every request (``/orientation`` included) a thread hop.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Depends, Path, Request

from ..devices import Devices, UnknownDeviceError
from ..relative import RelativeDocuments
from ..settings import Settings
from ..tracker import Tracker
from .errors import ApiError
from .streams import Streams

__all__ = ["DevicesDep", "RelativeDep", "SettingsDep", "StreamsDep", "TrackerDep", "device_path", "find_device",
           "require_json"]


def find_device(devices: Devices, name: str | None) -> Tracker:
    """The device ``name``; ApiError 404 ``unknown_device`` naming the known ones (detail: their names).
    ``name`` None: the first device; ApiError 503 ``no_device`` while there is none yet (a fleet that
    has found none, service.fleet)."""
    if name is None:
        if devices.first is None:
            raise ApiError(503, "no_device", "no device yet: the fleet has not heard from one",
                           {"health": "/health"})
        return devices.first
    try:
        return devices.get(name)
    except UnknownDeviceError as exc:
        raise ApiError(404, "unknown_device", str(exc), {"devices": list(exc.known)}) from None


async def device_path(name: str = Path(description="the device's name (GET /devices lists them)")) -> str:
    """The ``{name}`` of a ``/devices/{name}/...`` route (documents the parameter)."""
    return name


async def get_tracker(request: Request) -> Tracker:
    """The device of the path's ``{name}``, or the first device for a route without one."""
    devices = request.app.state.devices
    return find_device(devices, request.path_params.get("name"))


async def get_devices(request: Request) -> Devices:
    return request.app.state.devices


async def get_relative(request: Request) -> RelativeDocuments:
    return request.app.state.relative


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_streams(request: Request) -> Streams:
    """The app's open streams (api.orientation.Streams)."""
    return request.app.state.streams


TrackerDep = Annotated[Tracker, Depends(get_tracker)]
DevicesDep = Annotated[Devices, Depends(get_devices)]
RelativeDep = Annotated[RelativeDocuments, Depends(get_relative)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
StreamsDep = Annotated[Streams, Depends(get_streams)]


async def require_json(request: Request) -> None:
    """The request body is JSON by its Content-Type (application/json, any parameters); else ApiError 415."""
    given = request.headers.get("content-type", "")
    if given.partition(";")[0].strip().lower() != "application/json":
        raise ApiError(415, "unsupported_media_type",
                       f"the body must be Content-Type: application/json, got {given or 'none'!r}")
