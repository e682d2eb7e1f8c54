"""The calibration fits against their truths: exact ellipsoids, scipy's geometric fit as an oracle,
the simulator's distortions swept over the issue's range, refusals, rest, static poses."""

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import least_squares

from imutrack.errors import CalibrationError
from imutrack.orientation import quaternion as quat
from imutrack.orientation.calibration import (
    DEFAULT_BINS,
    Calibration,
    Collector,
    MagFitLimits,
    SphereBins,
    calibrate,
    fit_accelerometer,
    fit_magnetometer,
    li_griffiths,
    rest_mask,
)
from imutrack.orientation.sample import Sample, SampleBatch, Vec3
from imutrack.simulator.imu import ImuSpec, SimulatedImu
from imutrack.simulator.profiles import Profile, make_profile


def random_soft_iron(rng, ratio):
    """A symmetric soft-iron matrix with axis ratio ``ratio`` (longest / shortest) in a random frame."""
    r = quat.to_matrix(quat.normalize(rng.standard_normal(4)))
    return r @ np.diag([ratio, 1.0, 1.0 / math.sqrt(ratio)]) @ r.T


def normalised(w):
    return w / np.cbrt(np.linalg.det(w))


def unit_directions(rng, n):
    d = rng.standard_normal((n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def test_exact_ellipsoid_is_recovered_exactly():
    """Noise-free points on m = S u + o, |u| = B: the algebraic step alone gives the quadric
    (m - o)' (S S')^-1 (m - o) = B^2, and the full fit W = S^-1 (with the field given)."""
    rng = np.random.default_rng(1)
    s = random_soft_iron(rng, 1.3)
    o = np.array([60.0, -70.0, 30.0])
    m = 48.0 * unit_directions(rng, 2000) @ s.T + o
    offset, q = li_griffiths(m)
    np.testing.assert_allclose(offset, o, atol=1e-8)
    np.testing.assert_allclose(q, np.linalg.inv(s @ s.T) / 48.0**2, rtol=1e-8, atol=1e-14)
    fit = fit_magnetometer(m, field_uT=48.0)
    np.testing.assert_allclose(fit.matrix, np.linalg.inv(s), atol=1e-9)
    assert fit.residual_rms_uT < 1e-8 and fit.coverage > 0.95


def test_refined_fit_agrees_with_scipy_geometric_oracle():
    """With noise and two thirds of the sphere, the refined fit is the minimiser of the first-order
    geometric distance (|P d| - 1) / |P e|: scipy's least_squares (trust region, its own
    finite-difference Jacobian) from a different start lands on the same point."""
    rng = np.random.default_rng(2)
    s = random_soft_iron(rng, 1.2)
    o = np.array([20.0, 10.0, -35.0])
    u = unit_directions(rng, 3000)
    u = u[u[:, 2] > -0.3]  # about 2/3 of the sphere
    m = 50.0 * u @ s.T + o + 0.4 * rng.standard_normal((len(u), 3))
    fit = fit_magnetometer(m, field_uT=50.0)

    def residual(x):
        p = np.array([[x[3], x[4], x[5]], [x[4], x[6], x[7]], [x[5], x[7], x[8]]])
        u = (m - x[:3]) @ p
        n = np.linalg.norm(u, axis=1)
        return (n - 1.0) / np.linalg.norm((u / n[:, None]) @ p, axis=1)

    start = np.concatenate([m.mean(axis=0), [1 / 50, 0, 0, 1 / 50, 0, 1 / 50]])
    oracle = least_squares(residual, start, method="trf", xtol=1e-14, ftol=1e-14, gtol=1e-14).x
    np.testing.assert_allclose(fit.offset_uT, oracle[:3], atol=1e-6)
    p = np.array([[oracle[3], oracle[4], oracle[5]], [oracle[4], oracle[6], oracle[7]],
                  [oracle[5], oracle[7], oracle[8]]])
    np.testing.assert_allclose(fit.matrix, 50.0 * p, atol=1e-8)
    # and the residual it reports is that solution's, on the calibrated sphere
    rms = np.sqrt(np.mean((np.linalg.norm((m - oracle[:3]) @ p, axis=1) * 50.0 - 50.0) ** 2))
    assert fit.residual_rms_uT == pytest.approx(rms, rel=1e-6)
    assert 0.3 < fit.residual_rms_uT < 0.5  # the noise along the radius (0.4 uT per axis)
    assert np.linalg.norm(np.array(fit.offset_uT) - o) < 0.2


def test_geometric_refinement_is_unbiased_where_the_radial_residual_is_not():
    """A third of the sphere, mostly at a few rests (the bursts profile): over noise draws the
    offset's mean error is within a few of its reported sigmas (the radial residual |P d| - 1
    would be 0.5-0.8 uT off here)."""
    batch, _ = simulated("bursts", 4, (55.7, 55.5, -61.7), np.eye(3), mag_noise=0.0)
    errors, sigmas = [], []
    for seed in range(6):
        noisy = batch.mag + 0.4 * np.random.default_rng(seed).standard_normal(batch.mag.shape)
        fit = fit_magnetometer(noisy)
        errors.append(np.array(fit.offset_uT) - (55.7, 55.5, -61.7))
        sigmas.append(fit.offset_sigma_uT)
    assert np.all(np.abs(np.mean(errors, axis=0)) < 3 * np.mean(sigmas, axis=0))
    assert np.max(np.linalg.norm(errors, axis=1)) < 0.3


def test_det_normalisation_without_a_field_strength():
    rng = np.random.default_rng(3)
    s = random_soft_iron(rng, 1.25)
    m = 45.0 * unit_directions(rng, 1000) @ s.T + np.array([5.0, 5.0, 5.0])
    fit = fit_magnetometer(m)
    assert np.linalg.det(fit.matrix) == pytest.approx(1.0, rel=1e-9)
    np.testing.assert_allclose(fit.matrix, normalised(np.linalg.inv(s)), atol=1e-9)
    assert fit.field_uT == pytest.approx(45.0 * np.cbrt(np.linalg.det(s)), rel=1e-9)


def simulated(profile, seed, hard, soft, bias=(0.02, -0.01, 0.005), duration=60.0, **spec):
    spec = dataclasses.replace(ImuSpec(**spec), mag_hard_iron_uT=tuple(hard), mag_soft_iron=tuple(np.ravel(soft)),
                               gyro_bias=bias)
    return SimulatedImu(make_profile(profile, seed=seed), 200.0, spec, seed=seed).generate(duration)


#: The issue's sweep: offsets up to twice the earth field (50 uT), soft-iron axis ratios up to 1.3.
SWEEP = [(k, offset, ratio) for k, (offset, ratio) in enumerate([(0.0, 1.0), (25.0, 1.1), (50.0, 1.2), (75.0, 1.3),
                                                                  (100.0, 1.3), (100.0, 1.05)])]


@pytest.mark.parametrize("profile", ["random", "bursts"])
@pytest.mark.parametrize("k, offset, ratio", SWEEP)
def test_sweep_meets_the_targets(profile, k, offset, ratio):
    """60 s logs with the simulator's realistic noise: hard iron within 0.5 uT, soft iron within 1%
    (the shape: W up to its scale, which without a field strength is fixed by det W = 1), gyro
    bias within 2e-4 rad/s of the true bias over the rests used."""
    rng = np.random.default_rng(100 + k)
    direction = rng.standard_normal(3)
    hard = offset * direction / np.linalg.norm(direction)
    soft = random_soft_iron(rng, ratio)
    batch, truth = simulated(profile, k, hard, soft)
    report = calibrate(batch)
    mag = report.calibration.mag
    assert mag is not None, report.refused
    assert np.linalg.norm(np.array(mag.offset_uT) - hard) < 0.5
    target = normalised(np.linalg.inv(soft))
    assert np.linalg.norm(mag.matrix - target) / np.linalg.norm(target) < 0.01
    assert mag.field_uT == pytest.approx(50.0 * np.cbrt(np.linalg.det(soft)), rel=0.005)
    assert 0.3 < mag.residual_rms_uT < 0.6  # the noise (0.4 uT per axis), not the distortion
    if profile == "bursts":
        gyro = report.calibration.gyro
        assert gyro is not None, report.refused
        assert np.abs(np.array(gyro.bias_rad_s) - truth.gyro_bias[report.rest].mean(axis=0)).max() < 2e-4
    else:  # smooth random motion never rests: no gyro calibration, and it says so
        assert "rest" in report.refused["gyr"]


def test_too_little_coverage_is_refused_with_the_reason():
    batch, _ = simulated("bursts", 1, (20.0, 0.0, 0.0), np.eye(3), duration=20.0)
    with pytest.raises(CalibrationError, match=r"cover \d+% of the directions .* turn the device") as error:
        fit_magnetometer(batch.mag, limits=MagFitLimits(min_coverage=0.5))
    assert error.value.partial is not None and error.value.partial.coverage < 0.5
    report = calibrate(batch, mag_limits=MagFitLimits(min_coverage=0.5))
    assert report.calibration.mag is None and "cover" in report.refused["mag"]
    assert report.partial_mag is not None


def test_a_narrow_band_of_directions_is_refused():
    """Coning keeps the field within a band: a degenerate ellipsoid fits it, which the axis ratio
    gives away (its own coverage figure would claim most of the sphere)."""
    batch, _ = simulated("coning", 0, (20.0, 0.0, 0.0), np.eye(3))
    with pytest.raises(CalibrationError, match="axes differ by a factor .* too narrow a band"):
        fit_magnetometer(batch.mag)


def test_too_few_or_constant_readings_are_refused():
    with pytest.raises(CalibrationError, match="at least 100"):
        fit_magnetometer(np.ones((10, 3)))
    with pytest.raises(CalibrationError, match="do not change"):
        fit_magnetometer(np.ones((500, 3)))


def test_planar_turns_are_refused():
    """Turning about the vertical only: the readings lie on a circle, which no ellipsoid pins down
    (a sphere through it fits as well as the truth): refused for its coverage."""
    phi = np.linspace(0, 2 * np.pi, 2000)
    m = np.stack([25 * np.cos(phi), 25 * np.sin(phi), np.full_like(phi, -43.0)], axis=1)
    m += 0.4 * np.random.default_rng(0).standard_normal(m.shape)
    with pytest.raises(CalibrationError, match="cover"):
        fit_magnetometer(m)


@given(st.integers(0, 2**32 - 1))
@settings(max_examples=30, deadline=None)
def test_bins_have_equal_area(seed):
    """Uniform directions fill every bin in proportion to its area: equal counts within sampling noise."""
    rng = np.random.default_rng(seed)
    bins = SphereBins(6, 12)
    counts = np.bincount(bins.index(unit_directions(rng, 72_000)), minlength=bins.count)
    assert counts.sum() == 72_000
    assert np.all(np.abs(counts - 1000) < 6 * math.sqrt(1000))
    centres = bins.centres()
    np.testing.assert_array_equal(bins.index(centres), np.arange(bins.count))
    assert all(bins.index_one(*c) == k for k, c in enumerate(centres))


def test_coverage_counts_bins_visited():
    bins = DEFAULT_BINS
    up = np.tile([0.0, 0.0, 1.0], (5, 1))
    assert bins.coverage(up) == pytest.approx(1 / bins.count)
    assert bins.coverage(up[:1]) == 0.0  # one stray reading does not cover a bin
    assert bins.coverage(np.repeat(bins.centres(), 2, axis=0)) == 1.0
    assert bins.index(np.array([[0.0, 0.0, 0.0], [np.nan, 1.0, 0.0]])).tolist() == [-1, -1]


class SixPoses(Profile):
    """Rest on each face for 4 s (x up, x down, y up, ...), turning 1 s between: a six-position test."""

    FACES = [quat.from_axis_angle(axis, angle) for axis, angle in
             (([1, 0, 0], 0.0), ([1, 0, 0], np.pi), ([1, 0, 0], np.pi / 2), ([1, 0, 0], -np.pi / 2),
              ([0, 1, 0], np.pi / 2), ([0, 1, 0], -np.pi / 2))]

    def orientation(self, t):
        t = np.asarray(t, dtype=float)
        k = np.clip(np.floor(t / 5.0).astype(int), 0, 5)
        u = np.clip((t - 5.0 * k - 4.0) / 1.0, 0.0, 1.0)  # the last second of each period turns to the next face
        u = 0.5 - 0.5 * np.cos(np.pi * u)
        start = np.array(self.FACES)[k]
        end = np.array(self.FACES)[np.minimum(k + 1, 5)]
        return quat.slerp(start, end, u)


def test_accelerometer_six_positions():
    spec = dataclasses.replace(ImuSpec(), acc_offset_m_s2=(0.15, -0.08, 0.2), acc_scale=(1.01, 0.985, 1.02))
    batch, _ = SimulatedImu(SixPoses(), 200.0, spec, seed=4).generate(30.0)
    rest = rest_mask(batch.t, batch.gyr, batch.acc)
    acc = fit_accelerometer(batch.acc, rest, gravity=spec.gravity)
    np.testing.assert_allclose(acc.offset_m_s2, spec.acc_offset_m_s2, atol=3e-3)
    np.testing.assert_allclose(acc.scale, 1.0 / np.array(spec.acc_scale), atol=3e-4)
    assert acc.poses == 6 and acc.residual_rms_m_s2 < 1e-3


def test_accelerometer_needs_both_ways_on_every_axis():
    spec = ImuSpec()
    batch, _ = SimulatedImu(make_profile("static"), 200.0, spec, seed=0).generate(10.0)
    rest = rest_mask(batch.t, batch.gyr, batch.acc)
    assert rest.mean() > 0.8
    with pytest.raises(CalibrationError, match="1 distinct static poses"):
        fit_accelerometer(batch.acc, rest)


def test_rest_is_found_only_where_the_device_is_still():
    profile = make_profile("bursts", seed=3)
    batch, _ = SimulatedImu(profile, 200.0, ImuSpec(), seed=3).generate(40.0)
    rest = rest_mask(batch.t, batch.gyr, batch.acc)
    moving = profile.moving(batch.t)
    assert not np.any(rest & moving)
    assert rest.sum() > 0.7 * (~moving).sum()


def test_calibration_applied_per_sample_equals_the_batch():
    rng = np.random.default_rng(5)
    batch, _ = simulated("bursts", 5, (10.0, -20.0, 30.0), random_soft_iron(rng, 1.2), duration=40.0)
    cal = calibrate(batch).calibration
    cal = dataclasses.replace(cal, acc=dataclasses.replace(
        fit_accelerometer_free(), offset_m_s2=(0.1, 0.2, -0.3), scale=(1.01, 0.99, 1.0)))
    out = cal.apply_batch(batch)
    correct = cal.corrector()
    rows = [correct(s) for s in batch.slice(0, 500).samples()]
    np.testing.assert_allclose([r.gyr for r in rows], out.gyr[:500], rtol=0, atol=1e-12)
    np.testing.assert_allclose([r.acc for r in rows], out.acc[:500], rtol=0, atol=1e-12)
    np.testing.assert_allclose([r.mag for r in rows], out.mag[:500], rtol=0, atol=1e-12)
    assert cal.corrector()(Sample(0.0, Vec3(0, 0, 0))).acc is None  # a missing reading stays missing


def fit_accelerometer_free():
    from imutrack.orientation.calibration import AccCalibration

    return AccCalibration((0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


def test_collector_stays_bounded_and_keeps_the_span():
    collector = Collector(capacity=100)
    for k in range(1000):
        collector.add(Sample(k * 0.01, Vec3(k, 0, 0), None, Vec3(1, 2, 3) if k % 3 else None))
    batch = collector.batch()
    assert collector.received == 1000 and len(batch) <= 100
    assert batch.t[0] == 0.0 and batch.t[-1] > 9.0  # the whole session, at a lower density
    assert np.all(np.diff(batch.t) > 0) and batch.acc is None and batch.mag is not None


def test_empty_calibration_changes_nothing():
    batch = SampleBatch(np.arange(3.0), np.ones((3, 3)), None, np.ones((3, 3)))
    out = Calibration().apply_batch(batch)
    np.testing.assert_array_equal(out.gyr, batch.gyr)
    np.testing.assert_array_equal(out.mag, batch.mag)
