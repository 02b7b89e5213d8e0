"""Schemes: multirate bookkeeping, command shapes, hover consistency, disturbance signs, NMPC
failure paths and input validation.

The NMPC here is a small stand-in with the interface of ``dsam_companion.control.nmpc.NmpcFF``
(``solve(x0, ref) -> solution with u0, x_traj, ok, status, status_str, fallback_used``) that
returns a plan with prescribed constant accelerations, so every number the schemes derive from the
plan is known.
"""

import dataclasses
import math

import numpy as np
import pytest

from dsam_companion.config.core import ParameterError, vary
from dsam_companion.control.indi import X_ETA_DOT, X_V, X_W
from dsam_companion.control.schemes import (
    COUPLINGS,
    SCHEME_NAMES,
    SERVO_LEAD_S,
    Command,
    ControlInput,
    PlanSchedule,
    Scheme,
    SchemeKind,
    SchemeVariant,
)
from dsam_companion.control.tilt import eta1_correction
from dsam_companion.model.model import DSAMModel
from dsam_companion.model.so3 import quat_to_rot_np

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

ETA = np.array([0.3, 0.0])


@dataclasses.dataclass
class Ref:
    x_ref: np.ndarray
    F_hat: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    F_dist: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))
    M_dist: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))


@dataclasses.dataclass
class ContactRef(Ref):
    """A reference asking a contact force: what ``Scheme._contact_indicator_now`` reads."""

    F_ref: np.ndarray = None
    p_c: np.ndarray = None
    e_n: np.ndarray = None
    p_E_ref: np.ndarray = None


@dataclasses.dataclass
class Plan:
    u0: np.ndarray
    x_traj: np.ndarray
    ok: bool = True
    status: int = 0
    status_str: str = "success"
    fallback_used: str | None = None


class StandInNmpc:
    """Plans constant accelerations acc = [v_dot (3), omega_dot (3), eta_ddot (2)] from x0."""

    def __init__(self, u0, acc=None, N=20, step_s=0.05):
        self.u0 = np.asarray(u0, float)
        self.acc = np.zeros(8) if acc is None else np.asarray(acc, float)
        self.N, self.step_s = N, step_s
        self.calls = []
        self.script = {}  # call index -> Plan overrides (dict) or a callable returning a plan

    def solve(self, x0, ref):
        i = len(self.calls)
        self.calls.append((np.array(x0), ref))
        k = np.arange(self.N + 1)[:, None] * self.step_s
        x = np.tile(x0, (self.N + 1, 1))
        x[:, X_V] += k * self.acc[0:3]
        x[:, X_W] += k * self.acc[3:6]
        x[:, X_ETA_DOT] += k * self.acc[6:8]
        plan = Plan(self.u0.copy(), x)
        over = self.script.get(i)
        if over is not None:
            plan = dataclasses.replace(plan, **over)
        return plan


@pytest.fixture(scope="module")
def model(vehicle):
    return DSAMModel(vehicle)


@pytest.fixture(scope="module")
def w_hover(model):
    return model.hover_rotor_speeds(ETA)


def hover_input(vehicle, w_hover, *, extra_acc_world=(0.0, 0.0, 0.0), gyro=(0.0, 0.0, 0.0)):
    q = np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, ETA]
    v = np.zeros(8)
    f = np.array([0.0, 0.0, vehicle.gravity_mps2]) + np.asarray(extra_acc_world)  # level: body = world axes
    return ControlInput(
        q=q, v=v, specific_force_body_mps2=f, gyro_body_rad_s=gyro, rotor_speeds_rad_s=w_hover
    )


def make(
    name,
    vehicle,
    controller,
    w_hover,
    coupling="whole-body",
    acc=None,
    ref_log=None,
    joint_command="pd_reference",
    servo_lead_s=0.0,
):
    nmpc = StandInNmpc(np.r_[w_hover, ETA], acc)

    def reference(t_s):
        if ref_log is not None:
            ref_log.append(t_s)
        return Ref(x_ref=np.zeros(17))

    scheme = Scheme(
        name,
        vehicle,
        controller,
        nmpc,
        reference,
        coupling=coupling,
        joint_command=joint_command,
        servo_lead_s=servo_lead_s,
    )
    return scheme, nmpc


def run(scheme, inp, n, t0=0.0):
    dt = 1.0 / scheme.inner_rate_hz
    return [scheme.tick(t0 + i * dt, inp) for i in range(n)]


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_nmpc_runs_exactly_every_fifth_tick(name, vehicle, controller, w_hover):
    times = []
    scheme, nmpc = make(name, vehicle, controller, w_hover, ref_log=times)
    assert scheme.ticks_per_nmpc == 5
    cmds = run(scheme, hover_input(vehicle, w_hover), 23)
    solved = [c.diagnostics.nmpc_solved for c in cmds]
    assert [i for i, s in enumerate(solved) if s] == [0, 5, 10, 15, 20]
    assert len(nmpc.calls) == 5 and scheme.n_nmpc_solves == 5
    np.testing.assert_allclose(times, [0.0, 0.01, 0.02, 0.03, 0.04], atol=1e-12)
    assert [c.diagnostics.plan_age_ticks for c in cmds] == [i % 5 for i in range(23)]
    assert [c.diagnostics.tick for c in cmds] == list(range(23))


@pytest.mark.parametrize("coupling", COUPLINGS)
@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_command_shapes_and_finite_outputs(name, coupling, vehicle, controller, w_hover):
    scheme, _ = make(
        name, vehicle, controller, w_hover, coupling, acc=[0.5, -0.2, 0.3, 2.0, -1.0, 0.5, 3.0, 1.0]
    )
    for cmd in run(scheme, hover_input(vehicle, w_hover, gyro=np.array([0.1, -0.2, 0.05])), 12):
        assert isinstance(cmd, Command)
        assert cmd.rotor_speeds_rad_s.shape == (4,) and cmd.joint_positions_rad.shape == (2,)
        assert np.isfinite(cmd.rotor_speeds_rad_s).all() and np.isfinite(cmd.joint_positions_rad).all()
        assert np.all(cmd.rotor_speeds_rad_s >= 0.0) and np.all(cmd.rotor_speeds_rad_s <= 2000.0)
        d = cmd.diagnostics
        assert d.rotor_saturated.shape == (4,) and d.joint_saturated.shape == (2,)
        if name == "nmpc-ff":
            assert d.allocation is None
        else:
            assert d.allocation is not None and d.torque_cmd_body_nm.shape == (3,)
        if name == "nmpc-ff-cindi":
            assert d.thrust_cmd_world_n.shape == (3,) and d.q_desired.shape == (4,)


@pytest.mark.parametrize("coupling", COUPLINGS)
@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_hover_plan_and_hover_measurements_give_hover_speeds(name, coupling, vehicle, controller, w_hover):
    """Everything consistent with hover: each scheme asks exactly the hover speeds (signs and frames
    of every filtered signal, of G~1 and of the INDI increments agree)."""
    scheme, _ = make(name, vehicle, controller, w_hover, coupling)
    cmds = run(scheme, hover_input(vehicle, w_hover), 7)
    for cmd in cmds:
        np.testing.assert_allclose(cmd.rotor_speeds_rad_s, w_hover, rtol=0, atol=1e-6)
        np.testing.assert_allclose(cmd.joint_positions_rad, ETA, atol=1e-12)
        if cmd.diagnostics.allocation is not None:
            assert cmd.diagnostics.allocation.converged


def test_nmpc_ff_passes_the_nmpc_input_through(vehicle, controller, w_hover):
    scheme, nmpc = make("nmpc-ff", vehicle, controller, w_hover)
    nmpc.u0 = np.array([900.0, 1100.0, 2100.0, 1000.0, 0.2, 4.0])
    cmd = run(scheme, hover_input(vehicle, w_hover), 1)[0]
    np.testing.assert_allclose(cmd.rotor_speeds_rad_s, [900.0, 1100.0, 2000.0, 1000.0])
    np.testing.assert_array_equal(cmd.diagnostics.rotor_saturated, [False, False, True, False])
    np.testing.assert_allclose(cmd.joint_positions_rad, [0.2, math.pi])  # clipped to the joint limit
    np.testing.assert_array_equal(cmd.diagnostics.joint_saturated, [False, True])


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_planned_position_servo_goal_follows_the_plan(name, vehicle, controller, w_hover):
    """joint_command='planned_position': the servo goal is the plan's joint angle one inner
    period ahead (interpolated between the plan's first two states), not the PD set point."""
    scheme, nmpc = make(name, vehicle, controller, w_hover, joint_command="planned_position")
    nmpc.u0 = np.r_[w_hover, 0.9, 0.9]  # a PD set point far from the plan
    inp = hover_input(vehicle, w_hover)
    x_plan = np.tile(inp.nmpc_state(), (21, 1))
    step = np.array([0.05, -0.02])
    x_plan[:, 13:15] += np.arange(21)[:, None] * step  # the plan moves the joints
    nmpc.script[0] = {"x_traj": x_plan}
    cmds = run(scheme, inp, 3)
    for i, c in enumerate(cmds):
        a = (i + 1) / 25.0  # 25 inner ticks per 0.05 s plan step
        expected = x_plan[0, 13:15] + a * step
        if name == "nmpc-ff-cindi":  # 4-62 corrects eta1 on top
            np.testing.assert_allclose(c.joint_positions_rad[1], expected[1], atol=1e-12)
        else:
            np.testing.assert_allclose(c.joint_positions_rad, expected, atol=1e-12)
        assert abs(c.joint_positions_rad[1] - 0.9) > 0.5


def test_servo_lead_moves_the_servo_goal_along_the_plan(vehicle, controller, w_hover):
    """servo_lead_s: the goal is the plan's joint angle one inner period plus the lead ahead (the
    default variant's lead, SERVO_LEAD_S = 40 ms, is 0.8 of a 50 ms plan step)."""
    assert SchemeVariant().servo_lead_s == SERVO_LEAD_S == 0.04
    scheme, nmpc = make(
        "nmpc-ff", vehicle, controller, w_hover, joint_command="planned_position", servo_lead_s=SERVO_LEAD_S
    )
    inp = hover_input(vehicle, w_hover)
    x_plan = np.tile(inp.nmpc_state(), (21, 1))
    step = np.array([0.05, -0.02])
    x_plan[:, 13:15] += np.arange(21)[:, None] * step
    nmpc.script[0] = {"x_traj": x_plan}
    for i, c in enumerate(run(scheme, inp, 5)):  # the first plan's ticks
        a = (i + 1) / 25.0 + 0.8
        np.testing.assert_allclose(c.joint_positions_rad, x_plan[0, 13:15] + a * step, atol=1e-12)


def test_indi_follows_the_plans_angular_acceleration(vehicle, controller, w_hover):
    """NMPC-FF-INDI: a plan with a roll acceleration and the vehicle still at rest -> the torque
    increment is M22 (and the coupling) times that acceleration."""
    alpha = np.array([4.0, 0.0, 0.0])
    scheme, _ = make(
        "nmpc-ff-indi", vehicle, controller, w_hover, "decoupled", acc=np.r_[0, 0, 0, alpha, 0, 0]
    )
    cmd = run(scheme, hover_input(vehicle, w_hover), 1)[0]
    d = cmd.diagnostics
    np.testing.assert_allclose(d.omega_dot_cmd_body, alpha, atol=1e-9)
    M = DSAMModel(vehicle).mass_matrix(np.r_[0, 0, 1, 1, 0, 0, 0, ETA])
    tau_f = DSAMModel(vehicle).rotors.G1_tilde[0:3] @ (w_hover**2)
    np.testing.assert_allclose(d.torque_cmd_body_nm, tau_f + M[3:6, 3:6] @ alpha, atol=1e-9)
    assert d.allocation.converged


def test_indi_opposes_a_measured_angular_acceleration(vehicle, controller, w_hover):
    """A gyro ramp (an unknown torque spinning the base up) with a hover plan: after the filter
    settles, the INDI torque opposes it: tau - tau_f = -M22 alpha."""
    scheme, _ = make("nmpc-ff-indi", vehicle, controller, w_hover, "decoupled")
    alpha = np.array([0.0, 2.0, 0.0])
    dt = 1.0 / scheme.inner_rate_hz
    for i in range(400):
        cmd = scheme.tick(i * dt, hover_input(vehicle, w_hover, gyro=alpha * i * dt))
    M = DSAMModel(vehicle).mass_matrix(np.r_[0, 0, 1, 1, 0, 0, 0, ETA])
    tau_f = DSAMModel(vehicle).rotors.G1_tilde[0:3] @ (w_hover**2)
    np.testing.assert_allclose(cmd.diagnostics.torque_cmd_body_nm - tau_f, -M[3:6, 3:6] @ alpha, atol=1e-6)


@pytest.mark.parametrize("coupling", COUPLINGS)
def test_cindi_pushes_back_against_a_measured_external_force(coupling, vehicle, controller, w_hover):
    """The accelerometer shows the base accelerated 1 m/s^2 along world x at hover rotor speeds (an
    external push). Position INDI asks T_cmd = T_f - m_total a_f: its x part pushes back, the desired
    attitude tilts that way, and the eta1 correction keeps the arm's world pitch."""
    scheme, _ = make("nmpc-ff-cindi", vehicle, controller, w_hover, coupling)
    push = np.array([1.0, 0.0, 0.0])
    cmd = run(scheme, hover_input(vehicle, w_hover, extra_acc_world=push), 1)[0]
    d = cmd.diagnostics
    m = vehicle.total_mass_kg
    T_z = float(DSAMModel(vehicle).rotors.G1_tilde[3] @ (w_hover**2))
    np.testing.assert_allclose(d.thrust_cmd_world_n, [-m * 1.0, 0.0, T_z], atol=1e-9)
    # the wrench estimate 4-4 sees the push (plus the tilted rotors' side force at these speeds)
    F_rb = DSAMModel(vehicle).rotors.G1[3:6] @ (w_hover**2)
    np.testing.assert_allclose(
        d.wrench.force_world_n, m * (push + [0, 0, vehicle.gravity_mps2]) - F_rb, atol=1e-9
    )
    # desired body z leans against the push: a negative pitch about body y tilts z towards -x
    assert d.omega_dot_cmd_body[1] < -1.0
    np.testing.assert_allclose(
        cmd.joint_positions_rad, eta1_correction(ETA, d.omega_dot_cmd_body, np.zeros(3), 100.0), atol=1e-12
    )
    assert cmd.joint_positions_rad[0] > ETA[0]


def test_arm_correction_switch(vehicle, controller, w_hover):
    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    off = Scheme(
        "nmpc-ff-cindi", vehicle, controller, nmpc, lambda t: Ref(np.zeros(17)), arm_correction=False
    )
    cmd = run(off, hover_input(vehicle, w_hover, extra_acc_world=np.array([1.0, 0.0, 0.0])), 1)[0]
    assert cmd.diagnostics.omega_dot_cmd_body[1] < -1.0  # the tilt layer does ask an extra pitch ...
    np.testing.assert_allclose(cmd.joint_positions_rad, ETA, atol=1e-15)  # ... and the joints ignore it


def test_wrench_estimate_goes_into_a_copy_of_the_reference(vehicle, controller, w_hover):
    made = []

    def reference(t_s):
        made.append(Ref(x_ref=np.zeros(17)))
        return made[-1]

    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    scheme = Scheme("nmpc-ff", vehicle, controller, nmpc, reference)
    run(scheme, hover_input(vehicle, w_hover, extra_acc_world=np.array([0.0, -0.5, 0.0])), 6)
    sent = nmpc.calls[-1][1]
    assert sent is not made[-1]
    np.testing.assert_allclose(made[-1].F_hat, 0.0)  # the provider's object is untouched
    np.testing.assert_allclose(sent.F_hat, scheme.wrench.force_world_n)
    assert sent.F_hat[1] < -0.4


def test_nmpc_failure_flags_pass_through(vehicle, controller, w_hover):
    scheme, nmpc = make("nmpc-ff-cindi", vehicle, controller, w_hover)
    nmpc.script[1] = {"ok": False, "status": -1, "status_str": "late", "fallback_used": "shifted"}
    cmds = run(scheme, hover_input(vehicle, w_hover), 11)
    d5, d10 = cmds[5].diagnostics, cmds[10].diagnostics
    assert (d5.nmpc_ok, d5.nmpc_status, d5.nmpc_fallback_used, d5.nmpc_rejected) == (
        False,
        "late",
        "shifted",
        False,
    )
    assert (d10.nmpc_ok, d10.nmpc_status, d10.nmpc_fallback_used) == (True, "success", None)
    for c in cmds:
        np.testing.assert_allclose(c.rotor_speeds_rad_s, w_hover, atol=1e-6)  # the fallback plan is used


def test_a_non_finite_plan_is_rejected_and_the_previous_plan_kept(vehicle, controller, w_hover):
    scheme, nmpc = make("nmpc-ff-indi", vehicle, controller, w_hover)
    bad_u = np.r_[np.nan, w_hover[1:], ETA]
    nmpc.script[1] = {"u0": bad_u}
    cmds = run(scheme, hover_input(vehicle, w_hover), 10)
    assert cmds[5].diagnostics.nmpc_rejected and cmds[5].diagnostics.plan_age_ticks == 5
    assert cmds[9].diagnostics.plan_age_ticks == 9
    assert all(np.isfinite(c.rotor_speeds_rad_s).all() for c in cmds)
    np.testing.assert_allclose(cmds[9].rotor_speeds_rad_s, w_hover, atol=1e-6)


def test_a_first_plan_that_is_unusable_gives_a_hover_plan(vehicle, controller, w_hover):
    scheme, nmpc = make("nmpc-ff", vehicle, controller, w_hover)
    nmpc.script[0] = {"x_traj": np.zeros((21, 16))}
    cmd = run(scheme, hover_input(vehicle, w_hover), 1)[0]
    d = cmd.diagnostics
    assert d.nmpc_rejected and d.nmpc_status == "scheme_hover" and not d.nmpc_ok
    np.testing.assert_allclose(cmd.rotor_speeds_rad_s, w_hover, rtol=1e-9)
    np.testing.assert_allclose(cmd.joint_positions_rad, ETA)


def test_reset_restarts_the_multirate_count(vehicle, controller, w_hover):
    scheme, nmpc = make("nmpc-ff-indi", vehicle, controller, w_hover)
    run(scheme, hover_input(vehicle, w_hover), 3)
    scheme.reset()
    cmd = run(scheme, hover_input(vehicle, w_hover), 1)[0]
    assert cmd.diagnostics.nmpc_solved and cmd.diagnostics.tick == 0 and len(nmpc.calls) == 2


def test_bad_inputs_raise(vehicle, controller, w_hover):
    scheme, _ = make("nmpc-ff-cindi", vehicle, controller, w_hover)
    inp = hover_input(vehicle, w_hover)
    scheme.tick(0.0, inp)
    with pytest.raises(ValueError, match="strictly increasing"):
        scheme.tick(0.0, inp)
    with pytest.raises(TypeError, match="ControlInput"):
        scheme.tick(1.0, {"q": inp.q})
    with pytest.raises(ValueError, match=r"ControlInput.v must have shape \(8,\)"):
        ControlInput(
            inp.q, np.zeros(7), inp.specific_force_body_mps2, inp.gyro_body_rad_s, inp.rotor_speeds_rad_s
        )
    with pytest.raises(ValueError, match="unit quaternion"):
        ControlInput(
            np.r_[0, 0, 1, 2, 0, 0, 0, ETA], inp.v, inp.specific_force_body_mps2, inp.gyro_body_rad_s, w_hover
        )
    with pytest.raises(ValueError, match="finite"):
        ControlInput(inp.q, inp.v, [0, 0, np.nan], inp.gyro_body_rad_s, w_hover)
    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    with pytest.raises(ValueError, match="unknown scheme"):
        Scheme("nmpc-indi", vehicle, controller, nmpc, lambda t: None)
    with pytest.raises(ValueError, match="unknown coupling"):
        Scheme("nmpc-ff", vehicle, controller, nmpc, lambda t: None, coupling="partial")
    bad_ref = Scheme("nmpc-ff", vehicle, controller, nmpc, lambda t: {"x_ref": 0})
    with pytest.raises(TypeError, match="NmpcReference"):
        bad_ref.tick(0.0, inp)


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_nmpc_after_command_defers_the_solve_past_the_tick(name, vehicle, controller, w_hover):
    """nmpc_after_command: an NMPC tick (other than the first) answers from the plan in use; the
    solve from that tick's state runs in finish_tick and its plan drives the next tick, indexed
    from the solve's tick. Skipping finish_tick gives the same commands (the solve runs at the
    start of the next tick)."""
    inp = hover_input(vehicle, w_hover)
    u_a, u_b = np.r_[w_hover * 0.98, ETA], np.r_[w_hover * 1.02, ETA]

    def flight(finish: bool):
        nmpc = StandInNmpc(u_a)
        x_up = np.tile(inp.nmpc_state(), (21, 1))
        x_up[:, X_V][:, 2] += np.arange(21) * 0.05 * 1.0  # climbs at 1 m/s^2
        nmpc.script = {1: {"u0": u_b, "x_traj": x_up}}  # the second plan: more rotor speed, climb
        scheme = Scheme(
            name, vehicle, controller, nmpc, lambda t: Ref(x_ref=np.zeros(17)), schedule=PlanSchedule(True)
        )
        cmds, n_calls = [], []
        for i in range(8):
            cmds.append(scheme.tick(i * 0.002, inp))
            n_calls.append(len(nmpc.calls))
            if finish:
                assert scheme.finish_tick() is (i == 5)
                n_calls[-1] = len(nmpc.calls)
        return cmds, n_calls, scheme

    cmds, n_calls, scheme = flight(finish=True)
    assert n_calls == [1, 1, 1, 1, 1, 2, 2, 2]  # first solve in the tick; the second after tick 5
    assert [c.diagnostics.nmpc_solved for c in cmds] == [i % 5 == 0 for i in range(8)]
    # tick 5 still answers from the first plan, tick 6 from the second, whose age counts from 5
    assert [c.diagnostics.plan_age_ticks for c in cmds] == [0, 1, 2, 3, 4, 5, 1, 2]
    if name == "nmpc-ff":
        np.testing.assert_allclose(cmds[5].rotor_speeds_rad_s, u_a[0:4])
        np.testing.assert_allclose(cmds[6].rotor_speeds_rad_s, u_b[0:4])
    else:  # INDI: the plan's rotor speeds, CINDI: its climb; more thrust asked from tick 6 on
        assert cmds[6].diagnostics.thrust_cmd_n > cmds[5].diagnostics.thrust_cmd_n + 0.1
    lazy, lazy_calls, _ = flight(finish=False)
    assert lazy_calls == [1, 1, 1, 1, 1, 1, 2, 2]
    for a, b in zip(cmds, lazy, strict=True):
        np.testing.assert_array_equal(a.rotor_speeds_rad_s, b.rotor_speeds_rad_s)
        np.testing.assert_array_equal(a.joint_positions_rad, b.joint_positions_rad)
    assert scheme.finish_tick() is False  # nothing pending


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_plan_delay_flies_the_plan_later_from_a_predicted_state(name, vehicle, controller, w_hover):
    """nmpc_plan_delay_ticks = 2: the solve deferred from NMPC tick 5 is flown from tick 7 (ticks 5
    and 6 answer from the first plan). Its x0 is tick 5's state predicted one tick ahead with the
    accelerations the inner loops track (CINDI: the plan's base and angular acceleration; INDI:
    angular only; NMPC-FF: none; joints at constant rate), its reference is read one tick later,
    and its age counts from tick 6 (as a delay-1 plan's from its solve tick)."""
    inp = hover_input(vehicle, w_hover)
    acc = np.r_[0.0, 0.0, 1.0, 0.0, 2.0, 0.0, 5.0, 0.0]  # the first plan: climb, pitch up, arm
    nmpc = StandInNmpc(np.r_[w_hover, ETA], acc=acc)
    nmpc.script = {1: {"u0": np.r_[w_hover * 1.02, ETA]}}
    ref_times = []

    def reference(t):
        ref_times.append(t)
        return Ref(x_ref=np.zeros(17))

    scheme = Scheme(
        name, vehicle, controller, nmpc, reference, schedule=PlanSchedule(after_command=True, delay_ticks=2)
    )
    cmds = []
    for i in range(9):
        cmds.append(scheme.tick(i * 0.002, inp))
        scheme.finish_tick()
    assert len(nmpc.calls) == 2
    assert [c.diagnostics.plan_age_ticks for c in cmds] == [0, 1, 2, 3, 4, 5, 6, 1, 2]
    assert ref_times == [0.0, pytest.approx(0.012)]  # tick 5 (10 ms) + one tick
    x_meas = inp.nmpc_state()
    x_pred = nmpc.calls[1][0]
    dt = 0.002
    exp = x_meas.copy()
    if name == "nmpc-ff-cindi":
        exp[2] += 0.5 * dt * dt * 1.0
        exp[5] += dt * 1.0
    if name != "nmpc-ff":
        exp[11] += dt * 2.0  # body y rate
        half = 0.5 * (0.5 * dt * dt * 2.0)
        exp[6:10] = [math.cos(half), 0.0, math.sin(half), 0.0]
    np.testing.assert_allclose(
        x_pred[[0, 1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15, 16]],
        exp[[0, 1, 2, 3, 4, 5, 10, 11, 12, 13, 14, 15, 16]],
        atol=1e-12,
    )
    if name != "nmpc-ff-cindi":  # (CINDI's x0 also has its disturbance tilt taken out)
        np.testing.assert_allclose(x_pred[6:10], exp[6:10], atol=1e-12)
    if name == "nmpc-ff":
        np.testing.assert_allclose(cmds[6].rotor_speeds_rad_s, w_hover)
        np.testing.assert_allclose(cmds[7].rotor_speeds_rad_s, w_hover * 1.02)


def deferred_scheme(name, vehicle, controller, nmpc, **schedule):
    """A scheme whose NMPC solves after the command (as the companion's), on a still reference."""
    return Scheme(
        name,
        vehicle,
        controller,
        nmpc,
        lambda t: Ref(x_ref=np.zeros(17)),
        schedule=PlanSchedule(after_command=True, **schedule),
    )


@pytest.mark.parametrize("delay", [1, 2])
def test_skipped_frames_keep_the_nmpc_on_the_frame_clock(delay, vehicle, controller, w_hover):
    """Frames 5, 6 and 12 are never ticked (the caller was late): the NMPC still solves once per
    NMPC period of the frame clock (frames 0, 7, 10, 15), and plan ages count frames."""
    inp = hover_input(vehicle, w_hover)
    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    scheme = deferred_scheme("nmpc-ff-cindi", vehicle, controller, nmpc, delay_ticks=delay)
    frames = [f for f in range(17) if f not in (5, 6, 12)]
    solved, ages = [], {}
    for f in frames:
        cmd = scheme.tick(f * 0.002, inp)
        scheme.finish_tick()
        if cmd.diagnostics.nmpc_solved:
            solved.append(f)
        ages[f] = cmd.diagnostics.plan_age_ticks
    assert solved == [0, 7, 10, 15]
    assert len(nmpc.calls) == 4
    first_flown = 7 + delay  # the plan solved at frame 7 ...
    assert ages[first_flown] == 1  # ... is one frame old when first flown (x0 predicted for delay > 1)
    assert ages[9] == 9 - 7 - (delay - 1)


class SlowJobNmpc(StandInNmpc):
    """start() returns a job that is done only when the test says so."""

    def __init__(self, *a, **k):
        super().__init__(*a, **k)
        self.finished = True

    def start(self, x0, ref):
        plan = self.solve(x0, ref)
        nmpc = self

        class Job:
            def done(self):
                return nmpc.finished

            def result(self):
                nmpc.waited = not nmpc.finished
                return plan

        self.finished = False
        return Job()


@pytest.mark.parametrize("wait", [True, False])
def test_a_late_background_step_is_waited_for_or_flown_when_done(wait, vehicle, controller, w_hover):
    """nmpc_wait_for_plan: the step started after frame 5 is due at frame 7. Waiting (lockstep),
    frame 7 takes it whatever; not waiting (real time), frames 7 and 8 fly the old plan and
    frame 9, which finds it done, takes it."""
    inp = hover_input(vehicle, w_hover)
    nmpc = SlowJobNmpc(np.r_[w_hover, ETA])
    nmpc.waited = False
    nmpc.script = {1: {"u0": np.r_[w_hover * 1.02, ETA]}}
    scheme = deferred_scheme("nmpc-ff", vehicle, controller, nmpc, delay_ticks=2, wait_for_plan=wait)
    rotors = {}
    for f in range(10):
        if f == 9:
            nmpc.finished = True
        rotors[f] = scheme.tick(f * 0.002, inp).rotor_speeds_rad_s
        scheme.finish_tick()
    new = w_hover * 1.02
    if wait:
        assert nmpc.waited and np.allclose(rotors[7], new)
    else:
        assert not nmpc.waited
        assert np.allclose(rotors[7], w_hover) and np.allclose(rotors[8], w_hover)
        assert np.allclose(rotors[9], new)


def test_plan_delay_is_validated(vehicle, controller, w_hover):
    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    ref = lambda t: Ref(x_ref=np.zeros(17))  # noqa: E731
    for bad in (0, 6, 1.5):
        with pytest.raises(ValueError, match="delay_ticks must be an integer"):
            Scheme("nmpc-ff", vehicle, controller, nmpc, ref, schedule=PlanSchedule(True, bad))
    with pytest.raises(ValueError, match="needs after_command"):
        Scheme("nmpc-ff", vehicle, controller, nmpc, ref, schedule=PlanSchedule(delay_ticks=2))


def test_rotor_speeds_are_held_back_by_the_synchronisation_delay(vehicle, controller, w_hover):
    """filters.rotor_speed_delay_ticks = n: a step in the measured rotor speeds reaches the
    filters (rotor torque, thrust, wrench estimate) n ticks later; the gyro is not delayed."""
    assert controller.filters.rotor_speed_delay_ticks >= 1  # the sim tuning synchronises (sim.toml)
    for n in (0, 1, 2):
        f = dataclasses.replace(controller.filters, rotor_speed_delay_ticks=n)
        c = dataclasses.replace(controller, filters=f)
        scheme = Scheme(
            "nmpc-ff-cindi", vehicle, c, StandInNmpc(np.r_[w_hover, ETA]), lambda t: Ref(x_ref=np.zeros(17))
        )
        seen, step = [], scheme.inner  # what the compiled step's filters were fed, per tick
        for i in range(8):
            w = w_hover * (1.1 if i >= 3 else 1.0)
            g = np.full(3, 0.01 * i)
            inp = dataclasses.replace(hover_input(vehicle, w_hover, gyro=g), rotor_speeds_rad_s=w)
            scheme.tick(i * 0.002, inp)
            seen.append((step.inputs[step.inp["omega_p"]].copy(), step.inputs[step.inp["gyro"]].copy()))
        first_fast = next(i for i, (w, _) in enumerate(seen) if w[0] > w_hover[0] * 1.05)
        assert first_fast == 3 + n
        np.testing.assert_allclose([g[0] for _, g in seen], 0.01 * np.arange(8))


# ------------------------------------------------------------------------------------------------
# the offset-free disturbance model (nmpc.disturbance_model_schemes)
# ------------------------------------------------------------------------------------------------
PUSH = np.array([0.0, -0.5, 0.2])


def pushed_input(vehicle, w_hover):
    """Hover speeds while the base accelerates: an external force (and, through the arm, a moment)."""
    return hover_input(vehicle, w_hover, extra_acc_world=PUSH, gyro=np.array([0.0, 0.0, 0.0]))


def test_disturbance_model_default_comes_from_the_controller_file(vehicle, controller, w_hover):
    on = set(controller.nmpc.disturbance_model_schemes)
    assert on == {"nmpc-ff", "nmpc-ff-indi"}  # params/controller/sim.toml: not CINDI (see there)
    for name in SCHEME_NAMES:
        scheme, _ = make(name, vehicle, controller, w_hover)
        assert scheme.disturbance_model is (name in on)
    with pytest.raises(ParameterError, match="disturbance_model_schemes"):
        vary(controller, **{"nmpc.disturbance_model_schemes": ("nmpc-ff", "nmpc-x")})
    with pytest.raises(ParameterError, match="disturbance_model_schemes"):
        vary(controller, **{"nmpc.disturbance_model_schemes": ("nmpc-ff", "nmpc-ff")})


@pytest.mark.parametrize("name", SCHEME_NAMES)
def test_free_flight_nmpc_gets_the_wrench_estimate_as_its_disturbance(name, vehicle, controller, w_hover):
    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    scheme = Scheme(name, vehicle, controller, nmpc, lambda t: Ref(np.zeros(17)), disturbance_model=True)
    cmd = run(scheme, pushed_input(vehicle, w_hover), 6)[-1]
    sent = nmpc.calls[-1][1]
    w = scheme.wrench
    assert abs(w.force_world_n[1]) > 0.4 and np.abs(w.moment_body_nm).max() > 1e-3  # something to model
    np.testing.assert_allclose(sent.F_dist, w.force_world_n, atol=1e-12)
    np.testing.assert_allclose(sent.M_dist, w.moment_body_nm, atol=1e-12)
    np.testing.assert_allclose(sent.F_hat, w.force_world_n, atol=1e-12)  # the force cost's 4-4 as before
    np.testing.assert_allclose(
        cmd.diagnostics.nmpc_disturbance_wrench, np.r_[w.force_world_n, w.moment_body_nm], atol=1e-12
    )
    off = StandInNmpc(np.r_[w_hover, ETA])
    scheme = Scheme(name, vehicle, controller, off, lambda t: Ref(np.zeros(17)), disturbance_model=False)
    cmd = run(scheme, pushed_input(vehicle, w_hover), 6)[-1]
    np.testing.assert_array_equal(off.calls[-1][1].F_dist, 0.0)  # the thesis's model
    np.testing.assert_array_equal(off.calls[-1][1].M_dist, 0.0)
    assert cmd.diagnostics.nmpc_disturbance_wrench is None


def contact_ref(model, w_t, depth_m):
    """The reference asks 1.5 N against a wall (normal -x, towards the vehicle) whose surface is
    ``depth_m`` beyond the end effector's reference (the end effector at its hover pose)."""
    q = np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, ETA]
    p_e, _ = model.ee_pose(q)
    e_n = np.array([-1.0, 0.0, 0.0])
    rows = 21
    tile = lambda a: np.tile(np.asarray(a, float), (rows, 1))  # noqa: E731
    return ContactRef(
        x_ref=np.zeros(17),
        F_ref=tile(1.5 * e_n),
        p_c=tile(p_e + depth_m * e_n),  # (p_c - p_E,ref) . e_n = depth: the reference is inside
        e_n=tile(e_n),
        p_E_ref=tile(p_e),
    )


@pytest.mark.parametrize(("depth_m", "free_flight"), [(0.01, 0.0), (0.0, 0.5)])
def test_disturbance_model_is_gated_out_where_the_reference_asks_for_contact(
    depth_m, free_flight, vehicle, controller, model, w_hover
):
    """In contact the estimate is the contact force the OCP already has (4-9, 4-6): the disturbance
    is (1 - i_c) (F_hat - F_ref,0) and (1 - i_c) (M_hat - p_E x R^T F_ref,0), i_c of 4-8 (w_t = 1 cm:
    1 for the reference 1 cm inside the surface, 0.5 on it)."""
    ref = contact_ref(model, controller.contact.transition_width_m, depth_m)
    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    # the reference as it is: surface tracking would hold its force back (no contact is felt)
    untracked = dataclasses.replace(
        controller, surface_tracking=dataclasses.replace(controller.surface_tracking, enabled=False)
    )
    scheme = Scheme("nmpc-ff", vehicle, untracked, nmpc, lambda t: ref, disturbance_model=True)
    inp = pushed_input(vehicle, w_hover)
    run(scheme, inp, 6)
    sent = nmpc.calls[-1][1]
    w = scheme.wrench
    F0 = ref.F_ref[0]
    p_e, _ = model.ee_pose(inp.q)  # independent of the scheme's inline arm kinematics
    R = quat_to_rot_np(inp.q[3:7])
    M_known = np.cross(R.T @ (p_e - inp.q[0:3]), R.T @ F0)
    np.testing.assert_allclose(sent.F_dist, free_flight * (w.force_world_n - F0), atol=1e-12)
    np.testing.assert_allclose(sent.M_dist, free_flight * (w.moment_body_nm - M_known), atol=1e-12)
    np.testing.assert_allclose(sent.F_hat, w.force_world_n, atol=1e-12)  # the force cost keeps it
    if free_flight == 0.0:
        np.testing.assert_array_equal(sent.F_dist, 0.0)


def test_disturbance_model_needs_a_reference_that_can_carry_it(vehicle, controller, w_hover):
    @dataclasses.dataclass
    class OldRef:
        x_ref: np.ndarray
        F_hat: np.ndarray = dataclasses.field(default_factory=lambda: np.zeros(3))

    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    scheme = Scheme(
        "nmpc-ff", vehicle, controller, nmpc, lambda t: OldRef(np.zeros(17)), disturbance_model=True
    )
    with pytest.raises(TypeError, match="F_dist"):
        scheme.tick(0.0, hover_input(vehicle, w_hover))


def test_the_variant_is_passed_whole_and_the_kind_parsed_once(vehicle, controller, w_hover):
    v = SchemeVariant(coupling="decoupled", joint_command="pd_reference", schedule=PlanSchedule(True, 2))
    nmpc = StandInNmpc(np.r_[w_hover, ETA])
    scheme = Scheme("nmpc-ff-cindi", vehicle, controller, nmpc, lambda t: Ref(np.zeros(17)), v)
    assert scheme.variant is v and scheme.kind is SchemeKind.NMPC_FF_CINDI and scheme.name == "nmpc-ff-cindi"
    assert (scheme.coupling, scheme.joint_command) == ("decoupled", "pd_reference")
    assert scheme.nmpc_after_command and scheme.nmpc_plan_delay_ticks == 2 and scheme.nmpc_wait_for_plan
    c = scheme.inner.constants
    assert c is scheme.inner_constants and c.kind is scheme.kind and not c.whole_body
    assert not c.position_arm_correction  # the PD set point gets 4-62 as printed
    changed = Scheme(
        "nmpc-ff", vehicle, controller, nmpc, lambda t: Ref(np.zeros(17)), v, coupling="whole-body"
    )
    assert changed.variant == dataclasses.replace(v, coupling="whole-body") and v.coupling == "decoupled"
    assert not changed.consistent_nmpc_state  # only CINDI has a disturbance tilt to take out
