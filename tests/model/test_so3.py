"""model/so3.py: the CasADi helpers and their numpy twins agree, and the group laws hold."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dsam_companion.model import so3

RNG = np.random.default_rng(2024)


def _rand_quat(rng):
    q = rng.normal(size=4)
    return q / np.linalg.norm(q)


def _dm(x) -> np.ndarray:
    return np.asarray(ca.DM(x), dtype=float)


def _sx_function(build, *sizes):
    args = [ca.SX.sym(f"a{i}", n) for i, n in enumerate(sizes)]
    return ca.Function("f", args, [build(*args)])


def test_numeric_twins_match_the_casadi_helpers_symbolically_and_numerically():
    mul = _sx_function(so3.quat_mul, 4, 4)
    rot = _sx_function(so3.quat_to_rot, 4)
    sk = _sx_function(so3.skew, 3)
    exp = _sx_function(so3.quat_exp, 3)
    for _ in range(50):
        a, b = _rand_quat(RNG), _rand_quat(RNG)
        v = RNG.uniform(-3, 3, size=3)
        np.testing.assert_allclose(_dm(mul(a, b)).ravel(), so3.quat_mul_np(a, b), atol=1e-15)
        np.testing.assert_allclose(_dm(so3.quat_mul(a, b)).ravel(), so3.quat_mul_np(a, b), atol=1e-15)
        np.testing.assert_allclose(_dm(so3.quat_conj(a)).ravel(), so3.quat_conj_np(a), atol=0)
        np.testing.assert_allclose(_dm(rot(a)), so3.quat_to_rot_np(a), atol=1e-15)
        np.testing.assert_allclose(
            np.reshape(so3.quat_to_rot_terms(*a), (3, 3)), so3.quat_to_rot_np(a), atol=0
        )
        np.testing.assert_allclose(_dm(sk(v)), so3.skew_np(v), atol=0)
        np.testing.assert_allclose(_dm(exp(v)).ravel(), so3.quat_exp_np(v), atol=1e-15)
    for small in (np.zeros(3), np.array([1e-13, -2e-13, 5e-14]), np.array([1e-7, 0.0, -1e-7])):
        np.testing.assert_allclose(_dm(exp(small)).ravel(), so3.quat_exp_np(small), atol=1e-18)


def test_against_scipy():
    for _ in range(50):
        phi = RNG.uniform(-3, 3, size=3)
        ref = Rotation.from_rotvec(phi)
        q = so3.quat_exp_np(phi)
        np.testing.assert_allclose(so3.quat_to_rot_np(q), ref.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(so3.so3_exp_np(phi), ref.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(so3.quat_log_np(q), ref.as_rotvec(), atol=1e-10)
        np.testing.assert_allclose(so3.quat_log_np(-q), ref.as_rotvec(), atol=1e-10)


def test_product_is_associative_with_the_conjugate_as_inverse():
    for _ in range(50):
        a, b, c = (_rand_quat(RNG) for _ in range(3))
        m = so3.quat_mul_np
        np.testing.assert_allclose(m(m(a, b), c), m(a, m(b, c)), atol=1e-15)
        np.testing.assert_allclose(m(a, so3.quat_conj_np(a)), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
        np.testing.assert_allclose(m(so3.quat_conj_np(a), a), [1.0, 0.0, 0.0, 0.0], atol=1e-15)
        np.testing.assert_allclose(
            so3.quat_to_rot_np(m(a, b)), so3.quat_to_rot_np(a) @ so3.quat_to_rot_np(b), atol=1e-14
        )


def test_rotation_matrix_is_orthonormal_and_inverts_rot_to_quat():
    for _ in range(50):
        q = _rand_quat(RNG)
        R = so3.quat_to_rot_np(q)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-14)
        assert np.linalg.det(R) == pytest.approx(1.0, abs=1e-14)
        np.testing.assert_allclose(so3.rot_to_quat_np(R), q * np.sign(q[0]), atol=1e-13)


@pytest.mark.parametrize("scale", [3.0, 1e-3, 1e-8, 1e-13])
def test_exp_log_round_trip(scale):
    for _ in range(20):
        phi = RNG.uniform(-1, 1, size=3) * scale / np.sqrt(3.0)
        q = so3.quat_exp_np(phi)
        assert np.linalg.norm(q) == pytest.approx(1.0, abs=1e-15)
        np.testing.assert_allclose(so3.quat_log_np(q), phi, rtol=1e-12, atol=1e-300)
        np.testing.assert_allclose(so3.quat_exp_np(so3.quat_log_np(q)), q, atol=1e-15)


def test_skew_and_right_jacobian():
    for phi in (RNG.normal(size=3), 1e-5 * RNG.normal(size=3)):
        v = RNG.normal(size=3)
        np.testing.assert_allclose(so3.skew_np(phi) @ v, np.cross(phi, v), atol=1e-14)
        Jr = so3.right_jacobian_np(phi)
        h = 1e-6
        J = np.empty((3, 3))
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            dq = so3.quat_mul_np(so3.quat_conj_np(so3.quat_exp_np(phi)), so3.quat_exp_np(phi + d))
            J[:, k] = so3.quat_log_np(dq) / h
        np.testing.assert_allclose(Jr, J, atol=1e-5)
