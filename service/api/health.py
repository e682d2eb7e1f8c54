"""GET /health: liveness, the source's status, sample and drop counters (Tracker.health), and --publish's."""

from __future__ import annotations

from fastapi import APIRouter, Request

from .deps import TrackerDep
from .models import HealthModel

__all__ = ["router"]

router = APIRouter(tags=["health"])


@router.get("/health", response_model=HealthModel, response_model_exclude_unset=True)
async def health(tracker: TrackerDep, request: Request) -> dict:
    """Is the source live; what it says of itself; samples received, integrated and dropped by reason;
    what ``--publish`` sent to its broker."""
    body = tracker.health()
    publisher = request.app.state.publisher
    if publisher is not None:
        body["publish"] = publisher.stats()
    return body
