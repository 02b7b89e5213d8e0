"""Contact of the end-effector point with surfaces (2-30 ... 2-32), through the world module's
public functions (a point mass, the same implicit solve the plant uses) and through the plant."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsam_companion.config.sitl import SurfaceParams, load_sitl
from sitl.plant import Plant
from sitl.stabiliser import HoldStabiliser
from sitl.world import Surface, active_surfaces, contact_force, solve_contact

from .conftest import nominal_vehicle, sitl

H = 1e-3


def wall(**kw) -> Surface:
    base = dict(
        name="wall",
        point_m=[0.0, 0.95, 0.0],
        normal=[0.0, -1.0, 0.0],
        tangent_u=[1.0, 0.0, 0.0],
        half_extent_m=[50.0, 50.0],
        thickness_m=0.05,
        stiffness_n_per_m=1.0e4,
        damping_n_s_per_m=30.0,
        transition_width_m=1.0e-4,
        mu_static=0.5,
        mu_kinetic=0.3,
        v_crit_mps=0.1,
        friction_eps_mps=1.0e-5,
    )
    base.update(kw)
    return Surface(SurfaceParams(**base))


def point_mass(surface: Surface, mass: float, push_n, t_s: float, p0=(0.0, 0.94, 0.0), v0=(0.0, 0.0, 0.0)):
    """Symplectic Euler with the implicit contact force, as in the plant (W = h / m I)."""
    p = list(p0)
    v = list(v0)
    vs = None
    W = (H / mass, 0.0, 0.0, 0.0, H / mass, 0.0, 0.0, 0.0, H / mass)
    out = []
    for _ in range(round(t_s / H)):
        u = [v[i] + H * push_n[i] / mass for i in range(3)]
        cands = active_surfaces([surface], p, 2 * H * math.sqrt(sum(x * x for x in u)) + 1e-6)
        Fn = Ff = (0.0, 0.0, 0.0)
        if cands:
            sol = solve_contact(cands, u, W, H, v_start=vs)
            assert sol.converged
            vs = sol.velocity_world_mps
            F = sol.force_world_n
            Fn, Ff = sol.per_surface[0][2], sol.per_surface[0][3]
            # the solve is consistent: the end velocity is u + W F
            assert np.allclose(vs, [u[i] + H / mass * F[i] for i in range(3)], atol=1e-9)
        else:
            vs = None
            F = (0.0, 0.0, 0.0)
        v = [u[i] + H * F[i] / mass for i in range(3)]
        p = [p[i] + H * v[i] for i in range(3)]
        out.append((*p, *v, *Fn, *Ff))
    return np.array(out)


@pytest.mark.parametrize("mass", [0.05, 1.0])
@pytest.mark.parametrize("force", [0.5, 1.0, 5.0])
def test_steady_push_settles_to_the_pushing_force_without_chatter(mass, force):
    s = wall()
    log = point_mass(s, mass, (0.0, force, 0.0), 2.0, v0=(0.0, 0.2, 0.0))
    fn = -log[:, 7]  # normal force along -y
    tail = fn[-500:]
    assert np.all(np.abs(tail - force) <= 0.02 * force)
    # no chatter: the force does not zig-zag at the step rate (chatter would turn at nearly every
    # one of the 500 steps; a smooth decaying contact oscillation of the 1 kg mass turns ~20 times)
    step = np.diff(tail)
    step = step[np.abs(step) > 1e-7 * force]  # ignore round-off at rest
    turns = np.count_nonzero(np.diff(np.sign(step)) != 0)
    assert turns <= 50
    assert abs(tail[-1] - force) <= 1e-3 * force
    assert np.max(np.abs(np.diff(tail))) <= 1e-3 * force
    assert np.max(np.abs(log[-500:, 4])) < 1e-3
    # the impact happened and the contact never pulled
    assert np.max(fn) > force and np.min(fn) >= 0.0


def test_sliding_well_above_v_crit_gives_mu_kinetic():
    s = wall()
    fn_push = 1.0
    log = point_mass(s, 0.2, (0.9, fn_push, 0.0), 1.0, p0=(0.0, 0.9502, 0.0))
    v_t = log[:, 3]
    ratio = np.abs(log[:, 9]) / np.abs(log[:, 7])
    fast = v_t > 3.0 * s.vc
    assert np.count_nonzero(fast) > 100
    assert np.all(np.abs(ratio[fast] - s.muk) < 1e-3)
    # friction opposes the sliding velocity
    assert np.all(log[fast, 9] < 0.0)


def test_tangential_push_below_mu_s_does_not_slide():
    s = wall()
    fn_push = 1.0
    # start resting at the equilibrium penetration (k w = 1 N), then push sideways
    log = point_mass(s, 0.2, (0.8 * s.mus * fn_push, fn_push, 0.0), 1.0, p0=(0.0, 0.9501, 0.0))
    assert np.max(np.abs(log[:, 3])) < 2.0 * s.eps  # regularised sticking: creep below 2 eps
    assert abs(log[-1, 0]) < 3e-5  # 30 micrometres in one second
    assert abs(abs(log[-1, 9]) - 0.8 * s.mus * fn_push) < 1e-6  # static friction balances the push


def test_tangential_push_above_mu_s_slides():
    s = wall()
    log = point_mass(s, 0.2, (1.2 * s.mus, 1.0, 0.0), 1.0, p0=(0.0, 0.9502, 0.0))
    assert log[-1, 3] > s.vc


def test_smooth_step_and_normal_force_law():
    s = wall()
    w = s.w
    d = np.linspace(0.0, 3 * w, 61)
    fn = np.array([s.force(di, (0.0, 0.0, 0.0), 0.0, False)[2] for di in d])
    x = np.clip(d / w, 0.0, 1.0)
    assert np.allclose(fn, (3 * x**2 - 2 * x**3) * s.k * d, atol=1e-12)
    assert fn[0] == 0.0 and fn[20] == pytest.approx(s.k * w)  # s(0) = 0, s(w) = 1
    assert np.all(np.diff(fn) >= 0.0)
    # separating fast: the damping would pull; the surface never does
    Fn, _, fn_sep, _ = s.force(0.5 * w, (0.0, -10.0, 0.0), 0.0, False)
    assert fn_sep == 0.0 and Fn == (0.0, 0.0, 0.0)


def test_mu_eff_is_the_documented_smooth_function():
    s = wall()
    assert s.mu_eff(0.0) == pytest.approx(s.mus)
    assert s.mu_eff(s.vc) == pytest.approx(s.muk + (s.mus - s.muk) * math.exp(-1.0))
    assert s.mu_eff(5 * s.vc) == pytest.approx(s.muk, abs=1e-9)


@pytest.mark.parametrize("vel", [(0.3, 0.05, -0.2), (2e-6, 0.01, 3e-6), (0.0, 0.02, 0.12)])
def test_contact_jacobian_matches_finite_differences(vel):
    s = wall(transition_width_m=1e-3)
    d0, h = 5e-4, 1e-3
    _, _, _, J = s.force(d0, vel, h, True)
    J = np.array(J).reshape(3, 3)
    num = np.zeros((3, 3))
    for j in range(3):
        e = 1e-9 * max(1.0, abs(vel[j]) * 1e3) if abs(vel[j]) < 1e-4 else 1e-7
        vp = list(vel)
        vm = list(vel)
        vp[j] += e
        vm[j] -= e
        Fp = np.add(*s.force(d0, vp, h, False)[0:2])
        Fm = np.add(*s.force(d0, vm, h, False)[0:2])
        num[:, j] = (Fp - Fm) / (2 * e)
    assert np.allclose(J, num, rtol=1e-5, atol=1e-6 * np.max(np.abs(num)))


def test_no_force_outside_the_rectangle_or_behind_the_slab():
    s = wall(half_extent_m=[0.5, 0.2])
    inside = contact_force(s, [0.1, 0.951, 0.1], [0, 0, 0])
    assert inside.normal_force_world_n[1] < 0.0
    assert np.all(contact_force(s, [0.6, 0.951, 0.0], [0, 0, 0]).normal_force_world_n == 0.0)
    assert np.all(contact_force(s, [0.0, 0.951, 0.3], [0, 0, 0]).normal_force_world_n == 0.0)
    assert np.all(contact_force(s, [0.0, 0.95 + 0.06, 0.0], [0, 0, 0]).normal_force_world_n == 0.0)
    assert np.all(contact_force(s, [0.0, 0.94, 0.0], [0, 0, 0]).normal_force_world_n == 0.0)


# ----------------------------------------------------------------------------------------------
# through the plant
# ----------------------------------------------------------------------------------------------


def wall_plant():
    plant = Plant(nominal_vehicle(), load_sitl("whiteboard_vertical"), seed=2)
    yaw = math.pi / 2
    q0 = np.array([0, 0.70, 1.0, math.cos(yaw / 2), 0, 0, math.sin(yaw / 2), 0, 0])
    plant.reset(q0)
    st = HoldStabiliser(
        plant, q0[0:3], yaw, kp_per_s2=(4, 0, 6), kd_per_s=(3, 2, 4), force_ff_world_n=(0, 1.0, 0)
    )
    return plant, st


def test_plant_held_against_the_wall_has_a_steady_contact_force():
    plant, st = wall_plant()
    fn = []
    ff = []
    for _ in range(1500):
        plant.step(st.command(), (0.0, 0.0), 0.002)
        c = plant.state.contact
        fn.append(c.normal_force_world_n.copy())
        ff.append(c.friction_force_world_n.copy())
    fn = np.array(fn)
    ff = np.array(ff)
    tail = fn[-500:, 1]
    assert plant.state.contact.active and plant.state.contact.surface == "whiteboard"
    assert np.all(tail < -0.5)  # pushing with about the 1 N feed-forward
    assert np.std(tail) < 0.01 * abs(np.mean(tail))  # no chatter
    assert np.allclose(fn[-500:, [0, 2]], 0.0)  # normal force along e_n only
    assert np.allclose(ff[-500:, 1], 0.0, atol=1e-12)  # friction in the plane
    assert np.all(np.linalg.norm(ff[-500:], axis=1) <= plant.surfaces[0].mus * np.abs(tail) + 1e-9)
    assert plant.contact_solver_failures == 0


def test_recorded_contact_force_is_the_force_that_acts():
    """Generalized momentum balance over one physics step, with the plant's own M and bias:
    M (v+ - v) / h + b = tau_rotors + tau_joints + J_E^T (F_n + F_f)."""
    plant, st = wall_plant()
    for _ in range(800):
        plant.step(st.command(), (0.0, 0.0), 0.002)
    w_cmd = st.command()
    for _ in range(5):
        s0 = plant.state
        plant.step(w_cmd, (0.0, 0.0))
        s1 = plant.state
        assert s1.contact.active
        q, v = s0.q, s0.v
        R = plant.dyn.kin(q)[0]
        R = np.array(R).reshape(3, 3)
        wdot = (s1.rotor_speed_rad_s - s0.rotor_speed_rad_s) / plant.h
        F_B, T_B = plant.rotors.wrench(s0.rotor_speed_rad_s, wdot, v[3:6], True)
        tau = np.r_[R @ np.array(F_B), T_B, s1.joint_torque_nm]
        F_c = s1.contact.normal_force_world_n + s1.contact.friction_force_world_n
        tau += plant.dyn.ee_jacobian(q).T @ F_c
        lhs = plant.mass_matrix(q) @ (s1.v - v) / plant.h + plant.bias(q, v)
        assert np.allclose(lhs, tau, atol=1e-8)


def test_sliding_friction_never_does_positive_work():
    """Sliding along the wall, the friction force times the end effector's velocity (the new
    velocities through the Jacobian of the step's configuration, the one the contact solve
    uses) is never positive: the solve's mass matrix is that step's."""
    plant, st = wall_plant()
    for _ in range(400):
        plant.step(st.command(), (0.0, 0.0), 0.002)
    power = []
    speed = []
    for i in range(1500):
        st.p_ref[0] = 0.2 * min(1.0, i / 500) * (i * 0.001)  # ramp into a slide along x
        s0 = plant.state
        plant.step(st.command(), (0.0, 0.0))
        s1 = plant.state
        assert s1.contact.active
        power.append(s1.contact.friction_force_world_n @ (plant.dyn.ee_jacobian(s0.q) @ s1.v))
        speed.append(s1.contact.v_ee_world_mps[0])
    assert max(speed) > 5e-3  # it slid
    assert max(power) <= 1e-12
    assert min(power) < -1e-3  # friction did work against the slide


def test_drop_onto_the_floor_is_dissipative_and_bounded():
    """Rotors off, limp arm pointing down, falling 2 cm onto a horizontal surface."""
    params = sitl("whiteboard_horizontal")
    plant = Plant(nominal_vehicle(), params, seed=0)
    # arm straight down: EE at p_br + (0, 0, -0.19) below the base
    q0 = np.array([0.0, 0.0, 0.01 + 0.2 + 0.02, 1.0, 0.0, 0.0, 0.0, math.pi / 2, 0.0])
    plant.reset(q0, omega_rotor0=np.zeros(4))
    plant.set_servo_torque_enabled(False)
    E0 = sum(plant.energy())
    E = []
    d = []
    for _ in range(300):
        plant.step(np.zeros(4), None)
        E.append(sum(plant.energy()))
        d.append(plant.state.contact.penetration_m)
    E = np.array(E)
    assert np.max(d) > 0.0  # it touched
    assert np.max(d) < 0.01  # and did not fall through
    assert np.all(np.isfinite(E))
    assert E[-1] < E0 - 1e-3  # the impact dissipated energy
    assert np.max(E) <= E0 + 1e-3 * abs(E0)
