"""POST /reset, POST /tare, DELETE /tare: commands to the estimator, answered with the new estimate.

A command runs between two batches of samples (Tracker.command), so these are plain
functions FastAPI runs in its thread pool, off the event loop.
"""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Query
from fastapi.responses import Response

from .deps import TrackerDep
from .errors import error_responses
from .orientation import ESTIMATE_RESPONSES, estimate_response

__all__ = ["router"]

router = APIRouter(tags=["control"])


@router.post("/reset", response_class=Response, responses=ESTIMATE_RESPONSES)
def reset(tracker: TrackerDep) -> Response:
    """Restart the estimator; the estimate re-initialises from the next samples (and clears a tare)."""
    tracker.command(lambda estimator: estimator.reset())
    return estimate_response(tracker)


@router.post(
    "/tare",
    response_class=Response,
    responses={**ESTIMATE_RESPONSES, **error_responses({422: "kind is not heading or full (error invalid_request)"})},
)
def tare(
    tracker: TrackerDep,
    kind: Literal["heading", "full"] = Query(
        "heading", description="heading: zero the yaw; full: make the current orientation the reference"
    ),
) -> Response:
    """Re-reference the output; the estimator keeps running in its own frame."""
    tracker.command(lambda estimator: estimator.tare(kind))
    return estimate_response(tracker)


@router.delete("/tare", response_class=Response, responses=ESTIMATE_RESPONSES)
def clear_tare(tracker: TrackerDep) -> Response:
    """Remove the tare offset: the output is in the estimator's frame again."""
    tracker.command(lambda estimator: estimator.clear_tare())
    return estimate_response(tracker)
