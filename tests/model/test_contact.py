"""Controller contact helpers (4-1 ... 4-10)."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.model import DSAMModel
from dsam_companion.model.contact import (
    contact_indicator,
    ee_force_generalized,
    force_in_cost,
    force_in_dynamics,
    penetration_depth,
)

from .conftest import nominal, random_state

W = 0.01
WALL_P = np.array([0.0, 0.95, 0.0])
WALL_N = np.array([0.0, -1.0, 0.0])


def test_penetration_sign_convention():
    # The writing reference sits 1 cm behind the wall: positive penetration.
    assert float(penetration_depth(WALL_P, np.array([0.3, 0.96, 0.1]), WALL_N)) == pytest.approx(0.01)
    assert float(penetration_depth(WALL_P, np.array([0.0, 0.90, 0.0]), WALL_N)) == pytest.approx(-0.05)


def test_contact_indicator_shape():
    d = np.linspace(-0.02, 0.02, 401)
    ic = np.array([float(contact_indicator(x, W)) for x in d])
    assert np.all(ic[d <= -W / 2] == 0.0) and np.all(ic[d >= W / 2] == 1.0)
    assert float(contact_indicator(0.0, W)) == pytest.approx(0.5)
    assert np.all(np.diff(ic) >= -1e-15)  # monotone
    assert np.max(np.abs(np.diff(ic))) <= np.pi / (2 * W) * 1e-4 * 1.001  # C1 blend, max slope pi/(2w)


def test_force_in_cost_is_one_sided_and_along_the_normal():
    f_est = np.array([0.3, -1.2, 0.1])  # wall pushes the vehicle towards -y
    f = np.asarray(force_in_cost(1.0, f_est, WALL_N, 0.01, 1.0)).ravel()
    np.testing.assert_allclose(f, (1.2 + 0.01) * WALL_N)
    pulling = np.asarray(force_in_cost(1.0, -f_est, WALL_N, -0.02, 1.0)).ravel()
    np.testing.assert_allclose(pulling, 0.0)
    ignored = np.asarray(force_in_cost(0.0, f_est, WALL_N, 0.0, 1.0)).ravel()
    np.testing.assert_allclose(ignored, 0.0)


def test_force_in_dynamics_scales_the_reference():
    f_ref = 1.0 * WALL_N
    np.testing.assert_allclose(np.asarray(force_in_dynamics(0.25, f_ref)).ravel(), 0.25 * f_ref)


def test_ee_force_generalized_does_the_same_virtual_work():
    m = DSAMModel(nominal())
    rng = np.random.default_rng(3)
    q, v = random_state(rng)
    J = m.ee_jacobian(q)
    F = rng.normal(size=3)
    tau = np.asarray(ee_force_generalized(J, F)).ravel()
    assert tau @ v == pytest.approx(F @ (J[:3] @ v), rel=1e-12)
    np.testing.assert_allclose(
        m.generalized_force(q, np.zeros(3), np.zeros(3), f_ee_world_n=F), tau, atol=1e-14
    )
