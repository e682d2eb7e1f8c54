"""Interpolating sensor streams onto the gyro timeline, checked against np.interp and scipy's Slerp."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from imutrack.drivers.logs.merge import (
    interpolate_linear,
    interpolate_slerp,
    median_period,
)

Rotation = pytest.importorskip("scipy.spatial.transform").Rotation
Slerp = pytest.importorskip("scipy.spatial.transform").Slerp


@settings(max_examples=150, deadline=None)
@given(
    n=st.integers(2, 40),
    m=st.integers(1, 60),
    seed=st.integers(0, 2**32 - 1),
)
def test_linear_matches_np_interp_inside_and_nan_outside(n, m, seed):
    rng = np.random.default_rng(seed)
    t_in = np.cumsum(rng.uniform(0.5, 1.5, n))  # gaps are tested below; here max_gap is unlimited
    values = rng.normal(size=(n, 3))
    t_out = rng.uniform(t_in[0] - 2, t_in[-1] + 2, m)
    got = interpolate_linear(t_out, t_in, values, max_gap=np.inf)
    inside = (t_out >= t_in[0]) & (t_out <= t_in[-1])
    for k in range(3):
        np.testing.assert_allclose(got[inside, k], np.interp(t_out[inside], t_in, values[:, k]), rtol=1e-12, atol=1e-12)
    assert np.isnan(got[~inside]).all()


def test_gap_longer_than_two_periods_gives_nan_and_exact_hits_survive():
    t_in = np.array([0.0, 1.0, 2.0, 3.0, 10.0, 11.0])  # median period 1: max gap 2
    v = np.arange(6.0)[:, None] * [1.0, -1.0, 2.0]
    t_out = np.array([0.5, 2.5, 3.0, 5.0, 9.99, 10.0, 10.5, 11.0, 11.5, -0.1])
    got = interpolate_linear(t_out, t_in, v)
    np.testing.assert_array_equal(got[:3, 0], [0.5, 2.5, 3.0])
    assert np.isnan(got[3:5]).all()  # inside the 7 s dropout
    np.testing.assert_array_equal(got[5:8, 0], [4.0, 4.5, 5.0])
    assert np.isnan(got[8:]).all()  # after the end, before the start
    assert median_period(t_in) == 1.0


def test_repeated_source_times_do_not_divide_by_zero():
    t_in = np.array([0.0, 1.0, 1.0, 2.0])
    v = np.array([[0.0], [1.0], [5.0], [7.0]])
    got = interpolate_linear(np.array([0.5, 1.0, 1.5]), t_in, v)
    assert np.isfinite(got).all()
    np.testing.assert_array_equal(got[:, 0], [0.5, 5.0, 6.0])  # the later of two equal times wins


def test_empty_and_single_sample_streams():
    assert np.isnan(interpolate_linear(np.array([0.0, 1.0]), np.zeros(0), np.zeros((0, 3)))).all()
    got = interpolate_linear(np.array([0.0, 1.0]), np.array([1.0]), np.array([[2.0, 3.0, 4.0]]))
    assert np.isnan(got[0]).all() and got[1].tolist() == [2.0, 3.0, 4.0]


@settings(max_examples=100, deadline=None)
@given(n=st.integers(2, 20), seed=st.integers(0, 2**32 - 1))
def test_slerp_matches_scipy(n, seed):
    rng = np.random.default_rng(seed)
    t_in = np.cumsum(rng.uniform(0.5, 1.5, n))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t_out = rng.uniform(t_in[0], t_in[-1], 30)
    got = interpolate_slerp(t_out, t_in, q, max_gap=np.inf)
    oracle = Slerp(t_in, Rotation.from_quat(q[:, [1, 2, 3, 0]]))(t_out)  # scipy is scalar-last
    angle = (Rotation.from_quat(got[:, [1, 2, 3, 0]]) * oracle.inv()).magnitude()
    assert angle.max() < 1e-9
    np.testing.assert_allclose(np.linalg.norm(got, axis=1), 1.0, atol=1e-12)


def test_slerp_next_to_unknown_reference_is_nan():
    t_in = np.array([0.0, 1.0, 2.0])
    q = np.array([[1.0, 0, 0, 0], [np.nan] * 4, [1.0, 0, 0, 0]])
    got = interpolate_slerp(np.array([0.0, 0.5, 1.5, 2.0]), t_in, q)
    assert got[0].tolist() == [1.0, 0, 0, 0] and got[3].tolist() == [1.0, 0, 0, 0]
    assert np.isnan(got[1:3]).all()
