"""Quaternion algebra against closed forms, the power series, complex numbers and scipy."""

import cmath
import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from scipy.spatial.transform import Rotation, Slerp

from imutrack.orientation import quaternion as quat

ONE = np.array([1.0, 0, 0, 0])
I = np.array([0.0, 1, 0, 0])  # noqa: E741 - the unit quaternions are i, j, k
J = np.array([0.0, 0, 1, 0])
K = np.array([0.0, 0, 0, 1])

finite = st.floats(-10.0, 10.0, allow_nan=False, allow_infinity=False)
vec3 = arrays(np.float64, 3, elements=finite)
quat4 = arrays(np.float64, 4, elements=st.floats(-1.0, 1.0)).filter(lambda q: np.linalg.norm(q) > 1e-3).map(
    lambda q: q / np.linalg.norm(q)
)


def random_unit(n, seed=0):
    q = np.random.default_rng(seed).normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def scipy_rotation(q):
    """scipy stores quaternions scalar last (x, y, z, w)."""
    return Rotation.from_quat(np.asarray(q)[..., [1, 2, 3, 0]])


def from_scipy(r):
    return r.as_quat()[..., [3, 0, 1, 2]]


def same_rotation(p, q, atol=1e-12):
    """p and q are the same rotation (q and -q are)."""
    d = np.abs(np.sum(np.asarray(p) * np.asarray(q), axis=-1))
    return np.allclose(d, 1.0, atol=atol)


class TestHamiltonRules:
    def test_squares_and_triple_product_are_minus_one(self):
        for u in (I, J, K):
            assert np.array_equal(quat.multiply(u, u), -ONE)
        assert np.array_equal(quat.multiply(quat.multiply(I, J), K), -ONE)

    def test_ij_is_k_and_anticommutes(self):
        assert np.array_equal(quat.multiply(I, J), K)
        assert np.array_equal(quat.multiply(J, I), -K)
        assert np.array_equal(quat.multiply(J, K), I)
        assert np.array_equal(quat.multiply(K, I), J)

    @given(vec3)
    def test_pure_unit_quaternion_squares_to_minus_one(self, v):
        if np.linalg.norm(v) < 1e-6:
            return
        n = np.concatenate(([0.0], v / np.linalg.norm(v)))
        assert np.allclose(quat.multiply(n, n), -ONE, atol=1e-15)

    def test_product_matches_scipy_composition(self):
        p, q = random_unit(500, 1), random_unit(500, 2)
        expected = from_scipy(scipy_rotation(p) * scipy_rotation(q))
        assert same_rotation(quat.multiply(p, q), expected)

    @given(quat4, quat4)
    def test_norm_is_multiplicative_and_conjugate_reverses(self, p, q):
        pq = quat.multiply(p, q)
        assert math.isclose(quat.norm(pq), 1.0, abs_tol=1e-14)
        assert np.allclose(quat.conjugate(pq), quat.multiply(quat.conjugate(q), quat.conjugate(p)), atol=1e-15)

    def test_inverse_of_non_unit(self):
        q = np.array([2.0, -1.0, 0.5, 3.0])
        assert np.allclose(quat.multiply(q, quat.inverse(q)), ONE, atol=1e-15)
        assert np.allclose(quat.multiply(quat.inverse(q), q), ONE, atol=1e-15)

    def test_normalize_rejects_zero_and_nan(self):
        with pytest.raises(ValueError):
            quat.normalize([0.0, 0, 0, 0])
        with pytest.raises(ValueError):
            quat.normalize([np.nan, 0, 0, 1])


class TestExpLog:
    @pytest.mark.parametrize("v", [[0.3, -0.2, 0.5], [1.0, 0.0, 0.0], [0.0, 2.0, -1.0], [1e-9, 0, 0]])
    def test_exp_equals_power_series(self, v):
        """exp(v) = sum v^n / n! with Hamilton powers of the pure quaternion (0, v)."""
        pure = np.concatenate(([0.0], v))
        term, total = ONE.copy(), ONE.copy()
        for n in range(1, 40):
            term = quat.multiply(term, pure) / n
            total = total + term
        assert np.allclose(quat.exp(v), total, atol=1e-15, rtol=0)

    @given(vec3)
    def test_exp_is_euler_formula(self, v):
        theta = np.linalg.norm(v)
        if theta == 0:
            return
        n = v / theta
        expected = np.concatenate(([math.cos(theta)], n * math.sin(theta)))
        assert np.allclose(quat.exp(v), expected, atol=1e-15)

    def test_complex_plane_is_the_2d_case(self):
        """e^{i theta} rotates the complex plane by theta; quaternions restricted to (w, x) are C."""
        z = 3.0 - 2.0j
        for theta in (0.1, 1.0, math.pi / 2, 3.0):
            rotated = cmath.exp(1j * theta) * z
            assert math.isclose(abs(rotated), abs(z))
            assert math.isclose(cmath.phase(rotated / z), theta, abs_tol=1e-15)
            q = quat.exp([theta, 0.0, 0.0])  # cos(theta) + i sin(theta)
            assert np.allclose(q, [math.cos(theta), math.sin(theta), 0, 0], atol=1e-16)
            zq = np.array([z.real, z.imag, 0.0, 0.0])
            prod = quat.multiply(q, zq)
            assert np.allclose(prod[:2], [rotated.real, rotated.imag], atol=1e-14)

    def test_exp_at_and_near_zero(self):
        assert np.array_equal(quat.exp([0.0, 0.0, 0.0]), ONE)
        tiny = np.array([1e-300, -2e-300, 0.0])
        q = quat.exp(tiny)
        assert np.all(np.isfinite(q)) and np.array_equal(q[1:], tiny)
        assert np.allclose(quat.log(q), tiny, rtol=1e-15, atol=0)

    @given(vec3.filter(lambda v: np.linalg.norm(v) < math.pi - 1e-6))
    def test_log_inverts_exp(self, v):
        assert np.allclose(quat.log(quat.exp(v)), v, atol=1e-12)

    def test_log_of_minus_one(self):
        assert np.allclose(quat.exp(quat.log(-ONE)), -ONE, atol=1e-15)

    def test_rotvec_matches_scipy(self):
        q = random_unit(500, 3)
        r = quat.to_rotvec(q)
        assert np.allclose(r, scipy_rotation(q).as_rotvec(), atol=1e-12)
        assert same_rotation(quat.from_rotvec(r), q)
        assert np.all(np.linalg.norm(r, axis=1) <= math.pi + 1e-15)

    def test_axis_angle(self):
        q = quat.from_axis_angle([0.0, 0.0, 2.0], math.pi / 2)
        assert np.allclose(q, [math.cos(math.pi / 4), 0, 0, math.sin(math.pi / 4)])
        axis, angle = quat.to_axis_angle(q)
        assert np.allclose(axis, [0, 0, 1]) and math.isclose(angle, math.pi / 2)
        axis, angle = quat.to_axis_angle(ONE)
        assert angle == 0.0 and np.allclose(axis, [1, 0, 0])
        with pytest.raises(ValueError):
            quat.from_axis_angle([0.0, 0, 0], 1.0)


class TestRotation:
    def test_sandwich_turns_x_into_y_about_z(self):
        q = quat.from_axis_angle([0, 0, 1], math.pi / 2)
        assert np.allclose(quat.rotate(q, [1.0, 0, 0]), [0, 1, 0], atol=1e-15)

    def test_rotate_equals_explicit_sandwich_and_scipy(self):
        q = random_unit(300, 4)
        v = np.random.default_rng(5).normal(size=(300, 3))
        pure = np.concatenate((np.zeros((300, 1)), v), axis=1)
        sandwich = quat.multiply(quat.multiply(q, pure), quat.conjugate(q))
        assert np.allclose(sandwich[:, 0], 0, atol=1e-15)
        assert np.allclose(quat.rotate(q, v), sandwich[:, 1:], atol=1e-14)
        assert np.allclose(quat.rotate(q, v), scipy_rotation(q).apply(v), atol=1e-14)

    @given(quat4, quat4, vec3)
    def test_composition_rotates_right_factor_first(self, p, q, v):
        assert np.allclose(quat.rotate(quat.multiply(p, q), v), quat.rotate(p, quat.rotate(q, v)), atol=1e-12)
        assert math.isclose(np.linalg.norm(quat.rotate(p, v)), np.linalg.norm(v), rel_tol=1e-13, abs_tol=1e-13)

    def test_matrix_against_scipy_and_round_trip(self):
        q = random_unit(1000, 6)
        m = quat.to_matrix(q)
        assert np.allclose(m, scipy_rotation(q).as_matrix(), atol=1e-15)
        v = np.random.default_rng(7).normal(size=(1000, 3))
        assert np.allclose(np.einsum("nij,nj->ni", m, v), quat.rotate(q, v), atol=1e-14)
        back = quat.from_matrix(m)
        assert np.all(back[:, 0] >= 0) and same_rotation(back, q)

    @pytest.mark.parametrize("angle", [math.pi, math.pi - 1e-9])
    def test_from_matrix_near_half_turn(self, angle):
        for axis in ([1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [1.0, 1.0, 0.0]):
            q = quat.from_axis_angle(axis, angle)
            assert same_rotation(quat.from_matrix(quat.to_matrix(q)), q)


class TestEuler:
    def test_against_scipy_intrinsic_zyx(self):
        q = random_unit(2000, 8)
        assert np.allclose(quat.to_euler_zyx(q), scipy_rotation(q).as_euler("ZYX"), atol=1e-12)
        ypr = scipy_rotation(q).as_euler("ZYX")
        assert same_rotation(quat.from_euler_zyx(ypr), q)

    def test_named_axes(self):
        yaw, pitch, roll = 0.3, -0.4, 1.1
        q = quat.multiply(
            quat.multiply(quat.from_axis_angle([0, 0, 1], yaw), quat.from_axis_angle([0, 1, 0], pitch)),
            quat.from_axis_angle([1, 0, 0], roll),
        )
        assert np.allclose(quat.from_euler_zyx([yaw, pitch, roll]), q, atol=1e-15)
        assert np.allclose(quat.to_euler_zyx(q), [yaw, pitch, roll], atol=1e-14)

    @pytest.mark.parametrize("pitch", [math.pi / 2, -math.pi / 2])
    def test_gimbal_lock_reconstructs_rotation(self, pitch):
        q = quat.from_euler_zyx([0.7, pitch, -0.2])
        ypr = quat.to_euler_zyx(q)
        assert math.isclose(ypr[1], pitch, abs_tol=1e-7) and ypr[2] == 0.0
        assert same_rotation(quat.from_euler_zyx(ypr), q, atol=1e-12)


class TestInterpolationAndSequences:
    def test_slerp_against_scipy(self):
        p, q = random_unit(2, 9)
        ts = np.linspace(0, 1, 11)
        ours = quat.slerp(p, q, ts)
        theirs = from_scipy(Slerp([0, 1], scipy_rotation(np.stack([p, q])))(ts))
        assert same_rotation(ours, theirs)
        assert np.allclose(ours[0], p) and same_rotation(ours[-1], q)

    def test_slerp_takes_the_short_way(self):
        p = ONE
        q = -quat.from_axis_angle([0, 0, 1], 0.2)  # the same rotation as +0.2 rad
        mid = quat.slerp(p, q, 0.5)
        assert math.isclose(quat.angle_between(p, mid), 0.1, rel_tol=1e-12)

    def test_angle_between(self):
        p = random_unit(100, 10)
        d = quat.from_rotvec(np.random.default_rng(11).normal(size=(100, 3)) * 0.5)
        q = quat.multiply(p, d)
        assert np.allclose(quat.angle_between(p, q), np.linalg.norm(quat.to_rotvec(d), axis=1), atol=1e-12)
        assert np.allclose(quat.angle_between(p, -q), quat.angle_between(p, q))
        assert quat.angle_between(p[0], p[0]) < 1e-15

    def test_continuous_removes_sign_flips(self):
        q = quat.from_rotvec(np.linspace(0, 1, 50)[:, None] * [0.0, 0.0, 3.0])
        flipped = q * np.where(np.random.default_rng(12).random(50) < 0.5, -1.0, 1.0)[:, None]
        fixed = quat.continuous(flipped)
        assert np.all(np.sum(fixed[1:] * fixed[:-1], axis=1) > 0)
        assert same_rotation(fixed, q)
        assert np.array_equal(fixed[0], flipped[0])

    def test_canonical(self):
        q = random_unit(100, 13)
        c = quat.canonical(q)
        assert np.all(c[:, 0] >= 0) and same_rotation(c, q)

    def test_identity_shape(self):
        assert quat.identity(3).shape == (3, 4) and np.array_equal(quat.identity()[..., 0], 1.0)
