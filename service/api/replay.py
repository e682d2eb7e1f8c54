"""GET /replay and the replay controls: pause, resume, speed, seek and loop of a replay: source.

    GET  /replay                       where playback is (position, speed, loop, paused, ...)
    POST /replay/pause                 hold playback
    POST /replay/resume                go on
    POST /replay/speed?speed=2         the playback rate (a number > 0, or max)
    POST /replay/seek?t_s=12.5         go to 12.5 s from the log's first sample
    POST /replay/loop?loop=true        rewind at the end (or not)

also under /devices/{name}/. Each answers the playback status after the change (ReplayModel);
a device whose source is not a replay answers 409 ``not_replay``. The controls are the
source's own (drivers.replay.ReplaySource), thread-safe, and take effect before its next
sample; they are authorised as every state-changing request is (service.guard).
"""

from __future__ import annotations

from fastapi import APIRouter, Query

from imutrack.drivers.replay import ReplaySource

from ..tracker import Tracker
from .deps import TrackerDep
from .errors import ApiError, error_responses
from .models import ReplayModel

__all__ = ["router"]

router = APIRouter(tags=["replay"])

_NOT_REPLAY = error_responses({409: "the device's source is not a replay: source (error not_replay)"})
_BAD_VALUE = error_responses({422: "the value is not valid (error invalid_request)"})


def _playback(tracker: Tracker) -> ReplaySource:
    playback = tracker.source.playback
    if playback is None:
        raise ApiError(409, "not_replay", f"device {tracker.name}'s source is {tracker.source.kind}, not a replay: "
                       "only a replay can be paused, sped up or sought")
    return playback


def _status(playback: ReplaySource) -> dict:
    status = playback.status()
    return {name: status[name] for name in ReplayModel.model_fields}


@router.get("/replay", response_model=ReplayModel, responses=_NOT_REPLAY)
async def replay(tracker: TrackerDep) -> dict:
    """Where playback is and how it goes."""
    return _status(_playback(tracker))


@router.post("/replay/pause", response_model=ReplayModel, responses=_NOT_REPLAY)
async def pause(tracker: TrackerDep) -> dict:
    """Hold playback: no sample is delivered until resume."""
    playback = _playback(tracker)
    playback.pause()
    return _status(playback)


@router.post("/replay/resume", response_model=ReplayModel, responses=_NOT_REPLAY)
async def resume(tracker: TrackerDep) -> dict:
    """Go on from where playback was held."""
    playback = _playback(tracker)
    playback.resume()
    return _status(playback)


@router.post("/replay/speed", response_model=ReplayModel, responses={**_NOT_REPLAY, **_BAD_VALUE})
async def speed(tracker: TrackerDep, speed: str = Query(..., description="playback rate: a number > 0 (2: twice "
                                                         "as fast), or max (unpaced)")) -> dict:
    """Set the playback rate."""
    playback = _playback(tracker)
    try:
        playback.set_speed(speed if speed == "max" else float(speed))
    except ValueError:
        raise ApiError(422, "invalid_request", f"speed must be a number > 0 or max, got {speed!r}") from None
    return _status(playback)


@router.post("/replay/seek", response_model=ReplayModel, responses={**_NOT_REPLAY, **_BAD_VALUE})
async def seek(tracker: TrackerDep, t_s: float = Query(..., description="s from the log's first sample, "
                                                        "0 to duration_s")) -> dict:
    """Go on from the first sample at or after ``t_s``; the estimate continues from where it was."""
    playback = _playback(tracker)
    try:
        playback.seek(t_s)
    except ValueError as exc:
        raise ApiError(422, "invalid_request", str(exc)) from None
    return _status(playback)


@router.post("/replay/loop", response_model=ReplayModel, responses={**_NOT_REPLAY, **_BAD_VALUE})
async def loop(tracker: TrackerDep, loop: bool = Query(..., description="true: rewind at the end")) -> dict:
    """Rewind at the end, or end there."""
    playback = _playback(tracker)
    playback.set_loop(loop)
    return _status(playback)
