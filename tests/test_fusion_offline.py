"""Offline (acausal) fusion: forward-backward passes, on exact synthetic data."""

from __future__ import annotations

import numpy as np

from imutrack.orientation import integrate_gyro
from imutrack.orientation import quaternion as quat
from imutrack.orientation.fusion import fuse
from imutrack.orientation.fusion.offline import _reverse, combine, smoothed_bias
from imutrack.orientation.metrics import error_angles
from imutrack.orientation.sample import SampleBatch
from support.fusion import M_EARTH, deg, simulate, wobble


def rms_deg(x):
    return float(np.degrees(np.sqrt(np.mean(x ** 2))))


def test_reversed_gyro_integrates_back_to_the_start():
    t = np.arange(0, 5, 0.01)
    q = wobble(t, yaw_rate=2.0, amp=1.0)  # fast: a one-row shift would show
    b = simulate(q, t)
    t_r, g_r, _, _ = _reverse(t, b.gyr, b.acc, b.mag)
    assert np.all(np.diff(t_r) > 0)
    back = integrate_gyro(g_r[1:], np.diff(t_r), q[-1])[::-1]  # orientations at rows 0..N-2
    assert deg(np.max(quat.angle_between(back, q[:-1]))) < 1e-6


def test_smoothed_bias_is_the_inverse_variance_mean():
    b, s = smoothed_bias(np.array([[1.0, 0, 0]]), np.array([[1.0, 1, 1]]),
                         np.array([[3.0, 0, 0]]), np.array([[2.0, 1, 1]]))
    np.testing.assert_allclose(b, [[(1 / 1 + 3 / 4) / (1 + 1 / 4), 0, 0]])
    np.testing.assert_allclose(s, [[(1 + 1 / 4) ** -0.5, 0.5 ** 0.5, 0.5 ** 0.5]])


def test_combine_takes_mean_inclination_and_weighted_heading():
    q_f = quat.identity(2)
    q_b = np.stack((quat.from_axis_angle([1, 0, 0], 0.2), quat.from_axis_angle([0, 0, 1], 0.4)))
    q = combine(q_f, q_b, np.array([0.9, 0.25]))
    np.testing.assert_allclose(q[0], quat.from_axis_angle([1, 0, 0], 0.1), atol=1e-12)
    np.testing.assert_allclose(q[1], quat.from_axis_angle([0, 0, 1], 0.1), atol=1e-12)


def test_offline_is_exact_on_exact_data():
    t = np.arange(0, 30, 0.01)
    q = wobble(t)
    r = fuse(simulate(q, t), mode="marg", offline=True)
    assert deg(np.max(error_angles(r.q, q).total)) < 1e-4


def noisy(t, q, bias, m_e=None, seed=3):
    rng = np.random.default_rng(seed)
    lin = np.stack((2.0 * np.sin(7.0 * t), 1.5 * np.sin(11.0 * t + 1), 0 * t), axis=-1)  # ~1 Hz, cm
    b = simulate(q, t, bias=bias, lin_acc=lin, mag_earth=m_e)
    return SampleBatch(t, b.gyr + 0.005 * rng.standard_normal(b.gyr.shape),
                       b.acc + 0.2 * rng.standard_normal(b.acc.shape),
                       b.mag + 1.0 * rng.standard_normal(b.mag.shape))


def test_offline_beats_online_and_knows_the_bias_from_the_start():
    t = np.arange(0, 120, 0.01)
    q = wobble(t, yaw_rate=0.3, amp=0.5)
    bias = np.array([0.006, -0.008, 0.004])
    batch = noisy(t, q, bias)
    on = fuse(batch, mode="marg")
    off = fuse(batch, mode="marg", offline=True)
    e_on = error_angles(on.q, q)
    e_off = error_angles(off.q, q)
    assert rms_deg(e_off.total) < 0.8 * rms_deg(e_on.total)
    assert rms_deg(e_off.inclination) < rms_deg(e_on.inclination)
    # the online bias starts at zero; the smoothed one is right from the first samples
    assert np.max(np.abs(off.bias[:500] - bias)) < np.radians(0.1)
    assert np.max(np.abs(on.bias[:500] - bias)) > np.radians(0.2)
    assert np.all(off.bias_sigma <= on.bias_sigma + 1e-15)


def test_offline_bridges_a_magnetic_disturbance():
    t = np.arange(0, 150, 0.01)
    q = wobble(t, yaw_rate=0.3, amp=0.5)
    m_e = np.tile(M_EARTH, (len(t), 1))
    inside = (t >= 60) & (t < 90)
    m_e[inside] += [30.0, 0.0, 0.0]
    batch = noisy(t, q, [0.003, 0.002, -0.004], m_e)
    on = fuse(batch, mode="marg")
    off = fuse(batch, mode="marg", offline=True)
    h_on = error_angles(on.q, q).heading[inside]
    h_off = error_angles(off.q, q).heading[inside]
    assert rms_deg(h_off) < rms_deg(h_on)
    assert deg(np.max(h_off)) < 0.6 * deg(np.max(h_on))
    h_all_on = error_angles(on.q, q).heading
    h_all_off = error_angles(off.q, q).heading
    assert rms_deg(h_all_off) < 0.6 * rms_deg(h_all_on)


def test_offline_imu_mode_keeps_the_relative_heading_of_the_forward_pass():
    t = np.arange(0, 60, 0.01)
    q = wobble(t)
    batch = simulate(q, t)
    r = fuse(SampleBatch(t, batch.gyr, batch.acc), offline=True)
    assert r.mode == "imu"
    assert deg(np.max(error_angles(r.q, q).inclination)) < 1e-4
    assert deg(np.max(error_angles(r.q, q).heading)) < 1e-4  # exact gyro: start heading kept


def test_offline_knows_the_true_field_when_the_log_starts_disturbed():
    t = np.arange(0, 80, 0.01)
    q = wobble(t, yaw_rate=0.6, amp=0.5)
    m_e = np.tile(M_EARTH, (len(t), 1))
    m_e[t < 20] += [20.0, 0.0, 15.0]
    r = fuse(simulate(q, t, mag_earth=m_e), mode="marg", offline=True)
    assert deg(np.max(error_angles(r.q, q).heading)) < 0.2
