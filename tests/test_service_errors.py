"""One error body for every HTTP error, on a real uvicorn server: {"error", "message", "detail"}."""

import json
import threading

from imutrack.drivers import open_source
from imutrack.drivers.phone.sensorlogger import SensorLoggerPushSource
from imutrack.errors import ConfigError, UsageError
from imutrack.orientation.fusion import FusionFilter
from imutrack.orientation.sample import Sample, Vec3
from imutrack.service.api.errors import ErrorModel
from imutrack.service.app import create_app
from imutrack.service.settings import Settings
from imutrack.service.tracker import Tracker
from support import SilentSource
from support.serving import get_json, request_json, running_server


def assert_error(status, body, expected_status, code):
    """The common shape, exactly: three keys, a one-line message, the expected code."""
    assert status == expected_status, body
    assert set(body) == {"error", "message", "detail"}, body
    ErrorModel.model_validate(body, strict=True)
    assert body["error"] == code
    assert body["message"] and "\n" not in body["message"]
    return body


class UnconsumedPushSource(SensorLoggerPushSource):
    """A push source whose reader never takes from its queue: the queue fills up."""

    def run(self, sink, stop: threading.Event) -> None:
        stop.wait()


def test_every_kind_of_error_has_the_one_shape():
    with running_server(create_app(Tracker(open_source("sensorlogger:"), FusionFilter()))) as url:
        body = assert_error(*get_json(url + "/orientation"), 503, "no_estimate")
        assert "no sample" in body["message"] and body["detail"] == {"health": "/health"}
        body = assert_error(*get_json(url + "/nowhere"), 404, "not_found")
        assert "GET /nowhere" in body["message"] and body["detail"] is None
        status, body, headers = request_json(url + "/reset")
        assert_error(status, body, 405, "method_not_allowed")
        assert headers["allow"] == "POST" and "allowed: POST" in body["message"]
        body = assert_error(*request_json(url + "/tare?kind=sideways", "POST", b"")[:2], 422, "invalid_request")
        assert body["message"] == "query.kind: Input should be 'heading' or 'full'"
        assert body["detail"] == [{"loc": ["query", "kind"], "msg": "Input should be 'heading' or 'full'",
                                   "type": "literal_error"}]
        body = assert_error(*get_json(url + "/stream?hz=0"), 422, "invalid_request")
        assert body["detail"][0]["loc"] == ["query", "hz"]
        body = assert_error(*request_json(url + "/push/sensorlogger", "POST", b"{not json")[:2], 400, "bad_body")
        assert "not JSON" in body["message"]
        body = assert_error(*request_json(url + "/push/sensorlogger", "POST", b"[1, 2]")[:2], 400, "bad_body")


def test_push_refusals_have_the_one_shape():
    source = UnconsumedPushSource(max_queued=2)
    settings = Settings(push_max_bytes=1000)
    gyro = [{"name": "gyroscope", "time": 1_000_000 * k, "values": {"x": 0.0, "y": 0.0, "z": 0.0}} for k in range(2)]
    batch = json.dumps({"sessionId": "s", "messageId": 1, "payload": gyro}).encode()
    with running_server(create_app(Tracker(source, FusionFilter()), settings)) as url:
        status, accepted, _ = request_json(url + "/push/sensorlogger", "POST", batch)
        assert status == 200 and accepted == {"accepted": 2, "rejected": 0, "ignored": 0, "reason": None}
        body = assert_error(*request_json(url + "/push/sensorlogger", "POST", batch)[:2], 503, "queue_full")
        assert "queue full" in body["message"]
        body = assert_error(*request_json(url + "/push/sensorlogger", "POST", b" " * 1001)[:2], 413, "too_large")
        assert "1000 bytes" in body["message"]
        # One byte less than the limit is read (and refused for what it is, not for its size).
        assert_error(*request_json(url + "/push/sensorlogger", "POST", b" " * 1000)[:2], 400, "bad_body")


class Refusing(FusionFilter):
    """An estimator whose tare raises ImutrackErrors and whose clear_tare fails unexpectedly."""

    def tare(self, kind):
        raise UsageError(f"cannot tare {kind} now") if kind == "heading" else ConfigError("no full tare configured")

    def clear_tare(self):
        raise RuntimeError("secret internals")


def test_imutrack_errors_and_unexpected_failures_in_a_request_map_to_the_one_shape():
    tracker = Tracker(SilentSource(), Refusing(mode="gyro"))
    tracker.process([Sample(0.01 * k, Vec3(0.0, 0.0, 0.1)) for k in range(3)])
    with running_server(create_app(tracker)) as url:
        body = assert_error(*request_json(url + "/tare?kind=heading", "POST", b"")[:2], 400, "usage_error")
        assert body["message"] == "cannot tare heading now"
        assert_error(*request_json(url + "/tare?kind=full", "POST", b"")[:2], 400, "config_error")
        body = assert_error(*request_json(url + "/tare", "DELETE", b"")[:2], 500, "internal_error")
        assert "secret" not in body["message"]
        # The service goes on answering.
        assert get_json(url + "/orientation")[0] == 200


def test_the_openapi_document_gives_every_error_the_one_model():
    with running_server(create_app(Tracker(open_source("sensorlogger:"), FusionFilter()))) as url:
        _, openapi = get_json(url + "/openapi.json")
    schemas = openapi["components"]["schemas"]
    assert "HTTPValidationError" not in schemas
    assert set(schemas["ErrorModel"]["properties"]) == {"error", "message", "detail"}
    errors = 0
    for path, operations in openapi["paths"].items():
        for method, operation in operations.items():
            for status, response in operation["responses"].items():
                if int(status) >= 400 and status != "499":  # 499: Sensor Logger's notice, a text for its user
                    errors += 1
                    schema = response["content"]["application/json"]["schema"]
                    assert schema["$ref"].endswith("/ErrorModel"), (method, path, status)
    assert errors >= 8
    health = openapi["paths"]["/health"]["get"]["responses"]["200"]["content"]["application/json"]["schema"]
    assert health["$ref"].endswith("/HealthModel")
    push = openapi["paths"]["/push/sensorlogger"]["post"]["responses"]
    assert push["200"]["content"]["application/json"]["schema"]["$ref"].endswith("/PushResultModel")
    assert {"400", "413", "503"} <= set(push)
    assert "text/plain" in push["499"]["content"]  # accepted, with a notice Sensor Logger shows its user
