"""estimation/ekf_math.py: filterpy's measurement update against the specialised Joseph formula,
and the unrolled hot-path code against the shared rotation helpers of model/so3.py."""

from __future__ import annotations

import numpy as np
from filterpy.kalman import KalmanFilter

from dsam_companion.estimation.ekf_math import (
    MEAS_IDX,
    MEASUREMENT_JACOBIAN,
    boxplus,
    boxplus_into,
    innovation_gain,
    measurement_residual,
    propagate,
)
from dsam_companion.model import so3

RNG = np.random.default_rng(777)


def _rand_state(rng):
    x = np.zeros(16)
    x[0:3] = rng.normal(size=3)
    x[3:6] = rng.normal(size=3)
    x[6:10] = so3.quat_exp_np(rng.uniform(-3, 3, size=3))
    x[10:13] = 0.02 * rng.normal(size=3)
    x[13:16] = 0.2 * rng.normal(size=3)
    return x


def _joseph_selected(P, K, R):
    """The explicit Joseph form for an H that selects MEAS_IDX: with S = H P H^T + R,
    (I - K H) P (I - K H)^T + K R K^T = P - [K, P H^T - K S] [H P; K^T]."""
    PHT = P[:, MEAS_IDX]
    S = PHT[MEAS_IDX] + R
    M1 = np.hstack([K, PHT - K @ S])
    M2 = np.vstack([P[MEAS_IDX], K.T])
    return P - M1 @ M2


def test_filterpy_update_gives_the_posterior_of_the_explicit_formula():
    """On random priors, noises and innovations: kf.update (zero prior mean, the innovation as the
    measurement) and the Cholesky gain of innovation_gain with the explicit Joseph formula agree
    to 1e-12."""
    for _ in range(50):
        A = RNG.normal(size=(15, 15))
        P = A @ A.T / 15.0 + 0.1 * np.eye(15)
        R = np.diag(RNG.uniform(0.05, 1.0, size=6))
        x = _rand_state(RNG)
        p_m = x[0:3] + 0.3 * RNG.normal(size=3)
        q_m = so3.quat_mul_np(x[6:10], so3.quat_exp_np(0.3 * RNG.normal(size=3)))
        Bt, S = np.zeros((16, 6)), np.zeros((6, 6))
        K, U, d2 = innovation_gain(x, P, p_m, q_m, R, Bt, S)
        r = measurement_residual(x, p_m, q_m)
        np.testing.assert_array_equal(Bt[15], r)
        P_explicit = _joseph_selected(P, K, R)
        kf = KalmanFilter(dim_x=15, dim_z=6)
        kf.P = P.copy()
        kf.H = MEASUREMENT_JACOBIAN.copy()
        kf.R = R.copy()
        kf.update(r)
        scale = np.abs(P).max()
        np.testing.assert_allclose(kf.P, P_explicit, rtol=0, atol=1e-12 * scale)
        np.testing.assert_allclose(kf.x[:, 0], K @ r, rtol=0, atol=1e-12 * np.abs(K @ r).max())
        np.testing.assert_allclose(U.T @ U, P[np.ix_(MEAS_IDX, MEAS_IDX)] + R, atol=1e-12 * scale)
        assert abs(d2 - float(kf.y[:, 0] @ kf.SI @ kf.y[:, 0])) <= 1e-12 * d2


def test_unrolled_boxplus_equals_the_shared_helpers():
    for _ in range(50):
        x = _rand_state(RNG)
        dx = RNG.normal(size=15) * np.r_[np.ones(6), 0.5 * np.ones(3), np.ones(6)]
        y = x.copy()
        boxplus_into(y, dx)
        np.testing.assert_allclose(y, boxplus(x, dx), rtol=0, atol=1e-15)
        dx[6:9] *= 1e-7  # the series branch
        y = x.copy()
        boxplus_into(y, dx)
        np.testing.assert_allclose(y, boxplus(x, dx), rtol=0, atol=1e-15)


def test_unrolled_residual_equals_the_shared_helpers():
    for _ in range(50):
        x = _rand_state(RNG)
        p_m = RNG.normal(size=3)
        q_m = so3.quat_exp_np(RNG.uniform(-3, 3, size=3))
        expected = np.r_[p_m - x[0:3], so3.quat_log_np(so3.quat_mul_np(so3.quat_conj_np(x[6:10]), q_m))]
        np.testing.assert_allclose(measurement_residual(x, p_m, q_m), expected, rtol=0, atol=1e-14)


def test_unrolled_propagation_equals_the_shared_helpers():
    """The attitude of step_terms is q0 ⊗ Exp(w dt), and its world accelerations use R(q)."""
    g = 9.81
    for _ in range(50):
        x = _rand_state(RNG)
        u0, u1 = RNG.normal(size=6) * 3.0, RNG.normal(size=6) * 3.0
        dt = RNG.uniform(1e-4, 5e-3)
        out = propagate(x, u0, u1, dt, g)
        w = 0.5 * (u0[0:3] + u1[0:3]) - x[10:13]
        q1 = so3.quat_mul_np(x[6:10], so3.quat_exp_np(w * dt))
        np.testing.assert_allclose(out[6:10], q1 / np.linalg.norm(q1), rtol=0, atol=1e-15)
        gw = np.array([0.0, 0.0, -g])
        a0 = so3.quat_to_rot_np(x[6:10]) @ (u0[3:6] - x[13:16]) + gw
        a1 = so3.quat_to_rot_np(out[6:10]) @ (u1[3:6] - x[13:16]) + gw
        np.testing.assert_allclose(out[3:6], x[3:6] + 0.5 * dt * (a0 + a1), rtol=0, atol=1e-14)
        p1 = x[0:3] + x[3:6] * dt + dt * dt * (a0 / 3.0 + a1 / 6.0)
        np.testing.assert_allclose(out[0:3], p1, rtol=0, atol=1e-14)
