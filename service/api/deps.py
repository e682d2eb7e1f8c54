"""What routes depend on, through ``Depends``: the running tracker, its source, the settings.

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

__all__ = ["PushSourceDep", "SettingsDep", "TrackerDep"]


async def get_tracker(request: Request) -> Tracker:
    return request.app.state.tracker


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


TrackerDep = Annotated[Tracker, Depends(get_tracker)]
SettingsDep = Annotated[Settings, Depends(get_settings)]


async def get_push_source(tracker: TrackerDep) -> PushSource:
    """The running source; the push router is mounted only when it is a PushSource."""
    return cast(PushSource, tracker.source)


PushSourceDep = Annotated[PushSource, Depends(get_push_source)]
