"""The HTTP application: FastAPI over a running Tracker, assembled from the routers of service.api.

    GET /              the live page: a 3D view of the device, the numbers, the health
    GET /orientation   the latest estimate (JSON, see service.state), 503 before the first sample
    GET /stream        the estimate as a live Server-Sent Events stream (?hz=30 caps the rate)
    GET /health        liveness, source status, sample and drop counters
    GET /calibration   the calibration in force and the magnetometer's coverage of the sphere (points)
    POST /reset        restart the estimator (it re-initialises from the next samples)
    POST /tare         ?kind=heading: the current heading becomes zero;
                       ?kind=full: the current orientation becomes the identity
    DELETE /tare       remove the tare offset
    POST /push/NAME    a push source's endpoint (Sensor Logger: /push/sensorlogger, source
                       sensorlogger:), only while such a source runs
    GET /docs          the OpenAPI page

Every error has one body, {"error": code, "message": line, "detail": extra} (service.api.errors).
"""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI

from imutrack.drivers.source import PushSource

from .api import calibration, control, health, orientation, page, push
from .api.errors import EXCEPTION_HANDLERS
from .settings import Settings
from .tracker import Tracker

__all__ = ["create_app"]


@asynccontextmanager
async def _lifespan(app: FastAPI):
    tracker = app.state.tracker
    tracker.start()
    try:
        yield
    finally:
        tracker.stop()


def create_app(tracker: Tracker, settings: Settings | None = None) -> FastAPI:
    """An app that starts ``tracker`` on startup and stops it on shutdown.

    ``settings``: the service's bounds (push body size, stream keepalive); default: the
    ``IMUTRACK_*`` environment over the defaults.
    """
    app = FastAPI(
        title="imutrack",
        summary="Real-time orientation of a phone or IMU",
        description="Orientation as a unit quaternion (w, x, y, z), sensor-to-earth, earth frame ENU. "
        'Every error answers {"error": machine code, "message": one line, "detail": extra or null}.',
        lifespan=_lifespan,
        exception_handlers=EXCEPTION_HANDLERS,
    )
    app.state.tracker = tracker
    app.state.settings = Settings.resolve() if settings is None else settings
    for router in (orientation.router, health.router, control.router, calibration.router, page.router):
        app.include_router(router)
    if isinstance(tracker.source, PushSource):
        app.include_router(push.router, prefix=f"/push/{tracker.source.push_path}")
    return app
