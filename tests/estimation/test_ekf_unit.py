"""Unit tests of the EKF: SO(3) helpers, the discrete model and its Jacobians against finite
differences, process noise against Monte Carlo, and the buffer / input-handling logic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter
from scipy.spatial.transform import Rotation

from dsam_companion.config.core import ParameterError, vary
from dsam_companion.config.estimation import load_estimation
from dsam_companion.estimation.ekf import (
    MEASUREMENT_JACOBIAN,
    ErrorStateEkf,
    MocapUpdate,
    boxminus,
    boxplus,
    measurement_residual,
    propagate,
    transition_matrix,
)
from dsam_companion.model.so3 import quat_conj_np as quat_conj
from dsam_companion.model.so3 import quat_exp_np as quat_exp
from dsam_companion.model.so3 import quat_log_np as quat_log
from dsam_companion.model.so3 import quat_mul_np as quat_mul
from dsam_companion.model.so3 import quat_to_rot_np as quat_to_rotmat
from dsam_companion.model.so3 import right_jacobian_np as right_jacobian
from dsam_companion.model.so3 import skew_np as skew
from dsam_companion.model.so3 import so3_exp_np as so3_exp

from .test_ekf_trajectory import GRAVITY, rotmat, truth

PARAMS = vary(load_estimation("default"), **{"imu.delay_s": 0.0})  # samples stamped when measured
RNG = np.random.default_rng(12345)


def _rand_state(rng: np.random.Generator) -> np.ndarray:
    x = np.zeros(16)
    x[0:3] = rng.normal(size=3)
    x[3:6] = rng.normal(size=3)
    x[6:10] = quat_exp(rng.uniform(-3, 3, size=3))
    x[10:13] = 0.02 * rng.normal(size=3)
    x[13:16] = 0.2 * rng.normal(size=3)
    return x


def _rand_imu(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    u0 = np.r_[rng.normal(size=3) * 2.0, rng.normal(size=3) * 3.0 + [0.0, 0.0, GRAVITY]]
    return u0, u0 + 0.2 * rng.normal(size=6)


# ------------------------------------------------------------------------------------------
# SO(3) helpers, against scipy's Rotation (independent implementation, x y z w order)
# ------------------------------------------------------------------------------------------
def test_quaternion_helpers_match_scipy():
    for _ in range(50):
        phi = RNG.uniform(-3, 3, size=3)
        q = quat_exp(phi)
        ref = Rotation.from_rotvec(phi)
        np.testing.assert_allclose(quat_to_rotmat(q), ref.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(so3_exp(phi), ref.as_matrix(), atol=1e-12)
        np.testing.assert_allclose(quat_log(q), ref.as_rotvec(), atol=1e-10)
        np.testing.assert_allclose(quat_log(-q), ref.as_rotvec(), atol=1e-10)  # sign-insensitive
        q2 = quat_exp(RNG.uniform(-3, 3, size=3))
        np.testing.assert_allclose(
            quat_to_rotmat(quat_mul(q, q2)), quat_to_rotmat(q) @ quat_to_rotmat(q2), atol=1e-12
        )
        np.testing.assert_allclose(quat_to_rotmat(quat_conj(q)), quat_to_rotmat(q).T, atol=1e-12)
        v = RNG.normal(size=3)
        np.testing.assert_allclose(skew(phi) @ v, np.cross(phi, v), atol=1e-14)
    np.testing.assert_allclose(quat_exp(np.array([1e-9, 0, 0])), [1.0, 5e-10, 0.0, 0.0], atol=1e-18)


def test_right_jacobian_against_finite_differences():
    for phi in (RNG.normal(size=3), 1e-5 * RNG.normal(size=3)):
        Jr = right_jacobian(phi)
        h = 1e-7
        J = np.empty((3, 3))
        for k in range(3):
            d = np.zeros(3)
            d[k] = h
            # Exp(phi + d) = Exp(phi) Exp(Jr d)  =>  Jr d = Log(Exp(phi)^-1 Exp(phi + d))
            J[:, k] = quat_log(quat_mul(quat_conj(quat_exp(phi)), quat_exp(phi + d))) / h
        np.testing.assert_allclose(Jr, J, atol=1e-6)


def test_boxplus_boxminus_are_inverse():
    for _ in range(20):
        x = _rand_state(RNG)
        dx = 0.3 * RNG.normal(size=15)
        np.testing.assert_allclose(boxminus(boxplus(x, dx), x), dx, atol=1e-12)


# ------------------------------------------------------------------------------------------
# The discrete model
# ------------------------------------------------------------------------------------------
def _fd_jacobian(x, u0, u1, dt, h=1e-6):
    x1 = propagate(x, u0, u1, dt, GRAVITY)
    J = np.empty((15, 15))
    for k in range(15):
        d = np.zeros(15)
        d[k] = h
        J[:, k] = (
            boxminus(propagate(boxplus(x, d), u0, u1, dt, GRAVITY), x1)
            - boxminus(propagate(boxplus(x, -d), u0, u1, dt, GRAVITY), x1)
        ) / (2 * h)
    return J


@pytest.mark.parametrize("dt", [1e-3, 2e-3, 1e-2])
def test_transition_matrix_against_finite_differences(dt):
    """Phi is the Jacobian of the discrete map, except that J_r(omega dt) is taken to first
    order: the only mismatch allowed is its dropped term, |omega dt|^2 dt / 6, in the gyro-bias
    columns (and that carried into velocity and position); everything else to FD precision."""
    rng = np.random.default_rng(int(dt * 1e6))
    for _ in range(10):
        x = _rand_state(rng)
        u0, u1 = _rand_imu(rng)
        J = _fd_jacobian(x, u0, u1, dt)
        Phi = transition_matrix(x, u0, u1, dt, GRAVITY)
        w = np.linalg.norm(0.5 * (u0[:3] + u1[:3]) - x[10:13])
        f = max(np.linalg.norm(u0[3:] - x[13:]), np.linalg.norm(u1[3:] - x[13:]))
        E = np.abs(J - Phi)
        assert E[:, 9:12].max() < 0.2 * (w * dt) ** 2 * dt * (1.0 + f * dt) + 1e-8
        E[:, 9:12] = 0.0
        assert E.max() < 1e-7
        # The blocks are far from trivial: a wrong sign or a missing block would show.
        assert np.abs(Phi[3:6, 6:9]).max() > 2.0 * dt and np.abs(Phi[3:6, 12:15]).max() > 0.5 * dt


def test_measurement_jacobian_against_finite_differences():
    """r(x ⊞ dx) = r(x) - H dx to first order (residual = measurement - prediction). H is the
    exact Jacobian where the residual vanishes; at a residual r the attitude block is off by
    O(|r|) (J_r^-1(r) ~ I + [r]x / 2), which the update's small residuals make negligible."""

    def fd(x, p_m, q_m, h=1e-6):
        J = np.empty((6, 15))
        for k in range(15):
            d = np.zeros(15)
            d[k] = h
            J[:, k] = measurement_residual(boxplus(x, d), p_m, q_m) - measurement_residual(
                boxplus(x, -d), p_m, q_m
            )
        return J / (2 * h)

    for _ in range(10):
        x = _rand_state(RNG)
        np.testing.assert_allclose(-fd(x, x[0:3].copy(), x[6:10].copy()), MEASUREMENT_JACOBIAN, atol=1e-8)
        rth = 1e-3 * RNG.normal(size=3)
        p_m = x[0:3] + 1e-3 * RNG.normal(size=3)
        q_m = quat_mul(x[6:10], quat_exp(rth))
        r0 = measurement_residual(x, p_m, q_m)
        np.testing.assert_allclose(r0, np.r_[p_m - x[0:3], rth], atol=1e-12)
        np.testing.assert_allclose(
            -fd(x, p_m, q_m), MEASUREMENT_JACOBIAN, atol=0.6 * np.linalg.norm(rth) + 1e-8
        )


def _integrate_truth(dt: float, T: float = 2.0) -> float:
    t = np.arange(0.0, T + 0.5 * dt, dt)
    tr = truth(t)
    R = rotmat(tr.q)
    f = np.einsum("nji,nj->ni", R, tr.a + np.array([0.0, 0.0, GRAVITY]))  # R^T (a - g)
    u = np.hstack([tr.omega_body, f])
    x = np.r_[tr.p[0], tr.v[0], tr.q[0], np.zeros(6)]
    for k in range(len(t) - 1):
        x = propagate(x, u[k], u[k + 1], dt, GRAVITY)
    return float(np.linalg.norm(x[0:3] - tr.p[-1]))


def test_noiseless_imu_reproduces_the_trajectory_to_second_order():
    """Perfect IMU samples of the analytic eight, integrated for 2 s: the position error is small
    and drops 4x when dt halves (second order; gravity sign and frames right)."""
    e1, e2 = _integrate_truth(2e-3), _integrate_truth(1e-3)
    assert e2 < 1e-5
    assert 3.0 < e1 / e2 < 5.0


def test_process_noise_matches_monte_carlo_of_the_sitl_noise_model():
    """IMU white noise of std density*sqrt(rate) per sample (the SITL's convention) propagated
    through the nonlinear model: the sample covariance of the error matches Phi-propagated Qd."""
    rng = np.random.default_rng(7)
    ekf = ErrorStateEkf(PARAMS, GRAVITY)
    i = PARAMS.imu
    rate, K, M = 1000.0, 100, 300
    dt = 1.0 / rate
    sg, sa = (
        i.gyro_noise_density_rad_s_sqrt_hz * math.sqrt(rate),
        i.accel_noise_density_mps2_sqrt_hz * math.sqrt(rate),
    )
    x0 = _rand_state(rng)
    x0[10:16] = 0.0
    u = np.tile(np.r_[0.5, -0.3, 0.8, 0.5, 1.0, GRAVITY], (K + 1, 1))
    ref = [x0]
    P = np.zeros((15, 15))
    for k in range(K):
        ref.append(propagate(ref[-1], u[k], u[k + 1], dt, GRAVITY))
        Phi = transition_matrix(ref[-2], u[k], u[k + 1], dt, GRAVITY)
        P = Phi @ P @ Phi.T + ekf.process_noise(dt)
    errs = np.empty((M, 15))
    for m in range(M):
        # Independent per-sample noise; the trapezoid shares each sample between two intervals,
        # so the integrated noise telescopes to sum(n_k) dt: variance density^2 * T, as Qd says.
        noise = np.hstack([sg * rng.normal(size=(K + 1, 3)), sa * rng.normal(size=(K + 1, 3))])
        x = x0
        for k in range(K):
            x = propagate(x, u[k] + noise[k], u[k + 1] + noise[k + 1], dt, GRAVITY)
        errs[m] = boxminus(x, ref[-1])
    C = np.cov(errs[:, 0:9].T)
    ratio = np.diagonal(C) / np.diagonal(P)[0:9]
    assert np.all(ratio > 0.7) and np.all(ratio < 1.45), ratio


# ------------------------------------------------------------------------------------------
# The filter's logic (stationary, level vehicle; synthetic data)
# ------------------------------------------------------------------------------------------
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])
GYRO0 = np.zeros(3)
F0 = np.array([0.0, 0.0, GRAVITY])


def _stationary(ekf: ErrorStateEkf, t0: float, t1: float, dt=1e-3, mocap_every=8, p=None, q=LEVEL):
    """Feed a level vehicle at rest (pose p, q) from t0 to t1; a pose every ``mocap_every``."""
    p = np.zeros(3) if p is None else p
    n = int(round((t1 - t0) / dt))
    for k in range(1, n + 1):
        t = t0 + k * dt
        ekf.predict(t, GYRO0, F0)
        if mocap_every and k % mocap_every == 0:
            ekf.update_mocap(t, p, q)
    return t0 + n * dt


def test_initializes_from_the_first_pose_and_waits_for_the_imu():
    ekf = ErrorStateEkf(PARAMS, GRAVITY)
    out = ekf.output()
    assert not out.initialized and out.stale and not out.healthy and not out.converged
    assert ekf.update_mocap(0.005, [1.0, 2.0, 3.0], LEVEL) == MocapUpdate.PENDING  # no IMU yet
    for k in range(5):
        ekf.predict(k * 1e-3, GYRO0, F0)
    assert not ekf.initialized
    ekf.predict(0.006, GYRO0, F0)
    assert ekf.initialized and ekf.counters.mocap["initialized"] == 1
    np.testing.assert_allclose(ekf.state[0:3], [1.0, 2.0, 3.0], atol=1e-9)
    assert ekf.t_s == 0.006
    np.testing.assert_allclose(np.diagonal(ekf.covariance)[9:12], PARAMS.initial.gyro_bias_std_rad_s**2)


def test_stationary_filter_converges_and_output_is_consistent():
    ekf = ErrorStateEkf(PARAMS, GRAVITY)
    ekf.predict(0.0, GYRO0, F0)
    ekf.update_mocap(0.0, np.zeros(3), LEVEL)
    _stationary(ekf, 0.0, 3.0)
    out = ekf.output()
    assert out.converged and out.healthy and not out.stale
    np.testing.assert_allclose(out.p_b_world, 0.0, atol=1e-6)
    np.testing.assert_allclose(out.v_b_world, 0.0, atol=1e-5)
    # Bias-corrected rates and specific force: raw minus the estimated biases.
    np.testing.assert_allclose(out.omega_b_body, GYRO0 - out.gyro_bias_body)
    np.testing.assert_allclose(out.specific_force_body, F0 - out.accel_bias_body)
    assert out.covariance.shape == (15, 15) and np.allclose(out.covariance, out.covariance.T)
    out.p_b_world[:] = 99.0  # outputs are copies
    assert np.all(ekf.output().p_b_world != 99.0)


def test_quaternion_sign_does_not_matter():
    a, b = ErrorStateEkf(PARAMS, GRAVITY), ErrorStateEkf(PARAMS, GRAVITY)
    q = quat_exp(np.array([0.1, -0.2, 0.3]))
    for e, qq in ((a, q), (b, -q)):
        e.predict(0.0, GYRO0, F0)
        e.update_mocap(0.0, np.zeros(3), qq)
        _stationary(e, 0.0, 0.5, q=qq)
    dq = quat_mul(quat_conj(a.state[6:10]), b.state[6:10])
    assert np.linalg.norm(quat_log(dq)) < 1e-12
    np.testing.assert_allclose(a.state[0:6], b.state[0:6], atol=1e-12)


def test_imu_only_growth_and_stale_flag():
    ekf = ErrorStateEkf(PARAMS, GRAVITY)
    ekf.predict(0.0, GYRO0, F0)
    ekf.update_mocap(0.0, np.zeros(3), LEVEL)
    t = _stationary(ekf, 0.0, 1.0)
    var = []
    stale = []
    for k in range(1, 301):
        ekf.predict(t + k * 1e-3, GYRO0, F0)
        var.append(ekf.covariance[0, 0])
        stale.append(ekf.stale)
    assert np.all(np.diff(var) > 0)
    k_stale = int(np.argmax(stale))
    # The last pose was captured at t (exactly): stale after stale_after_s.
    assert k_stale * 1e-3 == pytest.approx(PARAMS.mocap.stale_after_s, abs=1.5e-3)
    assert all(stale[k_stale:])
    ekf.update_mocap(t + 0.299, np.zeros(3), LEVEL)
    assert not ekf.stale and ekf.covariance[0, 0] < var[-1]


def test_order_age_and_pending_rules():
    ekf = ErrorStateEkf(PARAMS, GRAVITY)
    ekf.predict(0.0, GYRO0, F0)
    assert ekf.update_mocap(0.0, np.zeros(3), LEVEL) == MocapUpdate.INITIALIZED
    t = _stationary(ekf, 0.0, 0.5, mocap_every=0)
    assert ekf.update_mocap(0.45, np.zeros(3), LEVEL) == MocapUpdate.ACCEPTED
    assert ekf.update_mocap(0.44, np.zeros(3), LEVEL) == MocapUpdate.OUT_OF_ORDER
    assert ekf.update_mocap(0.45, np.zeros(3), LEVEL) == MocapUpdate.OUT_OF_ORDER
    # Older than the buffer (100 samples = 0.1 s at 1 kHz) but newer than the last pose.
    t = _stationary(ekf, t, t + 0.3, mocap_every=0)
    assert ekf.update_mocap(t - 0.2, np.zeros(3), LEVEL) == MocapUpdate.TOO_OLD
    # Captured after the newest IMU sample: waits; a newer one replaces it; applied on arrival.
    assert ekf.update_mocap(t + 0.0015, np.zeros(3), LEVEL) == MocapUpdate.PENDING
    assert ekf.update_mocap(t + 0.0025, np.zeros(3), LEVEL) == MocapUpdate.PENDING
    assert ekf.counters.pending_replaced == 1
    n_acc = ekf.counters.mocap["accepted"]
    ekf.predict(t + 0.001, GYRO0, F0)
    ekf.predict(t + 0.002, GYRO0, F0)
    assert ekf.counters.mocap["accepted"] == n_acc
    ekf.predict(t + 0.003, GYRO0, F0)
    assert ekf.counters.mocap["accepted"] == n_acc + 1
    assert ekf.output().t_last_mocap_s == pytest.approx(t + 0.0025)


def test_bad_inputs_are_counted_never_raised():
    ekf = ErrorStateEkf(PARAMS, GRAVITY)
    assert not ekf.predict(math.nan, GYRO0, F0)
    assert not ekf.predict(0.0, [0.0, math.inf, 0.0], F0)
    assert not ekf.predict(0.0, [0.0, 0.0], F0)
    assert not ekf.predict(0.0, GYRO0, "abc")
    assert not ekf.predict(0.0, GYRO0, None)
    assert not ekf.predict(0.0, 1.0, F0)  # a scalar is not a 3-vector
    assert ekf.counters.imu_invalid == 6
    assert ekf.predict(0.0, GYRO0, F0)
    assert not ekf.predict(0.0, GYRO0, F0) and not ekf.predict(-1.0, GYRO0, F0)
    assert ekf.counters.imu_out_of_order == 2
    assert ekf.predict(0.5, GYRO0, F0) and ekf.counters.imu_gaps == 1
    for args in [
        (math.nan, np.zeros(3), LEVEL),
        (0.0, [0.0, math.nan, 0.0], LEVEL),
        (0.0, np.zeros(3), [1.0, 0.0, 0.0, 0.1]),  # not unit
        (0.0, np.zeros(3), [0.0, 0.0, 0.0, 0.0]),
        (0.0, np.zeros(2), LEVEL),
        (0.0, np.zeros(3), None),
        ("x", np.zeros(3), LEVEL),
    ]:
        assert ekf.update_mocap(*args) == MocapUpdate.INVALID
    assert ekf.counters.mocap["invalid"] == 7 and not ekf.initialized

    class Occluded:
        occluded = True

    assert ekf.update_mocap_sample(Occluded()) == MocapUpdate.OCCLUDED


def test_gate_rejects_then_reanchors_on_a_moved_frame():
    """A single 5 cm jump is gated; when the mocap frame really moved (the jump persists),
    max_consecutive_rejections poses later the filter re-anchors on it and tracks it again."""
    est = vary(PARAMS, **{"gating.max_consecutive_rejections": 10})
    ekf = ErrorStateEkf(est, GRAVITY)
    ekf.predict(0.0, GYRO0, F0)
    ekf.update_mocap(0.0, np.zeros(3), LEVEL)
    t = _stationary(ekf, 0.0, 2.0)
    moved = np.array([0.05, 0.0, 0.0])
    results = []
    for k in range(1, 400):
        ekf.predict(t + k * 1e-3, GYRO0, F0)
        if k % 8 == 0:
            results.append(ekf.update_mocap(t + k * 1e-3, moved, LEVEL))
    assert results[:9] == [MocapUpdate.GATED] * 9
    assert results[9] == MocapUpdate.REANCHORED
    assert all(r == MocapUpdate.ACCEPTED for r in results[10:])
    np.testing.assert_allclose(ekf.state[0:3], moved, atol=1e-4)
    assert ekf.last_mahalanobis2 < est.gating.chi2_threshold


def test_gravity_must_be_valid():
    for g in (0.0, -9.81, math.nan, "9.81", True):
        with pytest.raises(ValueError, match="gravity_mps2"):
            ErrorStateEkf(PARAMS, g)


# ------------------------------------------------------------------------------------------
# Parameters
# ------------------------------------------------------------------------------------------
def test_default_parameters_and_their_rules():
    assert PARAMS.gating.chi2_threshold == pytest.approx(27.856, abs=1e-3)  # chi2(6) at 0.9999
    assert set(load_estimation("default").assumptions) >= {"imu.gyro_noise_density_rad_s_sqrt_hz", "gating.confidence", "imu.delay_s"}
    with pytest.raises(ParameterError, match="converged_attitude_std_rad"):
        vary(PARAMS, **{"health.converged_attitude_std_rad": 1.0})
    with pytest.raises(ParameterError, match="max_position_std_m"):
        vary(PARAMS, **{"health.max_position_std_m": 0.001})
    with pytest.raises(ParameterError, match="repropagation"):
        vary(PARAMS, **{"buffer.repropagation": "fast"})
    with pytest.raises(ParameterError, match="confidence"):
        vary(PARAMS, **{"gating.confidence": 1.0})
    with pytest.raises(ParameterError, match="samples"):
        vary(PARAMS, **{"buffer.samples": 1})


# ------------------------------------------------------------------------------------------
# The specialised predict/update against filterpy's generic KalmanFilter, and the buffer paths
# ------------------------------------------------------------------------------------------
def _moving_filter(est=PARAMS, seed=3):
    """A filter started on a pose and fed a rotating, accelerating IMU at 1 kHz for 0.2 s (no
    further poses): a full, non-trivial covariance. Returns (ekf, t, u_last, rng)."""
    rng = np.random.default_rng(seed)
    ekf = ErrorStateEkf(est, GRAVITY)
    u = np.r_[0.4, -0.3, 0.6, 0.8, -0.5, GRAVITY + 0.3]
    ekf.predict(0.0, u[:3], u[3:])
    assert (
        ekf.update_mocap(0.0, np.array([0.1, -0.2, 1.0]), quat_exp([0.1, 0.2, -0.3]))
        == MocapUpdate.INITIALIZED
    )
    t = 0.0
    for _ in range(200):
        t += 1e-3
        u = u + 0.05 * rng.normal(size=6)
        ekf.predict(t, u[:3], u[3:])
    return ekf, t, u, rng


def test_predict_equals_filterpys_predict():
    """x -> propagate(x), P -> KalmanFilter.predict(F=Phi, Q=Qd) on the same matrices."""
    ekf, t, u, rng = _moving_filter()
    for dt in (1e-3, 2e-3, 0.37e-3):
        x0, P0 = ekf.state, ekf.covariance
        u1 = u + 0.05 * rng.normal(size=6)
        t += dt
        assert ekf.predict(t, u1[:3], u1[3:])
        kf = KalmanFilter(dim_x=15, dim_z=6)
        kf.P = P0.copy()
        kf.predict(F=transition_matrix(x0, u, u1, dt, GRAVITY), Q=ekf.process_noise(dt))
        np.testing.assert_allclose(ekf.covariance, kf.P, rtol=0, atol=1e-13 * np.abs(kf.P).max())
        np.testing.assert_allclose(ekf.state, propagate(x0, u, u1, dt, GRAVITY), rtol=0, atol=1e-14)
        assert np.abs(ekf.covariance - P0).max() > 1e-6 * np.abs(P0).max()  # it did propagate
        u = u1


def test_update_equals_filterpys_joseph_update_then_the_attitude_reset():
    """A pose at the newest sample's time: kf.update (Joseph form, generic inverse) on the same
    P, H, R and residual; then x ⊞ dx and P -> G P G^T, G = I - [dtheta/2]x on the attitude."""
    ekf, t, u, rng = _moving_filter()
    x0, P0 = ekf.state, ekf.covariance
    p = x0[0:3] + np.array([2e-3, -1e-3, 1.5e-3])
    q = quat_mul(x0[6:10], quat_exp([3e-3, -2e-3, 1e-3]))
    assert ekf.update_mocap(t, p, q) == MocapUpdate.ACCEPTED
    kf = KalmanFilter(dim_x=15, dim_z=6)
    kf.P = P0.copy()
    kf.H = MEASUREMENT_JACOBIAN.copy()
    kf.R = ekf.kf.R.copy()
    kf.update(measurement_residual(x0, p, q))
    dx = kf.x[:, 0]
    G = np.eye(15)
    G[6:9, 6:9] -= skew(0.5 * dx[6:9])
    P_expected = G @ kf.P @ G.T
    np.testing.assert_allclose(ekf.covariance, P_expected, rtol=0, atol=1e-11 * np.abs(P_expected).max())
    np.testing.assert_allclose(boxminus(ekf.state, boxplus(x0, dx)), 0.0, atol=1e-14)
    y = kf.y[:, 0]
    assert ekf.last_mahalanobis2 == pytest.approx(float(y @ kf.SI @ y), rel=1e-9)
    assert np.linalg.norm(dx[0:3]) > 1e-3  # a real correction, and a real covariance reduction
    assert P_expected[0, 0] < 0.1 * P0[0, 0]


def test_a_gated_pose_leaves_no_trace():
    """Apart from the counters, the filter goes on exactly as if the outlier had not come."""
    a, t, u, rng = _moving_filter(seed=4)
    b, _, _, _ = _moving_filter(seed=4)
    x = a.state
    bad = x[0:3] + np.array([5.0, 0.0, 0.0])  # the position std is about 0.2 m here
    assert b.update_mocap(t - 4.5e-3, bad, x[6:10]) == MocapUpdate.GATED
    history = {}
    for k in range(1, 60):
        u = u + 0.05 * rng.normal(size=6)
        for f in (a, b):
            f.predict(t + k * 1e-3, u[:3], u[3:])
        history[k] = a.state
        if k % 8 == 0:
            # A delayed pose 3.5 ms back, close to the estimate there (0.5 ms before it).
            tc = t + (k - 3.5) * 1e-3
            good = (history[k - 4][0:3] + 2e-4, history[k - 4][6:10])
            assert a.update_mocap(tc, *good) == MocapUpdate.ACCEPTED
            assert b.update_mocap(tc, *good) == MocapUpdate.ACCEPTED
        np.testing.assert_array_equal(a.state, b.state)
        np.testing.assert_array_equal(a.covariance, b.covariance)
        assert a.t_s == b.t_s
    assert b.counters.mocap["gated"] == 1 and a.counters.mocap["gated"] == 0


def test_two_poses_in_one_imu_interval_linear_equals_exact():
    """The second pose starts from the first one's node: 'linear' keeps that node's update
    deferred (only such a pose needs it) and must then apply it exactly as 'exact' did at once.
    Nothing was carried linearly before, so the two modes agree to rounding."""
    runs = {}
    for mode in ("linear", "exact"):
        ekf, t, u, rng = _moving_filter(vary(PARAMS, **{"buffer.repropagation": mode}), seed=5)
        x = ekf.state
        poses = [(t - 8.6e-3, x[0:3] + np.array([1e-3, 0, 0]), quat_mul(x[6:10], quat_exp([2e-3, 0, 0])))]
        poses.append((t - 8.3e-3, x[0:3] + np.array([0, 1e-3, 0]), quat_mul(x[6:10], quat_exp([0, 2e-3, 0]))))
        after_first = []
        for tc, p, q in poses:
            assert ekf.update_mocap(tc, p, q) == MocapUpdate.ACCEPTED
            after_first.append(ekf.state)
        runs[mode] = (ekf, after_first)
    (lin, (lin1, lin2)), (exa, (exa1, exa2)) = runs["linear"], runs["exact"]
    assert np.abs(lin1 - exa1).max() > 1e-12  # after the first pose the modes differ ...
    np.testing.assert_allclose(lin2, exa2, rtol=0, atol=1e-13)  # ... after the second they agree
    np.testing.assert_allclose(
        lin.covariance, exa.covariance, rtol=0, atol=1e-12 * np.abs(exa.covariance).max()
    )
    # and the first pose's update is in it: without it the second pose alone gives another state.
    ekf, t, u, rng = _moving_filter(seed=5)
    x = ekf.state
    ekf.update_mocap(t - 8.3e-3, x[0:3] + np.array([0, 1e-3, 0]), quat_mul(x[6:10], quat_exp([0, 2e-3, 0])))
    assert np.abs(ekf.state[0:3] - lin2[0:3]).max() > 1e-5
