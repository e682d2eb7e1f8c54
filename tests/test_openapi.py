"""The served OpenAPI document: complete, true to the service (schemathesis), and its docs pages offline."""

from __future__ import annotations

import hypothesis
import pytest
import requests
import schemathesis
from hypothesis import HealthCheck, Phase
from schemathesis.specs.openapi import checks

from imutrack.drivers import open_source
from imutrack.orientation import quaternion as quat
from imutrack.orientation.fusion import FusionFilter
from imutrack.service.app import create_app
from imutrack.service.settings import Settings
from imutrack.service.tracker import Tracker
from imutrack.simulator.imu import ImuSpec
from imutrack.simulator.phone import PhoneSensors, SensorLoggerPusher
from imutrack.simulator.profiles import Static
from support import wait_for
from support.browser import CHROMIUM, Browser
from support.serving import get_json, request_json, running_server, wait_for_json

Q_TRUE = quat.from_euler_zyx([0.5, 0.2, -0.1])

#: What schemathesis checks of every response: no 5xx, a documented status, the documented
#: content type, headers and body schema, and a correct Allow header on 405.
CHECKS = [
    schemathesis.checks.not_a_server_error,
    checks.status_code_conformance,
    checks.content_type_conformance,
    checks.response_headers_conformance,
    checks.response_schema_conformance,
    checks.allow_header_conformance,
]


def _push_app():
    """A service with every route: a push source (so /push/sensorlogger exists) fed by the fuzzer."""
    return create_app(Tracker(open_source("sensorlogger:"), FusionFilter()), Settings())


def test_every_operation_documents_its_request_body_and_responses():
    with running_server(_push_app()) as url:
        status, document = get_json(url + "/openapi.json")
    assert status == 200
    paths = document["paths"]
    per_device = {"/orientation", "/stream", "/health", "/calibration", "/reset", "/tare"}
    assert set(paths) == {*per_device, *(f"/devices/{{name}}{path}" for path in per_device), "/devices", "/relative",
                          "/relative/stream", "/push/sensorlogger", "/devices/default/push/sensorlogger"}
    for path, operations in paths.items():
        for method, operation in operations.items():
            responses = operation["responses"]
            assert "200" in responses and {"400", "401"} <= set(responses), (method, path)
            for code, response in responses.items():
                assert response.get("content"), (method, path, code)  # every response has its media type
                for media in response["content"].values():
                    assert path.endswith("/stream") or media.get("schema"), (method, path, code)
            if path.startswith("/devices/{name}") or path.startswith("/relative"):
                assert "404" in responses, (method, path)  # an unknown device
            if method in ("post", "delete"):
                assert "403" in responses, (method, path)
    push = paths["/push/sensorlogger"]["post"]
    body = push["requestBody"]["content"]["application/json"]["schema"]
    assert body["required"] == ["payload"] and body["properties"]["payload"]["type"] == "array"
    assert {"413", "415", "503"} <= set(push["responses"])
    health = paths["/health"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert health == {"$ref": "#/components/schemas/HealthModel"}


def test_405_lists_every_method_of_the_path():
    with running_server(_push_app()) as url:
        status, body, headers = request_json(url + "/tare", "PUT", b"")
        get_status, _, get_headers = request_json(url + "/tare")
    assert status == 405 and body["error"] == "method_not_allowed"
    assert headers["allow"] == "DELETE, POST" and "DELETE, POST" in body["message"]
    assert get_status == 405 and get_headers["allow"] == "DELETE, POST"


def test_schemathesis_finds_no_server_error_and_no_schema_violation():
    """Bounded property-based runs over every operation of the served document (the push body
    included: its schema makes schemathesis send Sensor Logger batches)."""
    with running_server(_push_app()) as url:
        # Two seconds of a phone first, so that there is an estimate (GET /orientation: 200, not 503).
        pusher = SensorLoggerPusher(url + "/push/sensorlogger", PhoneSensors(Static(Q_TRUE), spec=ImuSpec.ideal()))
        assert pusher.post(pusher.body(None, 2.0)) == 200
        wait_for_json(url + "/orientation", what="an estimate")
        schema = schemathesis.openapi.from_url(url + "/openapi.json")
        operations = [result.ok() for result in schema.get_all_operations()]
        # GET /orientation, /stream, /health, /calibration; POST /reset, /tare; DELETE /tare: each also under
        # /devices/{name}; GET /devices, /relative, /relative/stream; the push, also under /devices/default.
        assert len(operations) == 19
        pushed: list[int] = []
        for operation in operations:
            _fuzz(url, operation, pushed)
        assert pushed, "schemathesis never sent a push body the source accepted"


def _fuzz(base: str, operation, pushed: list[int]) -> None:
    """Up to 25 generated requests to ``operation``, each response checked; accepted push counts into ``pushed``."""

    @hypothesis.settings(max_examples=25, deadline=None, database=None, derandomize=True,
                         phases=[Phase.explicit, Phase.generate], suppress_health_check=list(HealthCheck))
    @hypothesis.given(case=operation.as_strategy())
    def check(case):
        if operation.path.endswith("/stream"):  # a live stream never ends: its head is what is checked
            with requests.get(base + case.formatted_path, params=case.query, stream=True, timeout=10) as response:
                assert response.status_code in (200, 404, 422), response.status_code
                expected = "text/event-stream" if response.status_code == 200 else "application/json"
                assert response.headers["content-type"].startswith(expected)
            return
        response = case.call(timeout=10)
        case.validate_response(response, checks=CHECKS)
        if operation.path.startswith("/push") and response.status_code == 200:
            pushed.append(response.json()["accepted"])

    check()


@pytest.mark.skipif(CHROMIUM is None, reason="chromium is not installed")
@pytest.mark.parametrize("page, rendered", [
    ("/docs", "document.querySelectorAll('.opblock').length"),
    ("/redoc", "document.querySelectorAll('[data-section-id]').length"),
])
def test_the_docs_pages_load_everything_from_the_service_itself(page, rendered):
    """Swagger UI and ReDoc render in Chromium with every resource from the service; anything else
    (ReDoc's logo) is blocked by the page's Content-Security-Policy, never fetched from a CDN."""
    watch = ("window.blocked = []; document.addEventListener('securitypolicyviolation', "
             "e => window.blocked.push(e.blockedURI));")
    with running_server(_push_app()) as url, Browser("about:blank") as browser:
        browser.call("Page.enable")
        browser.call("Page.addScriptToEvaluateOnNewDocument", source=watch)
        browser.call("Page.navigate", url=url + page)
        wait_for(lambda: (browser.evaluate(rendered) or 0) >= 6, f"{page} to render the operations", timeout=30)
        resources = browser.evaluate("performance.getEntriesByType('resource').map(e => e.name)")
        blocked = browser.evaluate("window.blocked")
        document_url = browser.evaluate("location.href")
    assert document_url == url + page
    assert url + "/openapi.json" in resources and any("/docs-assets/" in name for name in resources)
    elsewhere = [name for name in resources if not name.startswith(url + "/")]
    assert all(name in blocked for name in elsewhere), (elsewhere, blocked)
