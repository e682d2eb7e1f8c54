"""The HTTP application: FastAPI over a running Tracker.

    GET /orientation   the latest estimate (JSON, see service.state), 503 before the first sample
    GET /health        liveness, source status, sample and drop counters
    GET /docs          the OpenAPI page

The orientation document is rendered once per estimator update, so a request
costs one reference read and the write of ready bytes.
"""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.responses import JSONResponse, Response
from pydantic import BaseModel, Field

from .state import EULER_CONVENTION
from .tracker import Tracker

__all__ = ["create_app"]


class QuaternionModel(BaseModel):
    """Unit quaternion, scalar first, sensor-to-earth (v_earth = q v_sensor q*)."""

    w: float
    x: float
    y: float
    z: float


class EulerModel(BaseModel):
    roll: float = Field(description="deg, about the sensor x axis")
    pitch: float = Field(description="deg, about the y axis")
    yaw: float = Field(description="deg, about the earth vertical")
    convention: str = Field(EULER_CONVENTION, description="rotation sequence")


class OrientationModel(BaseModel):
    t: float = Field(description="time of the last sample, s, on the source's clock")
    quaternion: QuaternionModel
    euler_deg: EulerModel
    frame: str = Field(description="earth frame: ENU (x east, y north, z up)")
    mode: str = Field(description="estimator mode: gyro, imu or marg")
    absolute: str = Field(description="what the mode makes absolute")
    source: str = Field(description="source kind")
    samples: int = Field(description="samples integrated so far")
    rate_hz: float | None = Field(description="measured sample rate, Hz")


def create_app(tracker: Tracker) -> FastAPI:
    """An app that starts ``tracker`` on startup and stops it on shutdown."""

    @asynccontextmanager
    async def lifespan(_app: FastAPI):
        tracker.start()
        try:
            yield
        finally:
            tracker.stop()

    app = FastAPI(
        title="imutrack",
        summary="Real-time orientation of a phone or IMU",
        description="Orientation as a unit quaternion (w, x, y, z), sensor-to-earth, earth frame ENU.",
        lifespan=lifespan,
    )

    @app.get(
        "/orientation",
        response_class=Response,
        responses={200: {"model": OrientationModel, "description": "latest estimate"}, 503: {"description": "no sample yet"}},
    )
    async def orientation() -> Response:
        state = tracker.state
        if state is None:
            return JSONResponse({"detail": "no sample received yet", "health": "/health"}, status_code=503)
        return Response(state.json_bytes, media_type="application/json")

    @app.get("/health")
    async def health() -> dict:
        return tracker.health()

    return app
