"""The values of the x-IMU3 export fixtures (tests/fixtures/xio*): four samples ``period_s`` apart."""

from __future__ import annotations

import math

import numpy as np

G = 9.80665  # m/s^2 per g, as x-IMU3 exports acceleration
S = math.sqrt(0.5)


def check_xio_values(rec, period_s: float) -> None:
    """A fixture read whole: gyro deg/s -> rad/s, acc g -> m/s^2, magnetometer (a.u., kept) and the
    quaternion interpolated onto the inertial times (at 0 and 2 periods, and 1 and 3)."""
    b = rec.batch
    np.testing.assert_allclose(b.t, period_s * np.arange(4), atol=1e-15)
    np.testing.assert_allclose(b.gyr[0], [math.pi / 2, -math.pi / 4, math.pi], rtol=1e-15)
    np.testing.assert_allclose(b.gyr[3], np.radians([1.0, 2.0, 3.0]), rtol=1e-15)
    np.testing.assert_allclose(b.acc[1], [0.5 * G, -0.5 * G, G], rtol=1e-15)
    np.testing.assert_allclose(b.acc[2], [0.0, 0.25 * G, -G], rtol=1e-15)
    # magnetometer at 0 and 2 periods: exact, half way, exact, after the end
    np.testing.assert_allclose(b.mag[:3], [[0.25, 0.5, -0.75], [0.5, 0.25, -1.0], [0.75, 0.0, -1.25]])
    assert np.isnan(b.mag[3]).all()
    assert any("a.u." in note for note in rec.metadata["notes"])
    # quaternion at 1 and 3 periods: before (NaN), identity, half way to 180 deg about x, exact
    assert np.isnan(rec.reference[0]).all()
    np.testing.assert_array_equal(rec.reference[1], [1, 0, 0, 0])
    np.testing.assert_allclose(rec.reference[2], [S, S, 0, 0], atol=1e-15)
    np.testing.assert_array_equal(rec.reference[3], [0, 1, 0, 0])
