"""The served documents validate against their models: /orientation (pre-rendered bytes) and /health."""

import json
import urllib.request

import pytest
from pydantic import ValidationError

from imutrack.drivers import open_source
from imutrack.drivers.logs import CsvLogWriter
from imutrack.orientation.fusion import FusionFilter
from imutrack.orientation.sample import Sample, Vec3
from imutrack.service.api.models import HealthModel, OrientationModel
from imutrack.service.app import create_app
from imutrack.service.tracker import Tracker
from imutrack.simulator.imu import SimulatedImu
from imutrack.simulator.profiles import make_profile
from imutrack.simulator.source import SimSource
from support import FailingFilter, SilentSource
from support.serving import get_json, post_json, request_json, running_server, wait_for


def simulated_samples(seconds: float = 3.0) -> list[Sample]:
    """Noisy gyro, accelerometer and magnetometer samples of the random profile at 200 Hz."""
    batch, _ = SimulatedImu(make_profile("random", seed=4), seed=4).generate(seconds)
    return list(batch.samples())


def get_bytes(url: str) -> bytes:
    with urllib.request.urlopen(url, timeout=10) as response:
        assert response.status == 200 and response.headers["Content-Type"] == "application/json"
        return response.read()


@pytest.mark.parametrize("mode", ["gyro", "imu", "marg"])
def test_the_rendered_orientation_document_validates_in_every_mode(mode):
    tracker = Tracker(SilentSource(), FusionFilter(mode=mode))
    tracker.process(simulated_samples())
    documents = [tracker.state.json_bytes]
    with running_server(create_app(tracker)) as url:
        served = get_bytes(url + "/orientation")
        assert served == tracker.state.json_bytes  # the ready bytes, not a re-serialisation
        for kind in ("heading", "full"):
            status, _ = post_json(url + f"/tare?kind={kind}")
            assert status == 200
            documents.append(get_bytes(url + "/orientation"))
        documents.append(get_bytes(url + "/orientation"))
    for raw in documents:
        model = OrientationModel.model_validate_json(raw, strict=True)
        assert model.mode == mode and model.samples == 600 and model.diagnostics is not None
    assert OrientationModel.model_validate_json(documents[2], strict=True).frame == "tare"


def test_the_model_refuses_what_the_document_does_not_say():
    """The check above can fail: an unknown, a missing or a mistyped field does not validate."""
    tracker = Tracker(SilentSource(), FusionFilter())
    tracker.process(simulated_samples(1.0))
    document = json.loads(tracker.state.json_bytes)
    OrientationModel.model_validate(document, strict=True)
    for broken in (
        {**document, "extra": 1},
        {k: v for k, v in document.items() if k != "diagnostics"},
        {**document, "diagnostics": {**document["diagnostics"], "gyro_bias_rad_s": [0.0, 0.0]}},
        {**document, "samples": "600"},
        {**document, "quaternion": {**document["quaternion"], "q": 0.0}},
    ):
        with pytest.raises(ValidationError):
            OrientationModel.model_validate(broken, strict=True)


def assert_health(url: str) -> dict:
    status, body = get_json(url + "/health")
    assert status == 200
    HealthModel.model_validate(body, strict=True)
    return body


def test_health_validates_before_the_first_sample_and_while_live():
    with running_server(create_app(Tracker(SilentSource(), FusionFilter(mode="gyro")))) as url:
        health = assert_health(url)
    assert health["live"] is False and health["last_sample_age_s"] is None
    tracker = Tracker(SimSource("static", rate_hz=100.0, speed=4.0), FusionFilter())
    with running_server(create_app(tracker)) as url:
        wait_for(lambda: tracker.state is not None and tracker.state.samples > 20, what="samples")
        health = assert_health(url)
    assert health["live"] is True and health["source"]["kind"] == "sim" and health["mode"] == "marg"


def test_health_validates_with_a_push_source_and_after_an_estimator_failure():
    tracker = Tracker(open_source("sensorlogger:"), FailingFilter())
    tracker.process([Sample(0.01 * k, Vec3(0.0, 0.0, 0.1)) for k in range(5)])
    with running_server(create_app(tracker)) as url:
        assert request_json(url + "/push/sensorlogger", "POST", b"{broken")[0] == 400
        health = assert_health(url)
    assert "boom" in health["error"] and health["estimator"]["restarts"] == 1
    assert health["source"]["bad_batches"] == 1  # the source's own fields pass through
    broken = {**health, "samples": {**health["samples"], "lost": 3}}
    with pytest.raises(ValidationError):
        HealthModel.model_validate(broken, strict=True)


def test_every_kind_of_source_reports_health_in_the_one_vocabulary(tmp_path):
    """The source block validates for each driver: the shared names are typed, the time faults closed."""
    log = tmp_path / "log.csv"
    with CsvLogWriter(log, ("gyr",), {"rate_hz": 100}) as writer:
        for k in (0, 1, 1, 3):  # a repeated time
            writer.write(Sample(0.01 * k, Vec3(0.0, 0.0, 0.1)))
    urls = ["sim", f"replay:{log}?speed=max", "serial:///dev/null?protocol=imutrack", "sensorserver://127.0.0.1:9",
            "phyphox://127.0.0.1:9", "sensorlogger:"]
    for url in urls:
        health = Tracker(open_source(url), FusionFilter()).health()
        HealthModel.model_validate(health, strict=True)
        assert health["source"]["samples"] == 0, url
    replay = Tracker(open_source(f"replay:{log}"), FusionFilter()).health()
    assert replay["source"]["time"]["repeat"] == 1
    old = {**replay, "source": {**replay["source"], "time": {**replay["source"]["time"], "repeats": 1}}}
    with pytest.raises(ValidationError):
        HealthModel.model_validate(old, strict=True)
    with running_server(create_app(Tracker(SilentSource(), FusionFilter()))) as url:
        assert set(assert_health(url)["source"]) == {"kind", "name", "live", "samples"}  # no null for what it lacks
