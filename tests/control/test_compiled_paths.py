"""The compiled numeric paths against independent ones: the inner step compiled vs CasADi's
virtual machine (codegen), the Newton allocation vs a plain numpy Newton loop written here, the
EKF's compiled prediction vs its float step and filterpy's covariance equation, and the NMPC's
stage table vs the reference window it replaces."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from filterpy.kalman import KalmanFilter

from dsam_companion.codegen import FastFunction
from dsam_companion.config.estimation import load_estimation
from dsam_companion.control.allocation import NewtonAllocator
from dsam_companion.control.inner import InnerStep
from dsam_companion.control.schemes import COUPLINGS, SCHEME_NAMES
from dsam_companion.estimation.ekf import ErrorStateEkf, _step, prediction_function
from dsam_companion.model.model import DSAMModel
from dsam_companion.model.rotors import rotor_maps
from dsam_companion.reference import build_reference, eight
from dsam_companion.reference.window import NmpcReference, StageTable

from .test_schemes import ETA, hover_input, make

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


@pytest.fixture(scope="module")
def w_hover(vehicle):
    return DSAMModel(vehicle).hover_rotor_speeds(ETA)


# ------------------------------------------------------------------------------------------------
# the inner step: compiled C against CasADi's virtual machine, on the inputs of a real tick
# ------------------------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name,coupling",
    [(n, c) for n in SCHEME_NAMES for c in (COUPLINGS if n != "nmpc-ff" else ("whole-body",))],
)
def test_inner_step_compiled_equals_the_casadi_vm(name, coupling, vehicle, controller, w_hover):
    scheme, _ = make(
        name, vehicle, controller, w_hover, coupling=coupling, acc=[0.3, -0.2, 0.1, 1.0, -2.0, 0.5, 0.4, 0.0]
    )
    assert scheme.inner.compiled  # gcc is on every machine this project runs on
    rng = np.random.default_rng(0)
    base = hover_input(vehicle, w_hover)
    vm = InnerStep(scheme, compiled=False)
    for i in range(12):  # filters running, plan in use, a disturbance tilt building up
        inp = dataclasses.replace(
            base,
            specific_force_body_mps2=base.specific_force_body_mps2 + 0.5 * rng.standard_normal(3),
            gyro_body_rad_s=0.1 * rng.standard_normal(3),
            rotor_speeds_rad_s=w_hover + 30.0 * rng.standard_normal(4),
        )
        scheme.tick(i * 0.002, inp)
        vm.inputs[:] = scheme.inner.inputs
        out_c = scheme.inner(commit=False)
        out_vm = vm(commit=False)
        assert np.all(np.isfinite(out_c[scheme.inner.out["rotors"]]))
        np.testing.assert_allclose(out_c, out_vm, rtol=1e-12, atol=1e-9, equal_nan=True)


def test_fast_function_without_a_compiler_is_the_same_function():
    import casadi as ca

    x = ca.SX.sym("x", 3)
    f = ca.Function("fast_function_check", [x], [ca.vertcat(ca.sin(x[0]) * x[1], ca.dot(x, x))])
    a, b = FastFunction(f), FastFunction(f, compiled=False)
    assert a.compiled and not b.compiled
    for fast in (a, b):
        fast.inputs[0][:] = [0.3, 2.0, -1.0]
        fast()
    np.testing.assert_allclose(a.outputs[0], [math.sin(0.3) * 2.0, 0.09 + 4.0 + 1.0], rtol=1e-15)
    np.testing.assert_array_equal(a.outputs[0], b.outputs[0])


# ------------------------------------------------------------------------------------------------
# the allocation against a plain numpy Newton loop (the module doc's algorithm, written here)
# ------------------------------------------------------------------------------------------------
def numpy_newton(G1, P, lo, hi, tol, max_it, mu, w_f):
    G1_inv = np.linalg.inv(G1)
    w2 = G1_inv @ mu
    s = 1.0
    if w2.min() < lo**2 or w2.max() > hi**2:
        c = G1_inv[:, 2] * mu[2]
        a = w2 - c
        if a.min() < lo**2 or a.max() > hi**2:
            s = 0.0
        else:
            for ai, ci in zip(a, c, strict=True):
                if ci > 0:
                    s = min(s, (hi**2 - ai) / ci)
                elif ci < 0:
                    s = min(s, (lo**2 - ai) / ci)
            s = max(s, 0.0)
        w2 = a + s * c
    mu_a = np.array([mu[0], mu[1], s * mu[2], mu[3]])
    w = w0 = np.sqrt(np.maximum(w2, 0.0))
    it, converged = 0, False
    while it < max_it:
        J = G1 * (2.0 * w) + P
        try:
            step = np.linalg.solve(J, G1 @ (w * w) + P @ (w - w_f) - mu_a)
        except np.linalg.LinAlgError:  # singular: stop, as LAPACK's dgesv reports it
            break
        it += 1
        w = w - step
        if not np.isfinite(step @ step):
            break
        if step @ step < tol * tol:
            converged = True
            break
    return (w if converged else np.clip(w0, lo, hi)), it, converged, s


def test_allocation_expression_matches_a_numpy_newton_loop(vehicle, controller):
    maps = rotor_maps(vehicle)
    alloc = NewtonAllocator.from_params(vehicle, controller.allocation)
    lo, hi = alloc.speed_min, alloc.speed_max
    rng = np.random.default_rng(3)
    n_converged = n_yaw = 0
    for _ in range(300):
        w_true = 1000.0 + 250.0 * rng.standard_normal(4)
        w_f = w_true + 80.0 * rng.standard_normal(4)
        mu = alloc.delivered(w_true, w_f) * (1.0 + 0.3 * rng.standard_normal(4))
        w, it, conv, s = numpy_newton(
            maps.G1_tilde, alloc.P, lo, hi, alloc.tolerance, alloc.max_iterations, mu, w_f
        )
        res = alloc.allocate(mu, w_f)
        assert res.converged == conv and res.yaw_scale == pytest.approx(s, abs=1e-12)
        if conv:
            n_converged += 1
            assert res.iterations == it
            np.testing.assert_allclose(res.rotor_speeds_rad_s, np.clip(w, lo, hi), atol=1e-6)
        n_yaw += s < 1.0
    assert n_converged > 200 and n_yaw > 10  # both regimes were exercised


# ------------------------------------------------------------------------------------------------
# the EKF's compiled prediction against the float step and filterpy's covariance equation
# ------------------------------------------------------------------------------------------------
def test_ekf_compiled_prediction_matches_the_float_step_and_filterpy():
    ekf = ErrorStateEkf(load_estimation("default"), 9.81)
    f = prediction_function(ekf._g)
    rng = np.random.default_rng(5)
    for dt in (0.002, 0.0013, 1e-7):  # the rate, a partial step, the small-angle series
        x = np.r_[rng.standard_normal(6), rng.standard_normal(4), 0.01 * rng.standard_normal(6)]
        x[6:10] /= np.linalg.norm(x[6:10])
        u0, u1 = rng.standard_normal(6), rng.standard_normal(6)
        A = rng.standard_normal((15, 15))
        P = A @ A.T
        Qd = ekf.process_noise(dt)
        x_c, Phi_c, P_c = (np.asarray(o).ravel() for o in f(x, u0, u1, dt, P.reshape(-1), Qd.reshape(-1)))
        x_f, Phi_f = np.empty(16), np.eye(15)
        _step(x, u0, u1, dt, ekf._g, x_f, Phi_f)
        np.testing.assert_allclose(x_c, x_f, rtol=1e-13, atol=1e-15)
        np.testing.assert_allclose(Phi_c.reshape(15, 15), Phi_f, rtol=1e-13, atol=1e-15)
        kf = KalmanFilter(dim_x=15, dim_z=6)
        kf.P, kf.F, kf.Q = P.copy(), Phi_f, Qd
        kf.predict()
        np.testing.assert_allclose(P_c.reshape(15, 15), kf.P, rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------------------------
# the NMPC's stage table against the reference window it replaces
# ------------------------------------------------------------------------------------------------
def test_stage_table_window_equals_the_packed_reference_window(vehicle, controller):
    gains = (controller.arm_model.kp_arm_per_s2, controller.arm_model.kd_arm_per_s)
    table = build_reference(
        eight(center_world_m=(0, 0, 1.0), amplitude_m=0.4, duration_s=4.0),
        vehicle,
        4.0,
        arm_model_gains=gains,
    )
    stages = StageTable(table)
    N, step = controller.nmpc.horizon_steps, controller.nmpc.step_s
    for t0 in (0.0, 0.137, 1.9, 3.99, 5.0):  # start, between samples, end, clamped past the end
        fast = stages.window(t0, N + 1, step)
        slow = NmpcReference.from_window(table.window(t0, N + 1, step))
        np.testing.assert_allclose(fast.stage_matrix(N), slow.stage_matrix(N), rtol=0, atol=1e-12)
        # the scheme's replace() keeps the fast path; replacing an array leaves it (and re-checks)
        kept = dataclasses.replace(fast, F_hat=np.ones(3))
        assert kept._stage is fast._stage
        np.testing.assert_array_equal(kept.stage_matrix(N), fast.stage_matrix(N))
    bad = fast.x_ref.copy()
    bad[:, 6:10] *= 2.0
    with pytest.raises(ValueError, match="unit length"):
        dataclasses.replace(fast, x_ref=bad).stage_matrix(N)


def test_an_unusable_cache_is_one_clear_error_and_fast_function_falls_back(tmp_path, monkeypatch):
    import casadi as ca

    from dsam_companion.codegen import CodegenError, compile_cached

    blocker = tmp_path / "not_a_directory"
    blocker.write_text("")
    x = ca.SX.sym("x")
    f = ca.Function("unusable_cache_check", [x], [2 * x])
    with pytest.raises(CodegenError, match="not_a_directory.*DSAM_CACHE_DIR"):
        compile_cached(f, directory=blocker / "cache")
    monkeypatch.setenv("DSAM_CACHE_DIR", str(blocker / "cache"))
    with pytest.warns(RuntimeWarning, match="virtual machine"):
        fast = FastFunction(f)
    assert not fast.compiled
    fast.inputs[0][:] = 3.0
    fast()
    assert fast.outputs[0][0] == 6.0
