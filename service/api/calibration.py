"""GET /calibration: the calibration in force and the magnetometer readings' coverage of the sphere.

The coverage document is rendered by the tracker (service.coverage) at most once a second
after an estimator update, while it is being read: a request reads the last one rendered and
keeps the refreshes going for the next ten seconds (the first read after a pause may see an
older document; the next, a second later, a fresh one). The live page draws its points as a
rotating cloud: a calibrated magnetometer's points lie on a sphere about the origin, an
uncalibrated one's on an ellipsoid off it; the fraction of the sphere covered tells whether
a calibration from these readings would be trustworthy (``imutrack calibrate``).
"""

from __future__ import annotations

from fastapi import APIRouter

from .deps import TrackerDep
from .models import CalibrationDocumentModel

__all__ = ["router"]

router = APIRouter(tags=["calibration"])


@router.get("/calibration", response_model=CalibrationDocumentModel)
async def calibration(tracker: TrackerDep) -> dict:
    """{"calibration": the one in force (as in /health) or null, "coverage": {"points_uT": [[x, y, z], ...]
    (readings at least 2 uT apart, the last 1500), "count", "coverage" (0..1 of 288 equal-area
    direction bins, by an ellipsoid fit to the points), "residual_rms_uT", "field_uT",
    "centre_uT", "problem" (why there is no fit yet)}}."""
    status = tracker.source.status()
    tracker.coverage.want()
    return {"calibration": status.get("calibration"), "coverage": tracker.coverage.document}
