"""Two independent implementations must agree: the plant's RNEA mass matrix and bias (sitl) and
the controller model's projected Newton-Euler ones (dsam_companion.model), at random states of
random non-nominal vehicles (off-axis offsets, full anisotropic inertias). The test file may use
the model -- only the sitl package itself must not."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.model import DSAMModel
from sitl.plant import Plant
from sitl.rigid_body import RigidBodyDynamics

from .conftest import nominal_vehicle, random_state, random_vehicle, sitl

CASES = [("nominal", None)] + [(f"random{s}", s) for s in (101, 102, 103, 104, 105, 106)]


@pytest.mark.parametrize("name,seed", CASES)
def test_mass_matrix_and_bias_agree_with_model(name, seed):
    rng = np.random.default_rng(seed if seed is not None else 7)
    vehicle = nominal_vehicle() if seed is None else random_vehicle(rng)
    plant_dyn = RigidBodyDynamics(vehicle)
    model = DSAMModel(vehicle)
    for _ in range(8):
        q, v = random_state(rng, speed=2.0)
        M_p = plant_dyn.mass_matrix(q)
        M_m = np.asarray(model.mass_matrix(q))
        assert np.max(np.abs(M_p - M_m)) <= 1e-8 * np.max(np.abs(M_p))
        b_p = plant_dyn.bias(q, v)
        b_m = np.asarray(model.bias(q, v)).ravel()
        assert np.max(np.abs(b_p - b_m)) <= 1e-8 * np.max(np.abs(b_p))
        g_p = plant_dyn.gravity(q)
        g_m = np.asarray(model.gravity(q)).ravel()
        assert np.max(np.abs(g_p - g_m)) <= 1e-8 * np.max(np.abs(g_p))


def test_the_comparison_can_fail():
    """Guard: a vehicle that differs only in an off-axis arm offset changes the bias well above
    the tolerance used above (so agreement is not trivially guaranteed)."""
    rng = np.random.default_rng(3)
    vehicle = random_vehicle(rng)
    from dsam_companion.config.core import vary

    other = vary(vehicle, **{"arm.p_ra_arm_m": np.asarray(vehicle.arm.p_ra_arm_m) + [0.0, 0.01, 0.0]})
    q, v = random_state(rng, speed=2.0)
    b1 = RigidBodyDynamics(vehicle).bias(q, v)
    b2 = np.asarray(DSAMModel(other).bias(q, v)).ravel()
    assert np.max(np.abs(b1 - b2)) > 1e-4 * np.max(np.abs(b1))


@pytest.mark.parametrize("name,seed", CASES[:4])
def test_end_effector_pose_agrees_with_model(name, seed):
    """The plant's end-effector position and pointing direction (what the runner records as the
    truth) against the model's ee_pose, at random configurations."""
    rng = np.random.default_rng(seed if seed is not None else 11)
    vehicle = nominal_vehicle() if seed is None else random_vehicle(rng)
    plant = Plant(vehicle, sitl(), seed=0)
    model = DSAMModel(vehicle)
    for _ in range(6):
        q, _ = random_state(rng, speed=0.0)
        plant.reset(q)
        st = plant.state
        p_m, R_m = model.ee_pose(q)
        np.testing.assert_allclose(st.contact.p_ee_world_m, np.asarray(p_m).ravel(), atol=1e-12)
        np.testing.assert_allclose(st.contact.n_ee_world, np.asarray(R_m)[:, 0], atol=1e-12)
