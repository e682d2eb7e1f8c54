"""What routes depend on, through ``Depends``: the running tracker, its source, the settings, the streams.

``create_app`` puts the tracker and the settings on ``app.state``; these read them back.
They are ``async`` because they never block: FastAPI runs a plain ``def`` dependency in its
thread pool, which would cost every request (``/orientation`` included) a thread hop.
"""

from __future__ import annotations

from typing import Annotated, cast

from fastapi import Depends, Request

from imutrack.drivers.source import PushSource

from ..settings import Settings
from ..tracker import Tracker
from .errors import ApiError
from .streams import Streams

__all__ = ["PushSourceDep", "SettingsDep", "StreamsDep", "TrackerDep", "require_json"]


async def get_tracker(request: Request) -> Tracker:
    return request.app.state.tracker


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_streams(request: Request) -> Streams:
    """The app's open streams (api.orientation.Streams)."""
    return request.app.state.streams


TrackerDep = Annotated[Tracker, Depends(get_tracker)]
SettingsDep = Annotated[Settings, Depends(get_settings)]
StreamsDep = Annotated[Streams, Depends(get_streams)]


async def get_push_source(tracker: TrackerDep) -> PushSource:
    """The running source; the push router is mounted only when it is a PushSource."""
    return cast(PushSource, tracker.source)


PushSourceDep = Annotated[PushSource, Depends(get_push_source)]


async def require_json(request: Request) -> None:
    """The request body is JSON by its Content-Type (application/json, any parameters); else ApiError 415."""
    given = request.headers.get("content-type", "")
    if given.partition(";")[0].strip().lower() != "application/json":
        raise ApiError(415, "unsupported_media_type",
                       f"the body must be Content-Type: application/json, got {given or 'none'!r}")
