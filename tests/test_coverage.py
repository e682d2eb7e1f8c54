"""service.coverage: the live coverage document is fitted only while someone reads it."""

import numpy as np

from imutrack.service.coverage import FieldCoverage


def _sphere(n: int, centre=(30.0, -10.0, 5.0), radius: float = 50.0) -> np.ndarray:
    rng = np.random.default_rng(7)
    v = rng.normal(size=(n, 3))
    return np.asarray(centre) + radius * v / np.linalg.norm(v, axis=1, keepdims=True)


def test_the_fit_runs_only_while_the_document_is_wanted():
    coverage = FieldCoverage(interval_s=0.0, wanted_s=60.0)
    for reading in _sphere(400):
        coverage.add(reading)
    coverage.refresh()  # nobody has read it: no fit, no rendering
    assert coverage.document["count"] == 0 and coverage.document["problem"] == "no magnetometer readings yet"
    coverage.want()
    coverage.refresh()
    doc = coverage.document
    assert doc["count"] == 400 and doc["problem"] is None
    assert np.linalg.norm(np.subtract(doc["centre_uT"], (30.0, -10.0, 5.0))) < 1.0
    assert abs(doc["field_uT"] - 50.0) < 1.0


def test_the_refreshes_stop_once_nobody_reads():
    coverage = FieldCoverage(interval_s=0.0, wanted_s=0.0)
    coverage.want()  # wanted until now: already past by the time of the refresh
    for reading in _sphere(100):
        coverage.add(reading)
    coverage.refresh()
    assert coverage.document["count"] == 0
