"""Physics of the plant's multibody dynamics: fast path vs reference, energy, free fall, hover."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.config.core import vary
from sitl.plant import Plant
from sitl.rigid_body import RigidBodyDynamics

from .conftest import nominal_vehicle, random_state, random_vehicle, sitl


def passive_sitl(integrator: str, rate_hz: float):
    """No actuation: limp joints without friction or end stops, no sensor noise needed."""
    return sitl(
        **{
            "physics.integrator": integrator,
            "physics.rate_hz": rate_hz,
            "servos.viscous_friction_nm_s_per_rad": [0.0, 0.0],
            "servos.joint_stop_stiffness_nm_per_rad": 0.0,
            "servos.joint_stop_damping_nm_s_per_rad": 0.0,
            "servos.control_rate_hz": 1000.0,
        }
    )


def com_state(dyn: RigidBodyDynamics, q, v):
    vb, _, va, _ = dyn.body_velocities(q, v)
    p_com = (dyn.mb * np.asarray(q[0:3]) + dyn.ma * dyn.arm_com_world(q)) / dyn.m
    v_com = (dyn.mb * vb + dyn.ma * va) / dyn.m
    return p_com, v_com


@pytest.mark.parametrize("seed", [21, 22, 23])
def test_fast_forward_dynamics_equals_reference(seed):
    rng = np.random.default_rng(seed)
    dyn = RigidBodyDynamics(random_vehicle(rng))
    for _ in range(10):
        q, v = random_state(rng, 2.0)
        tau = rng.normal(size=8)
        ref = np.linalg.solve(dyn.mass_matrix(q), tau - dyn.bias(q, v))
        fast = dyn.forward_dynamics(q, v, tau)
        assert np.allclose(fast, ref, rtol=1e-10, atol=1e-10 * np.max(np.abs(ref)))
        # the RNEA is consistent with the acceleration: tau = ID(q, v, vdot)
        assert np.allclose(dyn.inverse_dynamics(q, v, fast), tau, atol=1e-9)


@pytest.mark.parametrize("seed", [31, 32])
def test_mass_matrix_is_spd_and_matches_kinetic_energy(seed):
    rng = np.random.default_rng(seed)
    dyn = RigidBodyDynamics(random_vehicle(rng))
    for _ in range(10):
        q, v = random_state(rng, 2.0)
        M = dyn.mass_matrix(q)
        assert np.allclose(M, M.T, atol=1e-14)
        assert np.min(np.linalg.eigvalsh(M)) > 0.0
        # T from the two bodies' own velocities (not from M)
        assert abs(0.5 * v @ M @ v - dyn.kinetic_energy(q, v)) <= 1e-12 * (1.0 + dyn.kinetic_energy(q, v))


@pytest.mark.parametrize("seed", [41, 42])
def test_unforced_flight_conserves_energy_rk4(seed):
    """Rotors off, limp joints, gravity on: T + V is constant (RK4 at 10 kHz)."""
    rng = np.random.default_rng(seed)
    vehicle = random_vehicle(rng)
    plant = Plant(vehicle, passive_sitl("rk4", 10000.0), seed=0)
    q0, v0 = random_state(rng, 1.5)
    q0[7:9] = [0.2, -0.3]
    plant.reset(q0, v0, omega_rotor0=np.zeros(4))
    plant.set_servo_torque_enabled(False)
    T0, V0 = plant.energy()
    E0 = T0 + V0
    for _ in range(5):
        plant.step(np.zeros(4), None, 0.1)
        T, V = plant.energy()
        assert abs(T + V - E0) <= 1e-8 * max(T0, 1.0)
    assert abs(plant.energy()[1] - V0) > 1e-2  # it really fell: energy moved between T and V


def test_unforced_flight_energy_error_semi_implicit_is_first_order():
    rng = np.random.default_rng(5)
    vehicle = random_vehicle(rng)
    q0, v0 = random_state(rng, 1.5)
    errs = []
    for rate in (1000.0, 4000.0):
        plant = Plant(vehicle, passive_sitl("semi_implicit", rate), seed=0)
        plant.reset(q0, v0, omega_rotor0=np.zeros(4))
        plant.set_servo_torque_enabled(False)
        E0 = sum(plant.energy())
        err = 0.0
        for _ in range(50):
            plant.step(np.zeros(4), None, 0.01)
            err = max(err, abs(sum(plant.energy()) - E0))
        errs.append(err)
    T0 = 0.5 * v0 @ RigidBodyDynamics(vehicle).mass_matrix(q0) @ v0
    assert errs[0] < 2e-2 * T0  # bounded
    assert 2.5 < errs[0] / errs[1] < 6.0  # about 4x smaller for a 4x smaller step


@pytest.mark.parametrize("integrator,rate", [("semi_implicit", 1000.0), ("rk4", 2000.0)])
def test_free_fall_at_g(integrator, rate):
    """Rotors off, the arm swinging: the centre of mass falls at g (exactly up to RK4's accuracy;
    symplectic Euler conserves momentum to O(h) because M(q) changes within a step)."""
    rng = np.random.default_rng(8)
    vehicle = random_vehicle(rng)
    plant = Plant(vehicle, passive_sitl(integrator, rate), seed=0)
    q0, v0 = random_state(rng, 1.0)
    plant.reset(q0, v0, omega_rotor0=np.zeros(4))
    plant.set_servo_torque_enabled(False)
    dyn = plant.dyn
    p0, vc0 = com_state(dyn, q0, v0)
    t = 0.5
    plant.step(np.zeros(4), None, t)
    s = plant.state
    p1, vc1 = com_state(dyn, s.q, s.v)
    g = np.array([0.0, 0.0, -vehicle.gravity_mps2])
    tol_v = 1e-9 if integrator == "rk4" else 1e-4
    assert np.allclose(vc1, vc0 + g * t, atol=tol_v)
    # position: exact for RK4; symplectic Euler lags by g h t / 2
    lag = 0.0 if integrator == "rk4" else 0.5 * vehicle.gravity_mps2 * plant.h * t
    expected = p0 + vc0 * t + 0.5 * g * t * t
    expected[2] -= lag
    assert np.allclose(p1, expected, atol=1e-8 if integrator == "rk4" else 1e-4)


def test_constant_wind_force_accelerates_com_by_f_over_m():
    vehicle = nominal_vehicle()
    F = np.array([0.7, -0.3, 0.2])
    plant = Plant(
        vehicle, sitl(**{"disturbances.wind_force_world_n": F, "physics.integrator": "rk4"}), seed=0
    )
    plant.reset(omega_rotor0=np.zeros(4))
    dyn = plant.dyn
    p0, v0 = com_state(dyn, plant.state.q, plant.state.v)
    plant.step(np.zeros(4), None, 0.3)
    _, v1 = com_state(dyn, plant.state.q, plant.state.v)
    a = F / dyn.m + np.array([0.0, 0.0, -vehicle.gravity_mps2])
    assert np.allclose(v1, v0 + a * 0.3, atol=1e-9)


def test_hover_holds_position_arm_forward():
    vehicle = nominal_vehicle()
    plant = Plant(vehicle, sitl(), seed=3)
    q0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    plant.reset(q0)
    w = plant.hover_rotor_speeds()
    # the plant's own reduced map: level-base hover needs these speeds (arm forward -> unequal)
    assert np.all(np.isfinite(w)) and np.all(w > 0.0) and not np.allclose(w[0], w[1])
    plant.step(w, q0[7:9], 2.0)
    s = plant.state
    assert np.linalg.norm(s.q[0:3] - q0[0:3]) < 1e-6
    assert np.linalg.norm(s.v) < 1e-6


def test_hover_with_raised_arm_drifts_only_by_encoder_quantisation():
    vehicle = nominal_vehicle()
    plant = Plant(vehicle, sitl(), seed=3)
    q0 = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, -0.3, 0.0])
    plant.reset(q0)
    w = plant.hover_rotor_speeds()
    plant.step(w, q0[7:9], 1.0)
    s = plant.state
    # the servo holds the angle within an encoder tick ...
    assert abs(s.q[7] - q0[7]) <= 2 * plant.params.servos.tick_rad
    # ... and the base drifts by millimetres at most
    assert np.linalg.norm(s.q[0:3] - q0[0:3]) < 5e-3


def test_hover_speeds_give_zero_acceleration():
    vehicle = nominal_vehicle()
    plant = Plant(vehicle, sitl(), seed=0)
    for eta in ([0.0, 0.0], [0.5, 0.0], [-1.0, 0.4]):
        q = np.array([0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, *eta])
        w = plant.hover_rotor_speeds(q)
        G = plant.rotor_wrench_map()
        wrench = G @ (w * w)
        g = plant.gravity(q)
        assert np.allclose(wrench[0:3], g[3:6], atol=1e-12)
        assert abs(wrench[5] - g[2]) < 1e-9  # level base: world z force = body z
        # the body-y force of the tilted rotors is present in the plant's map
        assert np.allclose(G[4], vehicle.rotors.thrust_coeff_n_per_rad2_s2 * np.sin(vehicle.rotors.tilt_rad))


def test_mismatch_changes_the_true_vehicle():
    vehicle = nominal_vehicle()
    p_nom = Plant(vehicle, sitl(), seed=0)
    p_mis = Plant(vehicle, sitl("mismatch_5_1_2"), seed=0)
    assert p_mis.vehicle.arm.mass_kg == pytest.approx(0.25)
    assert np.allclose(p_mis.vehicle.arm.inertia_arm_kgm2, 1.1 * np.asarray(vehicle.arm.inertia_arm_kgm2))
    assert np.allclose(
        p_mis.vehicle.rotors.thrust_coeff_n_per_rad2_s2,
        1.1 * np.asarray(vehicle.rotors.thrust_coeff_n_per_rad2_s2),
    )
    assert p_nom.vehicle is vehicle
    # with 10 % more thrust per w^2 and a heavier arm the plant hovers at other speeds
    assert not np.allclose(p_nom.hover_rotor_speeds(), p_mis.hover_rotor_speeds(), rtol=1e-3)


def test_rejects_bad_inputs():
    plant = Plant(nominal_vehicle(), sitl(), seed=0)
    w = plant.hover_rotor_speeds()
    with pytest.raises(ValueError, match="4 entries"):
        plant.step(w[:3])
    with pytest.raises(ValueError, match="2 entries"):
        plant.step(w, [0.0])
    with pytest.raises(ValueError, match="finite"):
        plant.step([np.nan, 1.0, 1.0, 1.0])
    with pytest.raises(ValueError, match="finite"):
        plant.step(w, [np.inf, 0.0])
    with pytest.raises(ValueError, match="multiple"):
        plant.step(w, None, 0.0015)
    with pytest.raises(ValueError, match="unit length"):
        plant.reset(np.array([0, 0, 0, 2.0, 0, 0, 0, 0, 0]))
    with pytest.raises(ValueError, match="q0"):
        plant.reset(np.zeros(7))
    with pytest.raises(ValueError, match="future"):
        plant.sensors(plant.t_s + 1.0)
    with pytest.raises(TypeError):
        Plant(nominal_vehicle(), {"physics": {}})
    # a bad call changes nothing: the plant still steps
    t = plant.t_s
    plant.step(w)
    assert plant.t_s == pytest.approx(t + plant.h)


def test_rotor_commands_are_clipped_and_first_order():
    vehicle = nominal_vehicle()
    plant = Plant(vehicle, sitl(), seed=0)
    plant.reset(omega_rotor0=np.full(4, 500.0))
    plant.step([5000.0, -10.0, 800.0, 800.0], None, 0.03)  # one time constant
    s = plant.state
    assert np.allclose(s.rotor_speed_cmd_rad_s, [2000.0, 0.0, 800.0, 800.0])
    tau = np.asarray(vehicle.rotors.time_constant_s)
    expected = s.rotor_speed_cmd_rad_s + (500.0 - s.rotor_speed_cmd_rad_s) * np.exp(-0.03 / tau)
    assert np.allclose(s.rotor_speed_rad_s, expected, rtol=1e-12)


def angular_momentum_world(plant) -> np.ndarray:
    """Total angular momentum about the system CoM: both rigid bodies + the rotors' spin."""
    dyn = plant.dyn
    s = plant.state
    q, v = s.q, s.v
    R = np.array(dyn.kin(q)[0]).reshape(3, 3)
    A = np.array(dyn.kin(q)[1]).reshape(3, 3)
    vb, wb, va, Wa = dyn.body_velocities(q, v)
    pb = q[0:3]
    pa = dyn.arm_com_world(q)
    pc = (dyn.mb * pb + dyn.ma * pa) / dyn.m
    Ib = np.array(dyn.Ib).reshape(3, 3)
    IaB = A @ np.array(dyn.Ia).reshape(3, 3) @ A.T
    L = dyn.mb * np.cross(pb - pc, vb) + dyn.ma * np.cross(pa - pc, va)
    L += R @ (Ib @ wb) + R @ (IaB @ Wa)
    # rotor i spins about -n_i a_i (config/vehicle.py: n_i = +1 puts the reaction along +a_i)
    r = plant.vehicle.rotors
    axes = np.stack([np.zeros(4), np.sin(r.tilt_rad), np.cos(r.tilt_rad)], axis=1)
    h = -np.sum((r.spin_dir * r.inertia_kgm2 * s.rotor_speed_rad_s)[:, None] * axes, axis=0)
    return L + R @ h


@pytest.mark.parametrize("spin_up", [False, True])
def test_rotor_gyroscopic_and_spin_up_torques_conserve_angular_momentum(spin_up):
    """Free fall (gravity exerts no torque about the CoM) with rotors whose thrust and drag are
    negligible but whose spin momentum is not: the total angular momentum of bodies + rotors
    is conserved only if the gyroscopic and spin-up reaction torques have the right signs."""
    vehicle = vary(
        nominal_vehicle(),
        **{
            "rotors.thrust_coeff_n_per_rad2_s2": np.full(4, 1e-13),
            "rotors.drag_coeff_nm_per_rad2_s2": np.full(4, 1e-15),
            "rotors.speed_max_rad_s": 1e8,
        },
    )
    params = passive_sitl("rk4", 10000.0)
    plant = Plant(vehicle, params, seed=0)
    rng = np.random.default_rng(9)
    q0, v0 = random_state(rng, 1.0)
    w0 = np.array([900.0, 1100.0, 1000.0, 950.0])
    plant.reset(q0, v0, omega_rotor0=w0)
    plant.set_servo_torque_enabled(False)
    L0 = angular_momentum_world(plant)
    cmd = w0 * np.array([1.5, 0.5, 1.2, 0.7]) if spin_up else w0
    plant.step(cmd, None, 0.2)
    L1 = angular_momentum_world(plant)
    if spin_up:
        assert np.max(np.abs(plant.state.rotor_speed_rad_s - w0)) > 100.0
    assert np.linalg.norm(L1 - L0) < 1e-7 * max(1.0, np.linalg.norm(L0)) + 1e-8
    assert np.linalg.norm(L0) > 1e-3
