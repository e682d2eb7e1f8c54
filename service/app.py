"""The HTTP application: FastAPI over a running Tracker, assembled from the routers of service.api.

    GET /              the live page: a 3D view of the device, the numbers, the health
    GET /orientation   the latest estimate (JSON, see service.state), 503 before the first sample
    GET /stream        the estimate as a live Server-Sent Events stream (?hz=30 caps the rate)
    GET /health        liveness, source status, sample and drop counters (and --publish's, as publish)
    GET /calibration   the calibration in force and the magnetometer's coverage of the sphere (points)
    POST /reset        restart the estimator (it re-initialises from the next samples)
    POST /tare         ?kind=heading: the current heading becomes zero;
                       ?kind=full: the current orientation becomes the identity
    DELETE /tare       remove the tare offset
    POST /push/NAME    a push source's endpoint (Sensor Logger: /push/sensorlogger, source
                       sensorlogger:), only while such a source runs
    GET /docs          the OpenAPI page (Swagger UI), GET /redoc the same in ReDoc: both from assets
                       the app serves itself (service.api.docs), nothing from a CDN

Every error has one body, {"error": code, "message": line, "detail": extra} (service.api.errors).
Every request passes service.guard first (Host, token, origin; CORS only for --cors origins).
"""

from __future__ import annotations

from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware

from imutrack.drivers.source import PushSource
from imutrack.errors import ConfigError

from .api import calibration, control, docs, health, orientation, page, push
from .api.errors import EXCEPTION_HANDLERS, error_responses
from .api.streams import Streams
from .guard import Guard
from .publish import Publisher
from .settings import Settings
from .tracker import Tracker

__all__ = ["create_app"]


@asynccontextmanager
async def _lifespan(app: FastAPI):
    tracker, publisher = app.state.tracker, app.state.publisher
    if publisher is not None:  # first: it sets the will of the broker's connection before anything connects
        publisher.start()
    tracker.start()
    try:
        yield
    finally:
        tracker.stop()
        if publisher is not None:
            publisher.stop()


#: Responses the guard may give any route, and those it gives state-changing routes besides.
_GUARDED = error_responses({
    400: "the Host header names no name of this service (error bad_host)",
    401: "the service has a token and the request did not carry it (error unauthorized)",
})
_STATE_CHANGING = error_responses({403: "sent by a page of another origin (error cross_origin)"})


def create_app(tracker: Tracker, settings: Settings | None = None, publisher: Publisher | None = None) -> FastAPI:
    """An app that starts ``tracker`` on startup and stops it on shutdown.

    ``publisher``: a service.publish.Publisher (``--publish``) that watches the tracker; it is
    started before the tracker and stopped after it, and ``/health`` reports it as ``publish``.

    ``settings``: where it listens, its token and its bounds; default: the ``IMUTRACK_*``
    environment over the defaults. A host beyond loopback without a token is a ConfigError:
    the service is never open to a network silently (``imutrack serve`` generates a token).
    """
    settings = Settings.resolve() if settings is None else settings
    if not settings.loopback_only and settings.token is None:
        raise ConfigError(f"--host {settings.host} reaches beyond this machine: give --token (or IMUTRACK_TOKEN)")
    app = FastAPI(
        title="imutrack",
        summary="Real-time orientation of a phone or IMU",
        description="Orientation as a unit quaternion (w, x, y, z), sensor-to-earth, earth frame ENU. "
        'Every error answers {"error": machine code, "message": one line, "detail": extra or null}.',
        lifespan=_lifespan,
        docs_url=None,  # api.docs serves both pages, from assets of its own
        redoc_url=None,
        exception_handlers=EXCEPTION_HANDLERS,
    )
    app.state.tracker = tracker
    app.state.publisher = publisher
    app.state.settings = settings
    app.state.streams = Streams(settings.max_streams)
    included = [(orientation.router, "", _GUARDED), (health.router, "", _GUARDED), (page.router, "", _GUARDED),
                (calibration.router, "", _GUARDED), (control.router, "", {**_GUARDED, **_STATE_CHANGING})]
    if isinstance(tracker.source, PushSource):
        included.append((push.router_for(tracker.source), f"/push/{tracker.source.push_path}",
                         {**_GUARDED, **_STATE_CHANGING}))
    app.router.routes.insert(0, orientation.HOT_ROUTE)  # before every other route: see its docstring
    app.include_router(docs.router)
    app.mount(docs.ASSETS, docs.assets())
    allow: dict[str, set[str]] = {}
    for router, prefix, responses in included:
        app.include_router(router, prefix=prefix, responses=responses)
        for route in router.routes:
            allow.setdefault(prefix + route.path, set()).update(route.methods)  # type: ignore[attr-defined]
    # The Allow header of a 405 (api.errors): every method of the path, not the first route's alone.
    app.state.allow = {path: ", ".join(sorted(methods)) for path, methods in allow.items()}
    if settings.cors:
        app.add_middleware(CORSMiddleware, allow_origins=list(settings.cors), allow_methods=["GET", "POST", "DELETE"],
                           allow_headers=["Authorization", "Content-Type"])
    app.add_middleware(Guard, settings=settings)  # added last: the outermost
    return app
