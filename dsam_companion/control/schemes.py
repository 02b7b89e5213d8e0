"""The three control schemes of thesis Chapter 4 behind one transport-free interface.

    scheme = build_scheme("nmpc-ff-cindi", vehicle, controller, reference, coupling="whole-body")
    cmd = scheme.tick(t_s, ControlInput(q=..., v=..., specific_force_body_mps2=..., gyro_body_rad_s=...,
                                        rotor_speeds_rad_s=...))
    cmd.rotor_speeds_rad_s   # (4,) rad/s, to the ESCs
    cmd.joint_positions_rad  # (2,) rad, to the servos

Schemes (``SCHEME_NAMES``):

* ``nmpc-ff`` (4-1): the NMPC's first input, held between solves: rotor speeds u0[0:4], joint
  references u0[4:6].
* ``nmpc-ff-indi`` (4-2): attitude INDI (whole-body 4-41 or decoupled 4-48) tracks the plan's
  angular acceleration; arm PD acceleration 4-37 on the NMPC joint references; thrust = the
  body-z thrust of the NMPC's rotor speeds, G~1[3] u0^2; Newton allocation 4-63 ... 4-70.
* ``nmpc-ff-cindi`` (4-3): position INDI (whole-body 4-50 or decoupled 4-54) -> T_cmd (world) ->
  tilt-prioritised attitude 4-57 ... 4-61 -> w_dot_cmd -> attitude INDI -> allocation, with an
  eta1 correction on the joint goal (below). The thrust asked of the allocation is T_cmd
  projected on the current body z axis (the part the rotors can deliver now; the thesis does not
  say which scalar it takes).

``coupling`` ("whole-body" | "decoupled") switches BOTH INDI layers (the thesis's ablation).

The NMPC's initial state and the eta1 correction of ``nmpc-ff-cindi`` (a documented departure)
------------------------------------------------------------------------------------------------
The position INDI tilts T_cmd against any external force the NMPC does not model (a gust, the
5-1-2 pulses, the thrust mismatch): T_cmd = T_f + M (a_mpc - a_f) = T_nom - F_unk with T_nom the
force the NMPC's model needs for its plan. The thesis then re-solves the NMPC from the measured
state. That state now contains the INDI's extra tilt, which the disturbance-free NMPC model reads
as an acceleration it does not want, so every plan un-tilts (w_dot_mpc of ~20 rad/s^2 against a
2 N push) and the tilt layer's P term and the NMPC's feed-forward settle half way (the "linear
combination" the thesis describes in 5-1-4). Measured on the SITL plant, hover, 2 N for 1 s
along world y: NMPC-FF peak EE error 37.7 cm, CINDI as printed 36.7 cm -- no rejection at all
(with the changes below and the present tuning: 26 cm vs 4.7 cm, see tests/control/test_closed_loop.py).
Hence, with ``consistent_nmpc_state`` (default True), the NMPC plans for the vehicle WITHOUT the
disturbance tilt:

* d = the smallest rotation (body frame) from the direction of T_cmd + F_unk to that of T_cmd,
  with F_unk = M[0:3] a_f,outer - m g_I - T_f,outer - F_ref,0 (the position layer's own
  external-force estimate, whole-body, minus the reference contact force the NMPC already has in
  its dynamics 4-9), times 1 - max i_c (4-8) of the reference over the next
  ``CONTACT_LOOKAHEAD_S`` (free-flight references, which ask no force, never count): in contact the
  force is the task, regulated through the NMPC's force cost 4-6, and the NMPC sees the measured
  state as the thesis prints it (taking the contact force out as well made the approach to the
  vertical wall bounce for 4 s and raised the sliding normal force from 1.11 to 1.33 N);
  first-order low-passed with ``disturbance_tilt_time_constant_s``;
* the NMPC's x0 attitude is q_b (x) exp(-d) (the rest of the measured state is kept);
* the servo goal of joint 1 is eta1_plan - d_y: the arm turns back by the body pitch the NMPC
  does not know about, so the arm's world pitch is the planned one. This replaces 4-62, whose
  acceleration-level form belongs to a PD set point: on a position goal any correction that the
  NMPC does not know about is integrated by the replanning (each plan starts at the measured,
  already corrected joint angle and the correction is added again), which is the runaway seen
  with 4-62 + planned positions (eight_disturbed diverged at the 9 s pulse). To keep the NMPC
  consistent, its x0 gets eta1 + d_y,servo, d_y passed through a first-order lag of
  ``servo_time_constant_s`` (the part of the correction the servo has realised).

``arm_correction=False`` drops the joint correction (and the eta1 shift); the NMPC then corrects
the end-effector direction through its own (slower) arm plan. ``consistent_nmpc_state=False`` is
the thesis as printed: measured x0 and 4-62 on the joint goal. With ``joint_command=
"pd_reference"`` (the literal PD set point) the correction is 4-62 as printed as well.

The NMPC's disturbance model (offset-free NMPC, a documented departure)
-----------------------------------------------------------------------
For the schemes in ``controller.nmpc.disturbance_model_schemes`` (``disturbance_model`` overrides)
every solve gets the wrench estimate 4-4 / 4-5 as the constant base disturbance of the NMPC's
prediction model (:mod:`.nmpc`, "Offset-free disturbance model"), gated out where the reference
asks for contact: F_dist = g (F_hat - F_ref,0), M_dist = g (M_hat - p_E,B x R_IB^T F_ref,0), with
g = 1 - max i_c of the reference over the next ``CONTACT_LOOKAHEAD_S`` (the same free-flight factor
as the disturbance tilt above; 1 for references that ask no force). In contact the force is the
task: the OCP has the reference force in its dynamics (4-9) and the measured one in its force cost
(4-6), and the estimate, mostly that contact force, is not counted a second time. F_hat still
goes to the force cost unchanged. Default (sim.toml, with the measurements): NMPC-FF and
NMPC-FF-INDI; not NMPC-FF-CINDI, whose position INDI already rejects the force (both together
compensate twice).

Known behaviour at hover on the SITL (measured, not a controller bug): successive NMPC plans
alternate slightly (planned angular acceleration +-0.3 / +-0.5 rad/s^2 about body x / y, joint goal
+-2 mrad, rotor speeds +-0.3 rad/s, every scheme). The cause is the servo's 4096-tick encoder: below
one tick (1.5 mrad) the Dynamixel-like loop dithers, the joint and base motion it makes are sampled
by the 100 Hz NMPC at its Nyquist rate, and the plan's joint goal feeds it back. With a 2^22-tick
encoder the alternation vanishes (0.000 rad/s^2 for NMPC-FF, 0.03 for CINDI); on the NMPC's own
model, with or without a 20-40 ms motor lag, there is none. Holding the joint goal fixed reduces it
(0.49 -> 0.12 rad/s^2 about y); converging the SQP (3 iterations per solve) or low-passing the
NMPC's joint rate leave the planned acceleration unchanged.

Arm acceleration of the whole-body attitude INDI: 4-37 with the NMPC's joint reference, i.e. its
PD set point u0[4:6] (4-12), shifted by the correction applied to the servo goal -- not the servo
goal itself, which under ``planned_position`` is a position ahead of the joint by the plan's motion
(and ``servo_lead_s``), not by eta_ddot/k_p. (Measured, nominal eight: whole-body CINDI EE RMSE 2.6
-> 0.7 cm; 2 N pulse peak 5.5 -> 4.7 cm.)

Joint goal timing: under ``planned_position`` the goal is the plan's joint angle one inner period
plus ``servo_lead_s`` ahead (``build_scheme``: ``SERVO_LEAD_S`` = 40 ms, the position-loop lag of
a Dynamixel-like servo; ``Scheme`` itself: 0).

Multirate (``controller.rates``): ``tick`` is the 500 Hz inner loop, called once per inner
period with strictly increasing ``t_s``. Ticks are counted on the frame clock, k = round((t_s -
t_0) f_inner) with t_0 the first tick after ``reset``, so a caller that skips a frame (the
companion when it is late) keeps the NMPC cadence, the plan ages and the servo-goal times in
time (measured in process, 20 % of the frames skipped, commands one tick late: CINDI / INDI EE
RMSE 1.02 / 2.56 cm with ticks counted per call, 0.70 / 1.21 on the frame clock; 0.65 / 1.26 with
none skipped). The filters and the rotor-speed history still advance per call (see
``CompanionCore.absorb`` for why). The NMPC is solved on the first tick of each NMPC period
(ticks 0, n, 2n, ... when none is skipped; n = inner_rate / nmpc_rate = 5), i.e. at 100 Hz,
with x0 from that tick's state, the
reference ``reference(t_s)`` and the external-force estimate (4-4) written into a copy of the
reference's ``F_hat`` (the NMPC takes it there). By default the solve runs inside the tick and
its result is used in that same tick (no latency is modelled). With ``nmpc_after_command=True``
(the companion runtime: the real-time iteration's feedback/preparation split) the NMPC tick
returns its command from the plan in use and the solve, from that tick's state, runs in
:meth:`Scheme.finish_tick`, which the caller invokes once the command is out; the new plan is
flown from the next tick on, indexed from the tick whose state it started from (one inner
period, 2 ms, later than in-tick). With ``nmpc_plan_delay_ticks`` = d > 1 (the companion: 2)
``finish_tick`` only starts the step (:meth:`NmpcFF.start`: inputs and warm start here, the
compiled step on the solver's worker thread, which never takes the GIL) and the plan is
taken at the start of tick k + d, waiting for it if need be (``nmpc_wait_for_plan``, default:
deterministic, lockstep flights repeat exactly). With ``nmpc_wait_for_plan=False`` (the
companion in real time) a step that has not finished by then is taken at the first tick that
finds it done, the old plan flying meanwhile; only the next solve waits for it. So that such a plan is flown as a delay-1 plan would be, its x0 is the state of
tick k predicted d - 1 ticks ahead (:meth:`Scheme._predict_state`), its reference is read at that
time and its age counts from tick k + d - 1. Plain late plans are harmful: measured in process
(0.6 m eight, no rotor-speed synchronisation delay), a plan flown 2 ticks after its solve's tick
raised the CINDI / INDI EE RMSE from 0.34 / 0.67 to 3.4 / 4.0 cm, with the prediction 0.45 / 0.79;
with the sim tuning's 2-tick synchronisation delay (below) and the prediction 0.34 / 0.73.
A caller that never calls
``finish_tick`` gets the solve at the start of the next tick (same plan, same inputs). The very
first solve after ``reset`` always runs in the tick (there is no plan yet). Between solves the plan is held: the virtual inputs are the plan's first-interval
accelerations (x_1 - x_0) / step_s, the attitude reference q_b^r and w^r are the plan's second
state (4-3-3), and the NMPC input u0 is held. The wrench estimate is refreshed on NMPC ticks.

Signals and filters (one :class:`~dsam_companion.estimation.lowpass.FilterBank` at the inner rate):

Every rotor-speed measurement is first held back ``filters.rotor_speed_delay_ticks`` ticks (INDI
synchronisation: the rotor torque must not be newer than the angular acceleration differenced from
the gyro it is compared with; reasons and measurements in ``params/controller/sim.toml``).

* group ``att`` (f_att): rotor speeds -> tau_b,f (4-42); base acceleration (world) -> v_dot_f;
  d/dt gyro -> w_dot_f; d/dt eta_dot -> eta_ddot_f.
* group ``outer`` (f_outer): thrust vector (world) -> T_f,outer; base acceleration (world),
  d/dt gyro, d/dt eta_dot for 4-50/4-54; and for the wrench estimate 4-4/4-5: specific force (B),
  rotor speeds, gyro.
* group ``allo`` (f_allo): rotor speeds -> w_f,allo (4-66).

The base acceleration in the world is a = R_IB f + g_I (f: the accelerometer's specific force,
g_I = [0, 0, -g]); it and the thrust vector R_IB e3 G~1[3] w^2 are rotated to the world per sample
BEFORE filtering, so that a world-fixed disturbance (gravity, wind, contact) comes out of the
filter unchanged while the base rotates, and both sides of 4-50 have the same delay. (4-51 filters
the rotor speeds and then squares; the two agree up to second order in the speed ripple.)

Inputs of :class:`ControlInput`: the estimated state q (9), v (8) as the generalized coordinates
and velocities of the conventions; the bias-corrected accelerometer (specific force, B, m/s^2) and
gyro (B, rad/s); the measured rotor speeds (rad/s). Joint angles and rates are q[7:9] and v[6:8]
(eta_ddot_f is the filtered derivative of v[6:8]); the gyro feeds w_dot_f and the rate term of
4-61, the estimated attitude q[3:7] the attitude error.

Failure handling: the NMPC defines its own fallback (shifted previous solution, then hover) and
reports it (``ok``, ``status``, ``fallback_used``): the scheme uses whatever plan it returns and
passes the flags through in :class:`Diagnostics`. A plan with non-finite numbers or wrong shapes
is rejected (``nmpc_rejected``): the previous plan is kept; if there is none, a hover plan at the
current joint angles (rotor speeds from G~1^-1, zero accelerations) is used. An exception raised
by ``solve`` propagates (a bug, not a solver failure).
"""

from __future__ import annotations

import collections
import dataclasses
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..config.controller import ControllerParams
from ..config.vehicle import VehicleParams
from ..estimation.lowpass import FilterBank, FilterGroup
from ..estimation.wrench import WrenchEstimate
from ..model.rotors import rotor_maps
from ..model.state import NX, X_ETA, X_ETA_DOT, X_OMEGA, X_POS, X_QUAT, X_VEL, x_from_qv
from .allocation import AllocationResult, NewtonAllocator
from .indi import EndEffectorOffsetBody, VirtualInputs, virtual_inputs_from_plan
from .inner import InnerStep
from .tilt import (
    TiltPrioritizedAttitude,
    quat_from_rotvec,
    quat_mul,
    quat_to_rot,
)

SCHEME_NAMES = ("nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi")
CONTACT_LOOKAHEAD_S = (
    0.5  # cindi: contact expected within this time counts as contact (see _contact_indicator_now)
)
SERVO_LEAD_S = 0.04
"""build_scheme's default servo lead: the joint goal is the plan's position this far ahead (plus one
inner period). A Dynamixel-like position servo follows its goal about one position-loop time
constant late (the SITL's: 1/25 s); fed the plan's current position it runs 40 ms behind the plan,
and the NMPC, whose arm model 4-13 knows nothing of that, replans around an arm that is always
late. Measured (SITL, eight_disturbed, Q_eta_ddot as in params/controller/sim.toml): EE RMSE
NMPC-FF 22.9 -> 6.0 cm, NMPC-FF-CINDI 7.9 -> 3.2 cm, EE direction RMSE 11 -> 1.4 deg (0 vs 40 ms);
30 and 60 ms give the same within 0.3 cm. ``Scheme`` itself defaults to no lead."""
JOINT_COMMANDS = ("planned_position", "pd_reference")
COUPLINGS = ("whole-body", "decoupled")


class NmpcSolver(Protocol):
    """What a scheme needs of the NMPC (``dsam_companion.control.nmpc.NmpcFF`` provides it)."""

    def solve(self, x0: np.ndarray, ref: Any) -> Any:
        """x0 (17,), ref an NmpcReference whose ``F_hat`` is the external-force estimate (world) ->
        an object with ``u0`` (6,), ``x_traj`` (N+1, 17), ``ok``, ``status``, ``status_str``,
        ``fallback_used``."""
        ...


ReferenceProvider = Callable[[float], Any]
"""reference(t_s) -> NmpcReference: a dataclass with an ``F_hat`` field (the scheme replaces it with
its own estimate 4-4 on a copy; the provider's object is not changed)."""


# ------------------------------------------------------------------------------------------------
# Interface types
# ------------------------------------------------------------------------------------------------
def _vec(name: str, x, n: int) -> np.ndarray:
    if type(x) is np.ndarray and x.dtype == np.float64 and x.shape == (n,):
        return x  # the common case, without a conversion
    a = np.asarray(x, dtype=float)
    if a.shape != (n,):
        raise ValueError(f"ControlInput.{name} must have shape ({n},), got {a.shape}")
    return a


@dataclass(slots=True)
class ControlInput:
    """One inner-loop sample of what the controller knows (see the module doc for frames)."""

    q: np.ndarray  # (9,) [p_b world m, q_IB wxyz, eta rad]
    v: np.ndarray  # (8,) [v_b world m/s, omega_b body rad/s, eta_dot rad/s]
    specific_force_body_mps2: np.ndarray  # (3,) bias-corrected accelerometer, B
    gyro_body_rad_s: np.ndarray  # (3,) bias-corrected gyro, B
    rotor_speeds_rad_s: np.ndarray  # (4,) measured

    def __post_init__(self):
        self.q = q = _vec("q", self.q, 9)
        self.v = v = _vec("v", self.v, 8)
        self.specific_force_body_mps2 = f = _vec("specific_force_body_mps2", self.specific_force_body_mps2, 3)
        self.gyro_body_rad_s = g = _vec("gyro_body_rad_s", self.gyro_body_rad_s, 3)
        self.rotor_speeds_rad_s = w = _vec("rotor_speeds_rad_s", self.rotor_speeds_rad_s, 4)
        if not np.isfinite(np.concatenate((q, v, f, g, w))).all():
            for name, a in (("q", q), ("v", v), ("specific_force_body_mps2", f), ("gyro_body_rad_s", g)):
                if not np.isfinite(a).all():
                    raise ValueError(f"ControlInput.{name} must be finite, got {a}")
            raise ValueError(f"ControlInput.rotor_speeds_rad_s must be finite, got {w}")
        qw, qx, qy, qz = q[3:7].tolist()
        nq = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
        if abs(nq - 1.0) > 1e-3:
            raise ValueError(f"ControlInput.q[3:7] must be a unit quaternion (|q| = {nq:.6f})")

    def nmpc_state(self) -> np.ndarray:
        """x0 of the NMPC (4-11): [p_b, v_b, q_b, omega_b, eta, eta_dot] (17,)."""
        return x_from_qv(self.q, self.v)


@dataclass(slots=True)
class Diagnostics:
    tick: int  # inner tick index (0, 1, ...)
    nmpc_solved: bool  # the NMPC was solved in this tick
    nmpc_ok: bool  # of the plan in use
    nmpc_status: Any  # the plan's ``status_str`` (or ``status``)
    nmpc_fallback_used: Any  # the plan's ``fallback_used`` (None, "shifted", "hover", ...)
    nmpc_rejected: bool  # the scheme rejected the last returned plan (non-finite / bad shape)
    plan_age_ticks: int  # inner ticks since the plan in use was returned
    n_nmpc_solves: int
    wrench: WrenchEstimate  # 4-4 / 4-5, updated at every NMPC tick
    virtual_inputs: VirtualInputs
    allocation: AllocationResult | None  # None for nmpc-ff
    torque_cmd_body_nm: np.ndarray | None  # tau_b asked of the allocation
    thrust_cmd_n: float | None  # body-z thrust asked of the allocation
    omega_dot_cmd_body: np.ndarray | None  # the attitude INDI's virtual input
    thrust_cmd_world_n: np.ndarray | None  # T_cmd of the position INDI (cindi only)
    q_desired: np.ndarray | None  # tilt layer's q_d (cindi only)
    rotor_saturated: np.ndarray  # (4,) bool
    joint_saturated: np.ndarray  # (2,) bool: joint reference clipped to the joint limits
    disturbance_tilt_body_rad: np.ndarray | None = None  # (3,) taken out of the NMPC's x0 (cindi)
    nmpc_disturbance_wrench: np.ndarray | None = None  # (6,) [F_dist world N; M_dist B N m] in the NMPC


@dataclass(slots=True)
class Command:
    t_s: float
    rotor_speeds_rad_s: np.ndarray  # (4,)
    joint_positions_rad: np.ndarray  # (2,)
    diagnostics: Diagnostics


@dataclass(frozen=True)
class _HoverPlan:
    """Stand-in plan when the NMPC gave nothing usable and there is no previous plan."""

    u0: np.ndarray
    x_traj: np.ndarray
    ok: bool = False
    status: int = -1
    status_str: str = "scheme_hover"
    fallback_used: str = "scheme_hover"


# ------------------------------------------------------------------------------------------------
# The scheme
# ------------------------------------------------------------------------------------------------
class Scheme:
    """One of ``SCHEME_NAMES`` for one vehicle (see the module doc). Not thread-safe."""

    def __init__(
        self,
        name: str,
        vehicle: VehicleParams,
        controller: ControllerParams,
        nmpc: NmpcSolver,
        reference: ReferenceProvider,
        *,
        coupling: str = "whole-body",
        arm_correction: bool = True,
        joint_command: str = "planned_position",
        consistent_nmpc_state: bool = True,
        disturbance_tilt_time_constant_s: float = 0.05,
        servo_time_constant_s: float = 0.05,
        servo_lead_s: float = 0.0,
        nmpc_after_command: bool = False,
        nmpc_plan_delay_ticks: int = 1,
        nmpc_wait_for_plan: bool = True,
        disturbance_model: bool | None = None,
    ):
        if name not in SCHEME_NAMES:
            raise ValueError(f"unknown scheme {name!r}; choose one of {list(SCHEME_NAMES)}")
        if coupling not in COUPLINGS:
            raise ValueError(f"unknown coupling {coupling!r}; choose one of {list(COUPLINGS)}")
        if not callable(getattr(nmpc, "solve", None)):
            raise TypeError("nmpc must have a solve(x0, ref, f_hat_world) method")
        if not callable(reference):
            raise TypeError("reference must be a callable reference(t_s) -> NmpcReference")
        self.name = name
        self.coupling = coupling
        self.whole_body = coupling == "whole-body"
        self.arm_correction = bool(arm_correction)
        self.consistent_nmpc_state = bool(consistent_nmpc_state) and name == "nmpc-ff-cindi"
        # the eta1 correction on a position goal (needs the consistent state, else 4-62 as printed)
        self._position_arm_correction = (
            self.arm_correction and self.consistent_nmpc_state and joint_command == "planned_position"
        )
        self._servo_alpha = 1.0 - math.exp(
            -1.0 / (controller.rates.inner_rate_hz * max(float(servo_time_constant_s), 1e-9))
        )
        self._dist_alpha = 1.0 - math.exp(
            -1.0 / (controller.rates.inner_rate_hz * max(float(disturbance_tilt_time_constant_s), 1e-9))
        )
        if joint_command not in JOINT_COMMANDS:
            raise ValueError(f"unknown joint_command {joint_command!r}; choose one of {list(JOINT_COMMANDS)}")
        self.joint_command = joint_command
        if not 0.0 <= servo_lead_s < controller.nmpc.step_s * (controller.nmpc.horizon_steps - 1):
            raise ValueError(
                f"servo_lead_s must be in [0, {controller.nmpc.step_s} * (N - 1)), got {servo_lead_s}"
            )
        self.servo_lead_s = float(servo_lead_s)
        self.nmpc_after_command = bool(nmpc_after_command)
        n_nmpc = controller.rates.inner_ticks_per_nmpc
        if not (isinstance(nmpc_plan_delay_ticks, int) and 1 <= nmpc_plan_delay_ticks <= n_nmpc):
            raise ValueError(
                f"nmpc_plan_delay_ticks must be an integer in [1, {n_nmpc}], got {nmpc_plan_delay_ticks!r}"
            )
        if nmpc_plan_delay_ticks > 1 and not self.nmpc_after_command:
            raise ValueError("nmpc_plan_delay_ticks > 1 needs nmpc_after_command=True")
        self.nmpc_plan_delay_ticks = nmpc_plan_delay_ticks
        self.nmpc_wait_for_plan = bool(nmpc_wait_for_plan)
        if disturbance_model is None:
            disturbance_model = name in controller.nmpc.disturbance_model_schemes
        self.disturbance_model = bool(disturbance_model)
        self._servo_lead_stages = self.servo_lead_s / controller.nmpc.step_s
        self.vehicle = vehicle
        self.controller = controller
        self.nmpc = nmpc
        self.reference = reference
        self.ticks_per_nmpc = controller.rates.inner_ticks_per_nmpc
        self.inner_rate_hz = controller.rates.inner_rate_hz
        self.step_s = controller.nmpc.step_s
        self._transition_width_m = float(controller.contact.transition_width_m)
        self.kp_arm = controller.arm_model.kp_arm_per_s2
        self.kd_arm = controller.arm_model.kd_arm_per_s
        maps = rotor_maps(vehicle)
        self.G1 = maps.G1
        self.G1_tilde = maps.G1_tilde
        self._G1t_tau = np.ascontiguousarray(maps.G1_tilde[0:3])
        self._G1t_thrust = np.ascontiguousarray(maps.G1_tilde[3])
        self.total_mass_kg = vehicle.total_mass_kg
        self._g_world = np.array([0.0, 0.0, -vehicle.gravity_mps2])
        self._joint_min = np.asarray(vehicle.arm.joint_min_rad, dtype=float)
        self._joint_max = np.asarray(vehicle.arm.joint_max_rad, dtype=float)
        self._speed_min = vehicle.rotors.speed_min_rad_s
        self._speed_max = vehicle.rotors.speed_max_rad_s
        self._p_be_body = EndEffectorOffsetBody(vehicle)  # base CoG -> EE, body (m)
        self.allocator = NewtonAllocator.from_params(vehicle, controller.allocation)
        self.tilt = TiltPrioritizedAttitude(controller.attitude)
        fp = controller.filters
        self.filters = FilterBank(
            self.inner_rate_hz,
            [
                FilterGroup(
                    "att",
                    fp.f_att_cutoff,
                    values={"omega_p": 4, "acc_world": 3},
                    rates={"gyro": 3, "eta_dot": 2},
                ),
                FilterGroup(
                    "outer",
                    fp.f_outer_cutoff,
                    values={"thrust_world": 3, "acc_world": 3, "specific_force": 3, "omega_p": 4, "gyro": 3},
                    rates={"gyro": 3, "eta_dot": 2},
                ),
                FilterGroup("allo", fp.f_allo_cutoff, values={"omega_p": 4}),
            ],
        )
        self.inner = InnerStep(self)  # filters, laws and allocation, compiled (every tick)
        self._in_slices = self.inner.inp.slices
        self.reset()

    # -- state -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget time, filters and plan (the next tick solves the NMPC and restarts the filters)."""
        self.n_ticks = 0
        self._t0_s = None
        self._last_solve_k = None
        self.n_nmpc_solves = 0
        self._last_t_s = -math.inf
        self.inner.reset()
        self.plan = None
        self._plan_tick = 0
        self._vi = VirtualInputs(np.zeros(3), np.zeros(3), np.zeros(2))
        self._rejected = False
        self._wrench = WrenchEstimate(-math.inf, np.zeros(3), np.zeros(3))
        self._dist_tilt = np.zeros(3)  # low-passed disturbance tilt (B, rad)
        self._arm_shift = 0.0  # the part of the eta1 correction the servo has realised (rad)
        self._F_known = np.zeros(3)
        self._free_flight = 1.0
        self._dist_wrench = np.zeros(6)  # [F_dist (world, N); M_dist (B, N m)] of the last solve
        self._pending = None  # (t_s, ControlInput, wrench estimate, tick) of a deferred solve
        self._w_hist = collections.deque(maxlen=self.controller.filters.rotor_speed_delay_ticks + 1)
        job = getattr(self, "_job", None)
        if job is not None:  # a background solve in flight: let it end, drop its plan
            job[0]()
        self._job = None  # (result(), done(), tick, x0) of a solve whose plan is not flown yet

    @property
    def wrench(self) -> WrenchEstimate:
        return self._wrench

    # -- helpers ---------------------------------------------------------------------------------
    def _hover_plan(self, x0: np.ndarray) -> _HoverPlan:
        from ..model.model import DSAMModel  # only on this rare path

        try:
            w = DSAMModel(self.vehicle).hover_rotor_speeds(x0[X_ETA])
        except ValueError:
            w = np.full(4, 0.5 * (self._speed_min + self._speed_max))
        u0 = np.concatenate([w, x0[X_ETA]])
        n = self.controller.nmpc.horizon_steps
        return _HoverPlan(u0=u0, x_traj=np.tile(x0, (n + 1, 1)))

    @staticmethod
    def _plan_usable(sol: Any) -> bool:
        try:
            u0 = np.asarray(sol.u0, dtype=float)
            x = np.asarray(sol.x_traj, dtype=float)
        except (AttributeError, TypeError, ValueError):
            return False
        return (
            u0.shape == (6,)
            and x.ndim == 2
            and x.shape[0] >= 2
            and x.shape[1] == NX
            and bool(np.isfinite(u0).all())
            and bool(np.isfinite(x).all())
        )

    def _update_wrench(self, t_s: float, wrench: np.ndarray) -> None:
        """Take the inner step's wrench estimate 4-4 / 4-5 ([F_ext world; M_ext body])."""
        self._wrench = WrenchEstimate(t_s, wrench[0:3].copy(), wrench[3:6].copy())

    def nmpc_initial_state(self, inp: ControlInput) -> np.ndarray:
        """x0 given to the NMPC: the measured state; for ``nmpc-ff-cindi`` with
        ``consistent_nmpc_state`` the disturbance tilt d of the position INDI taken out (module
        doc): q_b -> q_b (x) exp(-d), eta1 -> eta1 + d_y."""
        x0 = inp.nmpc_state()
        if self.consistent_nmpc_state:
            d = self._dist_tilt
            if d.any():
                x0[X_QUAT] = quat_mul(x0[X_QUAT], quat_from_rotvec(-d))
            if self._position_arm_correction:
                x0[X_ETA.start] += self._arm_shift
        return x0

    def _contact_indicator_now(self, ref: Any) -> float:
        """The largest i_c (4-8) of the reference over the next ``CONTACT_LOOKAHEAD_S`` (contact is
        expected now or soon: the end effector may touch before the reference does); 0 when the
        reference asks no contact force over its horizon (free flight: the 'surface' of such a
        reference is a placeholder)."""
        try:
            F_ref = np.asarray(ref.F_ref, dtype=float)
            if not np.any(F_ref):
                return 0.0
            n = max(1, min(len(F_ref), int(round(CONTACT_LOOKAHEAD_S / self.step_s)) + 1))
            p_c = np.asarray(ref.p_c[:n], dtype=float)
            e_n = np.asarray(ref.e_n[:n], dtype=float)
            p_e = np.asarray(ref.p_E_ref[:n], dtype=float)
        except (AttributeError, IndexError, TypeError, ValueError):
            return 0.0
        d = float(np.max(np.einsum("ij,ij->i", p_c - p_e, e_n)))
        w = self._transition_width_m
        if d <= -0.5 * w:
            return 0.0
        if d >= 0.5 * w:
            return 1.0
        return 0.5 * (1.0 - math.cos(math.pi * (d + 0.5 * w) / w))

    def _nmpc_disturbance(self, inp: ControlInput) -> tuple[np.ndarray, np.ndarray]:
        """The disturbance wrench of the offset-free NMPC model (module doc):
        F_dist = g (F_hat - F_ref,0), M_dist = g (M_hat - p_E,B x R_IB^T F_ref,0), with g = 1 - i_c
        (``_free_flight``, set by the solve) and F_hat, M_hat the wrench estimate 4-4 / 4-5."""
        g = self._free_flight
        F_known = self._F_known
        M_known = np.zeros(3)
        if g > 0.0 and F_known.any():  # the moment about the base of the force the NMPC already has
            R = quat_to_rot(inp.q[3:7])
            M_known = np.cross(self._p_be_body(inp.q), R.T @ F_known)
        F_dist = g * (self._wrench.force_world_n - F_known)
        M_dist = g * (self._wrench.moment_body_nm - M_known)
        self._dist_wrench = np.concatenate((F_dist, M_dist))
        return F_dist, M_dist

    @property
    def has_deferred_solve(self) -> bool:
        """The last tick deferred its NMPC solve to :meth:`finish_tick`."""
        return self._pending is not None

    def finish_tick(self) -> bool:
        """Run the NMPC solve deferred by the last tick (``nmpc_after_command``); returns whether
        there was one. Its plan is flown from ``nmpc_plan_delay_ticks`` ticks after that tick
        (with a delay > 1 the solve is only started here and runs in the background)."""
        pending, self._pending = self._pending, None
        if pending is None:
            return False
        t_s, inp, wrench, k = pending
        self._update_wrench(t_s, wrench)
        self._solve_nmpc(t_s, inp, k)
        return True

    def _adopt_job(self) -> None:
        """Fly the background solve's plan (waiting for it if it is still running)."""
        result, _, tick, x0 = self._job
        self._job = None
        self._adopt(result(), tick, x0)

    def _predict_state(self, x: np.ndarray, dt_s: float) -> np.ndarray:
        """x (17,) advanced by ``dt_s`` with the accelerations the inner loops are making the
        vehicle follow: the plan's angular acceleration where an attitude INDI tracks it (both
        INDI schemes), its base acceleration where the position INDI tracks it (CINDI); every
        other rate held (the servo-driven joints, NMPC-FF's base). Attitude on SO(3). Measured,
        in-process, plans flown two ticks after their solve's tick: predicting with the plan's
        joint acceleration (a position servo does not follow the PD model) or with NMPC-FF-INDI's
        base acceleration (no loop tracks it) made the EE error worse than holding those rates."""
        h = 0.5 * dt_s * dt_s
        vi = self._vi
        out = x.copy()
        out[X_POS] += dt_s * x[X_VEL]
        out[X_ETA] += dt_s * x[X_ETA_DOT]
        if self.name == "nmpc-ff-cindi":
            out[X_POS] += h * vi.v_dot_world
            out[X_VEL] += dt_s * vi.v_dot_world
        if self.name == "nmpc-ff":
            out[X_QUAT] = quat_mul(x[X_QUAT], quat_from_rotvec(dt_s * x[X_OMEGA]))
        else:
            out[X_QUAT] = quat_mul(x[X_QUAT], quat_from_rotvec(dt_s * x[X_OMEGA] + h * vi.omega_dot_body))
            out[X_OMEGA] += dt_s * vi.omega_dot_body
        return out

    def _solve_nmpc(self, t_s: float, inp: ControlInput, tick: int | None = None) -> None:
        x0 = self.nmpc_initial_state(inp)
        lead = self.nmpc_plan_delay_ticks - 1 if tick is not None else 0
        if lead:  # a plan first flown at tick + delay starts one tick before that (as with delay 1)
            dt = lead / self.inner_rate_hz
            x0 = self._predict_state(x0, dt)
            t_s += dt
            tick += lead
        ref = self.reference(t_s)
        if not (dataclasses.is_dataclass(ref) and hasattr(ref, "F_hat")):
            raise TypeError(
                f"reference(t_s) must return an NmpcReference (with F_hat), got {type(ref).__name__}"
            )
        F_ref = getattr(ref, "F_ref", None)
        self._F_known = np.asarray(F_ref[0], dtype=float) if F_ref is not None else np.zeros(3)
        self._free_flight = 1.0 - self._contact_indicator_now(ref)
        F_hat = self._wrench.force_world_n.copy()
        if self.disturbance_model:
            F_dist, M_dist = self._nmpc_disturbance(inp)
            if not all(hasattr(ref, n) for n in ("F_dist", "M_dist")):
                raise TypeError(
                    f"{self.name} with the disturbance model needs a reference with F_dist and M_dist "
                    f"(an NmpcReference), got {type(ref).__name__}"
                )
            ref = dataclasses.replace(ref, F_hat=F_hat, F_dist=F_dist, M_dist=M_dist)
        else:
            ref = dataclasses.replace(ref, F_hat=F_hat)
        if lead:  # deferred: flown from tick + 1 (= the solve's tick + delay)
            if self._job is not None:  # (frames were skipped: the last plan is not flown yet)
                self._adopt_job()
            start = getattr(self.nmpc, "start", None)
            if callable(start):  # in the background (NmpcFF.start)
                job = start(x0, ref)
                self._job = (job.result, job.done, tick, x0)
            else:
                sol = self.nmpc.solve(x0, ref)
                self._job = (lambda: sol, lambda: True, tick, x0)
            return
        self._adopt(self.nmpc.solve(x0, ref), self._last_solve_k if tick is None else tick, x0)

    def _adopt(self, sol: Any, tick: int, x0: np.ndarray) -> None:
        self.n_nmpc_solves += 1
        if self._plan_usable(sol):
            self._rejected = False
            self._use_plan(sol, tick)
        else:
            self._rejected = True
            if self.plan is None:
                self._use_plan(self._hover_plan(x0), tick)

    def _use_plan(self, plan: Any, tick: int) -> None:
        x = np.asarray(plan.x_traj, dtype=float)
        self.plan = plan
        self._plan_tick = tick  # the tick whose state the plan starts from
        self._vi = virtual_inputs_from_plan(x, self.step_s)
        self._u0 = np.array(plan.u0, dtype=float)
        self._q_ref = x[1, X_QUAT].copy()  # q_b^r, omega_b^r: the plan's second state (4-3-3)
        self._w_ref = x[1, X_OMEGA].copy()
        w2 = self._u0[0:4] * self._u0[0:4]
        self._thrust_plan = float(self._G1t_thrust @ w2)
        a, sl = self.inner.inputs, self._in_slices  # the plan's part of the inner step's inputs
        vi = self._vi
        a[sl["v_dot_mpc"]] = vi.v_dot_world
        a[sl["omega_dot_mpc"]] = vi.omega_dot_body
        a[sl["eta_ddot_mpc"]] = vi.eta_ddot
        a[sl["q_ref"]] = self._q_ref
        a[sl["omega_ref"]] = self._w_ref
        a[sl["u0"]] = self._u0
        a[sl["thrust_plan"]] = self._thrust_plan

    def _servo_goal(self, plan, u0: np.ndarray, k: int) -> np.ndarray:
        """The position goal for the joint servos. ``pd_reference``: the NMPC's input eta_r, the
        set point of its PD arm model 4-13 (literal thesis). ``planned_position``: the joint angle
        the plan predicts one inner period plus ``servo_lead_s`` ahead, interpolated along the
        plan's states (the lead makes a servo that lags its goal by about that time follow the
        plan on time). A position
        servo that is not the PD model turns eta_r's lead (eta_r - eta = (eta_ddot + kd eta_dot)/kp)
        into velocity, which the NMPC then chases: with a Dynamixel-like servo the arm runs away
        (see the README); the planned position has no such lead."""
        if self.joint_command == "pd_reference":
            return u0[4:6]
        x = getattr(plan, "x_traj", None)
        if x is None or len(x) < 2:
            return u0[4:6]
        a = ((k - self._plan_tick) + 1) / (self.inner_rate_hz * self.step_s) + self._servo_lead_stages
        i = min(int(a), len(x) - 2)
        a = min(a - i, 1.0)
        return (1.0 - a) * x[i, X_ETA] + a * x[i + 1, X_ETA]

    def _inner_step(self, inp: ControlInput, w_meas: np.ndarray, k: int, *, commit: bool = True) -> dict:
        """The compiled numeric step (:mod:`.inner`) on this tick's inputs and the plan in use;
        ``commit=False`` leaves the filters where they are. Returns the outputs by name."""
        st = self.inner
        a, sl = st.inputs, self._in_slices
        a[sl["q"]] = inp.q
        a[sl["v"]] = inp.v
        a[sl["specific_force"]] = inp.specific_force_body_mps2
        a[sl["gyro"]] = inp.gyro_body_rad_s
        a[sl["omega_p"]] = w_meas
        if self.plan is not None:
            a[sl["eta_servo"]] = self._servo_goal(self.plan, self._u0, k)
        a[sl["dist_tilt"]] = self._dist_tilt
        a[sl["arm_shift"]] = self._arm_shift
        a[sl["free_flight"]] = self._free_flight
        a[sl["F_known"]] = self._F_known
        return st.out.split(st(commit=commit))

    # -- the tick --------------------------------------------------------------------------------
    def tick(self, t_s: float, inp: ControlInput) -> Command:
        """One inner-loop period: filters, (every n-th tick) NMPC, inner laws, allocation."""
        t_s = float(t_s)
        if not math.isfinite(t_s) or t_s <= self._last_t_s:
            raise ValueError(
                f"tick times must be finite and strictly increasing (got {t_s} after {self._last_t_s})"
            )
        if not isinstance(inp, ControlInput):
            raise TypeError(f"tick needs a ControlInput, got {type(inp).__name__}")
        if self._pending is not None:  # the caller did not call finish_tick after the last tick
            self.finish_tick()
        if self._t0_s is None:
            self._t0_s = t_s
        k = int(round((t_s - self._t0_s) * self.inner_rate_hz))  # the frame clock
        job = self._job
        if job is not None and k > job[2] and (self.nmpc_wait_for_plan or job[1]()):
            self._adopt_job()
        w_hist = self._w_hist  # rotor speeds held back by filters.rotor_speed_delay_ticks
        w_hist.append(inp.rotor_speeds_rad_s)
        n = self.ticks_per_nmpc
        solve_now = self._last_solve_k is None or k // n > self._last_solve_k // n
        defer = solve_now and self.nmpc_after_command and self.plan is not None
        if solve_now:
            self._last_solve_k = k
            if not defer:  # the solve in the tick: the wrench from this tick's filter outputs
                o = self._inner_step(inp, w_hist[0], k, commit=False)
                self._update_wrench(t_s, o["wrench"])
                self._solve_nmpc(t_s, inp)
        plan = self.plan
        o = self._inner_step(inp, w_hist[0], k)
        if defer:
            self._pending = (t_s, inp, o["wrench"], k)  # solved by finish_tick, flown from k + 1
        vi = self._vi
        alloc = None
        tau_cmd = thrust_cmd = wdot_cmd = T_cmd = q_d = None
        if self.name != "nmpc-ff":
            alloc = self.allocator.unpack(o["allocation"])
            tau_cmd, thrust_cmd, wdot_cmd = o["torque_cmd"], float(o["thrust_cmd"][0]), o["omega_dot_cmd"]
            if self.name == "nmpc-ff-cindi":
                T_cmd, q_d = o["T_cmd"], o["q_d"]
        if self.consistent_nmpc_state:
            self._dist_tilt = o["dist_tilt"]
            self._arm_shift = float(o["arm_shift"][0])
        rotors, rotor_sat = o["rotors"], o["rotor_saturated"] > 0.5
        joints, joint_sat = o["joints"], o["joint_saturated"] > 0.5

        diag = Diagnostics(
            tick=k,
            nmpc_solved=solve_now,
            nmpc_ok=bool(getattr(plan, "ok", False)),
            nmpc_status=getattr(plan, "status_str", getattr(plan, "status", None)),
            nmpc_fallback_used=getattr(plan, "fallback_used", None),
            nmpc_rejected=self._rejected,
            plan_age_ticks=k - self._plan_tick,
            n_nmpc_solves=self.n_nmpc_solves,
            wrench=self._wrench,
            virtual_inputs=vi,
            allocation=alloc,
            torque_cmd_body_nm=tau_cmd,
            thrust_cmd_n=thrust_cmd,
            omega_dot_cmd_body=wdot_cmd,
            thrust_cmd_world_n=T_cmd,
            q_desired=q_d,
            rotor_saturated=rotor_sat,
            joint_saturated=joint_sat,
            disturbance_tilt_body_rad=self._dist_tilt.copy() if self.consistent_nmpc_state else None,
            nmpc_disturbance_wrench=self._dist_wrench.copy() if self.disturbance_model else None,
        )
        self.n_ticks += 1
        self._last_t_s = t_s
        return Command(t_s, rotors, joints, diag)


def build_scheme(
    name: str,
    vehicle: VehicleParams,
    controller: ControllerParams,
    reference: ReferenceProvider,
    *,
    coupling: str = "whole-body",
    arm_correction: bool = True,
    joint_command: str = "planned_position",
    consistent_nmpc_state: bool = True,
    disturbance_tilt_time_constant_s: float = 0.05,
    servo_time_constant_s: float = 0.05,
    servo_lead_s: float = SERVO_LEAD_S,
    nmpc_after_command: bool = False,
    nmpc_plan_delay_ticks: int = 1,
    nmpc_wait_for_plan: bool = True,
    disturbance_model: bool | None = None,
    nmpc: NmpcSolver | None = None,
    **nmpc_kwargs,
) -> Scheme:
    """A :class:`Scheme`; without ``nmpc``, builds ``NmpcFF(vehicle, controller, **nmpc_kwargs)``."""
    if nmpc is None:
        from .nmpc import NmpcFF  # the real NMPC (compiles/loads its cached solver)

        nmpc = NmpcFF(vehicle, controller, **nmpc_kwargs)
    return Scheme(
        name,
        vehicle,
        controller,
        nmpc,
        reference,
        coupling=coupling,
        arm_correction=arm_correction,
        joint_command=joint_command,
        consistent_nmpc_state=consistent_nmpc_state,
        disturbance_tilt_time_constant_s=disturbance_tilt_time_constant_s,
        servo_time_constant_s=servo_time_constant_s,
        servo_lead_s=servo_lead_s,
        nmpc_after_command=nmpc_after_command,
        nmpc_plan_delay_ticks=nmpc_plan_delay_ticks,
        nmpc_wait_for_plan=nmpc_wait_for_plan,
        disturbance_model=disturbance_model,
    )
