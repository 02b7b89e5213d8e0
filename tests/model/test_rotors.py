"""Rotor maps and hover: G~1^-1 speeds hold the vehicle still; the rotor order of the erratum."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.config import vary
from dsam_companion.model import DSAMModel, rotor_maps

from .conftest import nominal

ARM_POSES = [(0.0, 0.0), (np.pi / 2, 0.0), (-1.0, 0.0), (0.7, 0.9), (1.5, -2.5)]


@pytest.fixture(scope="module")
def model():
    return DSAMModel(nominal())


@pytest.mark.parametrize("eta", ARM_POSES)
def test_hover_speeds_give_zero_acceleration(model, eta):
    """Level base at rest; rotors at G~1^-1 speeds and servos holding the arm (tau_eta = g_eta):
    all eight generalized accelerations vanish, body-y force of the tilted rotors included."""
    w = model.hover_rotor_speeds(eta)
    q = np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, eta]
    g = model.gravity(q)
    tau = model.rotor_generalized_force(q, w, tau_eta_nm=g[6:8])
    vdot = model.forward_dynamics(q, np.zeros(8), tau)
    np.testing.assert_allclose(vdot, 0.0, atol=1e-10)
    assert np.all((w > 0) & (w < model.vehicle.rotors.speed_max_rad_s))


def test_hover_speeds_equal_when_the_composite_cog_is_on_the_rotor_axis():
    """With the arm's mass centred under the rotor centroid, hover needs four equal speeds:
    the tilted thrusts, the drag torques and the tilt-induced yaw all cancel pairwise."""
    v = vary(nominal(), **{"arm.p_br_body_m": [0.0, 0.0, -0.05], "arm.p_ra_arm_m": [0.0, 0.0, 0.0]})
    m = DSAMModel(v)
    for eta in ARM_POSES:
        w = m.hover_rotor_speeds(eta)
        np.testing.assert_allclose(w, w[0], rtol=1e-12)
        b = v.rotors.thrust_coeff_n_per_rad2_s2[0]
        c = np.cos(v.rotors.tilt_rad[0])
        assert w[0] == pytest.approx(np.sqrt(v.total_mass_kg * v.gravity_mps2 / (4 * b * c)), rel=1e-12)


def test_printed_rotor_order_cannot_hover():
    """Erratum 10 (docs/thesis-deviations.md): rotor 3 back-left, 4 front-right with tilts [-15, 15, 15, -15]
    make all tilted thrusts yaw the same way, so hover asks negative w^2 of one same-spin pair:
    rotors 3, 4 with the printed spin sign of 2-19 (as the notes say), rotors 1, 2 with ours."""
    v = nominal()
    printed = v.rotors.position_body_m[[0, 1, 3, 2]]
    weight = v.total_mass_kg * v.gravity_mps2
    for spin, negative in (([1.0, 1.0, -1.0, -1.0], [2, 3]), ([-1.0, -1.0, 1.0, 1.0], [0, 1])):
        v_printed = vary(v, **{"rotors.position_body_m": printed, "rotors.spin_dir": spin})
        w2 = rotor_maps(v_printed).speeds_squared_for(np.zeros(3), weight)
        assert np.all(w2[negative] < 0)
        assert np.all(np.delete(w2, negative) > 0)
    # and the erratum's fix (our file) hovers with the same inputs
    w2_fixed = rotor_maps(v).speeds_squared_for(np.zeros(3), weight)
    assert np.all(w2_fixed > 0)


def test_tilt_adds_heading_authority():
    """Each rotor's tilt-induced yaw torque has the sign of its drag reaction torque."""
    v = nominal()
    r = v.rotors
    axes = np.stack([np.zeros(4), np.sin(r.tilt_rad), np.cos(r.tilt_rad)], axis=1)
    for i in range(4):
        tilt_yaw = np.cross(r.position_body_m[i], axes[i])[2]
        drag_yaw = r.spin_dir[i] * axes[i][2]
        assert np.sign(tilt_yaw) == np.sign(drag_yaw)


def test_wrench_map_against_per_rotor_sum():
    """G1 w^2 + G2 w_dot equals the sum of each rotor's thrust, moment arm, drag and spin-up."""
    v = nominal()
    r = v.rotors
    maps = rotor_maps(v)
    rng = np.random.default_rng(0)
    w = rng.uniform(300, 1800, size=4)
    wd = rng.normal(scale=2000, size=4)
    torque, force = maps.body_wrench(w, wd)
    t_ref = np.zeros(3)
    f_ref = np.zeros(3)
    for i in range(4):
        c, s = np.cos(r.tilt_rad[i]), np.sin(r.tilt_rad[i])
        axis = np.array([[1, 0, 0], [0, c, s], [0, -s, c]]) @ np.array([0, 0, 1.0])  # 2-18
        T = r.thrust_coeff_n_per_rad2_s2[i] * w[i] ** 2 * axis
        f_ref += T
        t_ref += np.cross(r.position_body_m[i], T)
        t_ref += (
            r.spin_dir[i] * (r.drag_coeff_nm_per_rad2_s2[i] * w[i] ** 2 + r.inertia_kgm2[i] * wd[i]) * axis
        )
    np.testing.assert_allclose(torque, t_ref, rtol=1e-12)
    np.testing.assert_allclose(force, f_ref, rtol=1e-12)
    mu = maps.reduced_wrench(w, wd)
    np.testing.assert_allclose(mu, np.r_[t_ref, f_ref[2]], rtol=1e-12)
    assert abs(force[1]) > 0  # the body-y force the reduced map neglects is really there
