"""The HTTP application: FastAPI over a running Tracker.

    GET /              the live page: a 3D view of the device, the numbers, the health
    GET /orientation   the latest estimate (JSON, see service.state), 503 before the first sample
    GET /stream        the estimate as a live Server-Sent Events stream (?hz=30 caps the rate)
    GET /health        liveness, source status, sample and drop counters
    POST /reset        restart the estimator (it re-initialises from the next samples)
    POST /tare         ?kind=heading: the current heading becomes zero;
                       ?kind=full: the current orientation becomes the identity
    DELETE /tare       remove the tare offset
    POST /push/sensorlogger   Sensor Logger's HTTP push (source sensorlogger:)
    GET /docs          the OpenAPI page

The orientation document is rendered once per estimator update, so a request
costs one reference read and the write of ready bytes.
"""

from __future__ import annotations

import asyncio
from contextlib import asynccontextmanager
from importlib import resources

from typing import Literal

from fastapi import FastAPI, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import HTMLResponse, JSONResponse, Response, StreamingResponse
from pydantic import BaseModel, Field

from imutrack.drivers.phone.sensorlogger import SensorLoggerPushSource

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


class DiagnosticsModel(BaseModel):
    gyro_bias_rad_s: list[float] = Field(description="estimated gyro bias (x, y, z), rad/s, sensor frame")
    gyro_bias_sigma_rad_s: list[float] = Field(description="its standard deviation per axis, rad/s")
    rest: bool = Field(description="the device is at rest")
    mag_disturbed: bool = Field(description="a magnetic disturbance is being rejected")
    acc_rejected: bool = Field(description="the last accelerometer reading was rejected (only with the acc_max_dev gate on; off by default)")


class OrientationModel(BaseModel):
    t: float = Field(description="time of the last sample, s, on the source's clock")
    quaternion: QuaternionModel
    euler_deg: EulerModel
    frame: str = Field(description="what the quaternion maps into: ENU (x east, y north, z up) in marg mode; "
                       "'ENU tilt, heading from start' (imu), 'start' (gyro), 'tare' or '..., heading tared' after a tare")
    mode: str = Field(description="estimator mode: gyro, imu or marg")
    absolute: str = Field(description="what the mode makes absolute")
    source: str = Field(description="source kind")
    samples: int = Field(description="samples integrated so far")
    rate_hz: float | None = Field(description="measured sample rate, Hz")
    diagnostics: DiagnosticsModel


_ESTIMATE_RESPONSES = {
    200: {"model": OrientationModel, "description": "the latest estimate"},
    503: {"description": "no sample received yet"},
}


#: Largest Sensor Logger batch accepted (the app sends far less: about 1 s of sensor data).
_MAX_PUSH_BYTES = 8 * 1024 * 1024
_PAGE = resources.files("imutrack.service").joinpath("static/index.html").read_text(encoding="utf-8")
_NO_CACHE = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
#: An SSE comment line is sent after this many seconds without an estimate, so
#: proxies and clients can tell a quiet source from a dead connection.
_KEEPALIVE_S = 10.0


async def _events(tracker: Tracker, period_s: float):
    """Yield each newly published state's ready bytes as an SSE event, checking every period_s."""
    last = None
    quiet = 0.0
    while True:
        state = tracker.state
        if state is not None and state is not last:
            last = state
            quiet = 0.0
            yield b"data: " + state.json_bytes + b"\n\n"
        elif quiet >= _KEEPALIVE_S:
            quiet = 0.0
            yield b": keepalive\n\n"
        await asyncio.sleep(period_s)
        quiet += period_s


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

    def orientation_response() -> Response:
        state = tracker.state
        if state is None:
            return JSONResponse({"detail": "no sample received yet", "health": "/health"}, status_code=503)
        return Response(state.json_bytes, media_type="application/json")

    @app.get("/orientation", response_class=Response, responses=_ESTIMATE_RESPONSES)
    async def orientation() -> Response:
        """The latest estimate: unit quaternion (w, x, y, z), sensor-to-earth (ENU), and Euler angles."""
        return orientation_response()

    @app.get(
        "/stream",
        response_class=StreamingResponse,
        responses={200: {"content": {"text/event-stream": {}}, "description": "one `data:` event per new estimate"}},
    )
    async def stream(hz: float = Query(30.0, gt=0.0, le=1000.0, description="maximum events per second")):
        """Server-Sent Events: each new estimate as `data: <the /orientation document>`, at most ``hz`` a second."""
        return StreamingResponse(_events(tracker, 1.0 / hz), media_type="text/event-stream", headers=_NO_CACHE)

    @app.get("/", response_class=HTMLResponse, include_in_schema=False)
    async def page() -> HTMLResponse:
        return HTMLResponse(_PAGE)

    @app.post("/reset", responses=_ESTIMATE_RESPONSES)
    def reset() -> Response:
        """Restart the estimator; the estimate re-initialises from the next samples (and clears a tare)."""
        tracker.command(lambda estimator: estimator.reset())
        return orientation_response()

    @app.post("/tare", responses=_ESTIMATE_RESPONSES)
    def tare(kind: Literal["heading", "full"] = Query("heading", description="heading: zero the yaw; full: make the current orientation the reference")) -> Response:
        """Re-reference the output; the estimator keeps running in its own frame."""
        tracker.command(lambda estimator: estimator.tare(kind))
        return orientation_response()

    @app.delete("/tare", responses=_ESTIMATE_RESPONSES)
    def clear_tare() -> Response:
        """Remove the tare offset: the output is in the estimator's frame again."""
        tracker.command(lambda estimator: estimator.clear_tare())
        return orientation_response()

    @app.post(
        "/push/sensorlogger",
        responses={
            200: {"description": "batch accepted: counts of entries accepted, rejected, ignored"},
            400: {"description": "not a Sensor Logger batch"},
            409: {"description": "the service is not running a sensorlogger: source"},
            413: {"description": "the batch is larger than 8 MiB"},
            503: {"description": "the queue is full: the batch was refused"},
        },
    )
    async def push_sensorlogger(request: Request) -> JSONResponse:
        """Sensor Logger posts its JSON batches here (set the app's push URL to http://THIS_HOST:PORT/push/sensorlogger)."""
        source = tracker.source
        if not isinstance(source, SensorLoggerPushSource):
            return JSONResponse({"ok": False, "error": "not_sensorlogger", "reason": f"the source is {source.name}; serve --source sensorlogger:"}, status_code=409)
        body = bytearray()
        async for chunk in request.stream():
            body += chunk
            if len(body) > _MAX_PUSH_BYTES:
                return JSONResponse({"ok": False, "error": "too_large", "reason": f"a batch is at most {_MAX_PUSH_BYTES} bytes"}, status_code=413)
        # Parsing a batch takes milliseconds: off the event loop, so streams and requests go on.
        result = await run_in_threadpool(source.accept, bytes(body))
        status = 200 if result["ok"] else {"bad_body": 400, "queue_full": 503}.get(result["error"], 400)
        return JSONResponse(result, status_code=status)

    @app.get("/health")
    async def health() -> dict:
        return tracker.health()

    return app
