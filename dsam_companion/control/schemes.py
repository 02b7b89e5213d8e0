"""The three control schemes of thesis Chapter 4 behind one transport-free interface.

    scheme = build_scheme("nmpc-ff-cindi", vehicle, controller, reference, SchemeVariant())
    cmd = scheme.tick(t_s, ControlInput(q=..., v=..., specific_force_body_mps2=..., gyro_body_rad_s=...,
                                        rotor_speeds_rad_s=...))
    cmd.rotor_speeds_rad_s   # (4,) rad/s, to the ESCs
    cmd.joint_positions_rad  # (2,) rad, to the servos

Schemes (:class:`SchemeKind`, named as in ``SCHEME_NAMES``):

* ``nmpc-ff`` (4-1): the NMPC's first input, held between solves: rotor speeds u0[0:4], joint
  references u0[4:6]. The reference scheme, without inner loops.
* ``nmpc-ff-indi`` (4-2): attitude INDI (whole-body 4-41 or decoupled 4-48) tracks the plan's
  angular acceleration; arm PD acceleration 4-37 on the NMPC joint references; thrust = the
  body-z thrust of the NMPC's rotor speeds, G~1[3] u0^2; Newton allocation 4-63 ... 4-70.
* ``nmpc-ff-cindi`` (4-3): position INDI (whole-body 4-50 or decoupled 4-54) -> T_cmd (world) ->
  tilt-prioritised attitude 4-57 ... 4-61 -> w_dot_cmd -> attitude INDI -> allocation, with a
  correction of joint 1 for the tilt the position INDI adds. The thrust asked of the allocation is
  T_cmd projected on the current body z axis (the part the rotors can deliver now). It rejects
  external forces the NMPC does not model best.

The variant of a scheme (:class:`SchemeVariant`, from an experiment's ``[scheme]`` section or
built directly) selects the INDI coupling ("whole-body" | "decoupled", both layers: the thesis's
ablation), the joint command, the CINDI arm correction and consistent NMPC state, the NMPC's
disturbance model and the plan schedule (:mod:`.schedule`). What differs from the thesis as
printed, and why: ``docs/thesis-deviations.md``; the disturbance handling: :mod:`.disturbance`.

Multirate (``controller.rates``): :meth:`Scheme.tick` is the 500 Hz inner loop, called once per
inner period with strictly increasing ``t_s``; every ``inner_rate / nmpc_rate``-th tick of the
frame clock solves the NMPC (:mod:`.schedule`) with x0 from that tick's state, the reference
``reference(t_s)`` and the external-force estimate (4-4) written into a copy of the reference's
``F_hat``. Between solves the plan is held: the virtual inputs are the plan's first-interval
accelerations (x_1 - x_0) / step_s, the attitude reference q_b^r and w^r are the plan's second
state (4-3-3), and the NMPC input u0 is held. The wrench estimate is refreshed on NMPC ticks.

Joint goal: under ``planned_position`` the plan's joint angle one inner period plus
``servo_lead_s`` ahead (a position servo that lags its goal by about that time then follows the
plan on time); with controller ``[servo_model] goal = "plan_inverse"`` / ``"reference_inverse"``
the goal under which the servos follow the plan's joints / the joint reference the plan was
solved for (:func:`.servo_model.inverse_goal`; a reference faster than the servo follows flies
the plan lead); under ``pd_reference`` the NMPC's eta_r, the set point of its PD arm model 4-13.

Signals and filters (one :class:`~dsam_companion.estimation.lowpass.FilterBank` at the inner rate,
stepped in the compiled inner step, :mod:`.inner`). Every rotor-speed measurement is first held
back ``filters.rotor_speed_delay_ticks`` ticks (INDI synchronisation: the rotor torque must not be
newer than the angular acceleration differenced from the gyro it is compared with).

* group ``att`` (f_att): rotor speeds -> tau_b,f (4-42); base acceleration (world) -> v_dot_f;
  d/dt gyro -> w_dot_f; d/dt eta_dot -> eta_ddot_f.
* group ``outer`` (f_outer): thrust vector (world) -> T_f,outer; base acceleration (world),
  d/dt gyro, d/dt eta_dot for 4-50/4-54; and for the wrench estimate 4-4/4-5: specific force (B),
  rotor speeds, gyro.
* group ``allo`` (f_allo): rotor speeds -> w_f,allo (4-66).

The base acceleration in the world is a = R_IB f + g_I (f: the accelerometer's specific force,
g_I = [0, 0, -g]); it and the thrust vector R_IB e3 G~1[3] w^2 are rotated to the world per sample
BEFORE filtering, so that a world-fixed disturbance (gravity, wind, contact) comes out of the
filter unchanged while the base rotates, and both sides of 4-50 have the same delay.

Inputs of :class:`ControlInput`: the estimated state q (9), v (8) as the generalized coordinates
and velocities of :mod:`dsam_companion.model.state`; the bias-corrected accelerometer (specific
force, B, m/s^2) and gyro (B, rad/s); the measured rotor speeds (rad/s). The gyro feeds w_dot_f
and the rate term of 4-61, the estimated attitude q[3:7] the attitude error.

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
from typing import Any

import numpy as np

from ..config.controller import SCHEME_NAMES, ControllerParams, SchemeKind
from ..config.experiment import COUPLING as COUPLINGS
from ..config.experiment import JOINT_COMMANDS, SERVO_LEAD_S, PlanSchedule, SchemeVariant
from ..config.vehicle import VehicleParams
from ..estimation.lowpass import FilterBank, FilterGroup
from ..estimation.wrench import WrenchEstimate
from ..model.rotors import rotor_maps
from ..model.state import NX, X_ETA, X_ETA_DOT, X_OMEGA, X_QUAT
from .allocation import NewtonAllocator
from .disturbance import CONTACT_LOOKAHEAD_S, DisturbanceHandling
from .indi import EndEffectorOffsetBody, VirtualInputs, virtual_inputs_from_plan
from .inner import InnerConstants, InnerStep
from .schedule import PlanClock, PlanJob, planned_joint_goal, predict_state
from .scheme_io import (
    Command,
    ControlInput,
    Diagnostics,
    NmpcSolver,
    ReferenceProvider,
    _HoverPlan,
)
from .servo_model import ServoModel, inverse_goal
from .surface import SurfaceTracker
from .tilt import TiltPrioritizedAttitude

__all__ = [
    "COUPLINGS",
    "CONTACT_LOOKAHEAD_S",
    "JOINT_COMMANDS",
    "SCHEME_NAMES",
    "SERVO_LEAD_S",
    "Command",
    "ControlInput",
    "Diagnostics",
    "NmpcSolver",
    "PlanSchedule",
    "ReferenceProvider",
    "Scheme",
    "SchemeKind",
    "SchemeVariant",
    "build_scheme",
]


# ------------------------------------------------------------------------------------------------
# The scheme
# ------------------------------------------------------------------------------------------------
def _lag_alpha(rate_hz: float, time_constant_s: float) -> float:
    """Per-sample gain of a first-order lag with ``time_constant_s`` sampled at ``rate_hz``."""
    return 1.0 - math.exp(-1.0 / (rate_hz * max(float(time_constant_s), 1e-9)))


def _filter_bank(controller: ControllerParams) -> FilterBank:
    """The scheme's filters (module doc, "Signals and filters")."""
    fp = controller.filters
    return FilterBank(
        controller.rates.inner_rate_hz,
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


class Scheme:
    """One of ``SCHEME_NAMES`` for one vehicle (see the module doc). Not thread-safe.

    ``variant`` defaults to ``SchemeVariant()``; keyword arguments replace fields of it
    (``Scheme(..., coupling="decoupled")``)."""

    def __init__(
        self,
        name: str | SchemeKind,
        vehicle: VehicleParams,
        controller: ControllerParams,
        nmpc: NmpcSolver,
        reference: ReferenceProvider,
        variant: SchemeVariant | None = None,
        **changes: Any,
    ):
        self.kind = kind = SchemeKind.parse(name)
        variant = SchemeVariant() if variant is None else variant
        self.variant = variant = dataclasses.replace(variant, **changes) if changes else variant
        if not callable(getattr(nmpc, "solve", None)):
            raise TypeError("nmpc must have a solve(x0, ref, f_hat_world) method")
        if not callable(reference):
            raise TypeError("reference must be a callable reference(t_s) -> NmpcReference")
        variant.check(controller)
        self.name = kind.value
        self.vehicle = vehicle
        self.controller = controller
        self.nmpc = nmpc
        self.reference = reference
        self.ticks_per_nmpc = controller.rates.inner_ticks_per_nmpc
        self.inner_rate_hz = controller.rates.inner_rate_hz
        self.step_s = controller.nmpc.step_s
        self.consistent_nmpc_state = variant.consistent_nmpc_state and kind.has_position_indi
        self.disturbance_model = variant.uses_disturbance_model(kind, controller)
        self.kp_arm = controller.arm_model.kp_arm_per_s2
        self.kd_arm = controller.arm_model.kd_arm_per_s
        maps = rotor_maps(vehicle)
        self.G1 = maps.G1
        self.G1_tilde = maps.G1_tilde
        self.total_mass_kg = vehicle.total_mass_kg
        self.allocator = NewtonAllocator.from_params(vehicle, controller.allocation)
        self.tilt = TiltPrioritizedAttitude(controller.attitude)
        self.filters = _filter_bank(controller)
        self.servo_model = (  # the whole-body laws' joint acceleration, the NMPC's joint rate
            ServoModel(controller.servo_model, vehicle)  # (:mod:`.servo_model`)
            if controller.servo_model.arm_acceleration == "servo"
            else None
        )
        self.inner_constants = self._inner_constants()
        self.inner = InnerStep(self.inner_constants)  # filters, laws and allocation, compiled (every tick)
        self._in_slices = self.inner.inp.slices
        self._servo_lead_stages = variant.servo_lead_s / controller.nmpc.step_s
        goal = controller.servo_model.goal  # the joint goal under planned_position (_servo_goal)
        self._servo_inverse = goal != "plan_lead"
        self._servo_goal_from_reference = goal == "reference_inverse"
        self.clock = PlanClock(variant.schedule, self.inner_rate_hz, self.ticks_per_nmpc)
        self.disturbance = DisturbanceHandling(
            consistent_nmpc_state=self.consistent_nmpc_state,
            position_arm_correction=self.inner_constants.position_arm_correction,
            disturbance_model=self.disturbance_model,
            step_s=self.step_s,
            transition_width_m=float(controller.contact.transition_width_m),
            p_be_body=EndEffectorOffsetBody(vehicle),
        )
        self.surface = SurfaceTracker(
            controller.surface_tracking,
            EndEffectorOffsetBody(vehicle),
            self.ticks_per_nmpc / self.inner_rate_hz,
            self.step_s,
        )
        self.reset()

    def _inner_constants(self) -> InnerConstants:
        v, vehicle, maps_G1t = self.variant, self.vehicle, self.G1_tilde
        rate = self.inner_rate_hz
        return InnerConstants(
            kind=self.kind,
            coupling=v.coupling,
            consistent_nmpc_state=self.consistent_nmpc_state,
            arm_correction=v.arm_correction,
            # the eta1 correction on a position goal (needs the consistent state, else 4-62 as printed)
            position_arm_correction=(
                v.arm_correction and self.consistent_nmpc_state and v.joint_command == "planned_position"
            ),
            dist_alpha=_lag_alpha(rate, v.disturbance_tilt_time_constant_s),
            servo_alpha=_lag_alpha(rate, v.servo_time_constant_s),
            kp_arm=self.kp_arm,
            kd_arm=self.kd_arm,
            total_mass_kg=self.total_mass_kg,
            g_world=np.array([0.0, 0.0, -vehicle.gravity_mps2]),
            G1=self.G1,
            G1t_tau=np.ascontiguousarray(maps_G1t[0:3]),
            G1t_thrust=np.ascontiguousarray(maps_G1t[3]),
            speed_min=vehicle.rotors.speed_min_rad_s,
            speed_max=vehicle.rotors.speed_max_rad_s,
            joint_min=np.asarray(vehicle.arm.joint_min_rad, dtype=float),
            joint_max=np.asarray(vehicle.arm.joint_max_rad, dtype=float),
            vehicle=vehicle,
            filters=self.filters,
            tilt=self.tilt,
            allocator=self.allocator,
            servo_model=self.servo_model is not None,
        )

    # -- the variant, by name ---------------------------------------------------------------------
    coupling = property(lambda self: self.variant.coupling)
    whole_body = property(lambda self: self.variant.whole_body)
    arm_correction = property(lambda self: self.variant.arm_correction)
    joint_command = property(lambda self: self.variant.joint_command)
    servo_lead_s = property(lambda self: self.variant.servo_lead_s)
    nmpc_after_command = property(lambda self: self.variant.schedule.after_command)
    nmpc_plan_delay_ticks = property(lambda self: self.variant.schedule.delay_ticks)
    nmpc_wait_for_plan = property(lambda self: self.variant.schedule.wait_for_plan)

    # -- state -----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget time, filters and plan (the next tick solves the NMPC and restarts the filters)."""
        self.n_ticks = 0
        self.n_nmpc_solves = 0
        self._last_t_s = -math.inf
        self.inner.reset()
        self.clock.reset()
        self.disturbance.reset()
        self.surface.reset()
        self.plan = None
        self._vi = VirtualInputs(np.zeros(3), np.zeros(3), np.zeros(2))
        self._rejected = False
        self._wrench = WrenchEstimate(-math.inf, np.zeros(3), np.zeros(3))
        self._w_hist = collections.deque(maxlen=self.controller.filters.rotor_speed_delay_ticks + 1)
        if self.servo_model is not None:
            self.servo_model.reset()
        self._joint_refs: dict[int, np.ndarray | None] = {}  # tick -> x_ref of the solve from that tick
        self._joint_ref = None  # the x_ref of the plan in use

    @property
    def wrench(self) -> WrenchEstimate:
        return self._wrench

    # -- helpers ---------------------------------------------------------------------------------
    def _hover_plan(self, x0: np.ndarray) -> _HoverPlan:
        from ..model.model import DSAMModel  # only on this rare path

        try:
            w = DSAMModel(self.vehicle).hover_rotor_speeds(x0[X_ETA])
        except ValueError:
            c = self.inner_constants
            w = np.full(4, 0.5 * (c.speed_min + c.speed_max))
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
        ``consistent_nmpc_state`` the disturbance tilt d of the position INDI taken out
        (:mod:`.disturbance`): q_b -> q_b (x) exp(-d), eta1 -> eta1 + the realised arm shift.
        With the servo model (controller ``[servo_model] arm_acceleration = "servo"``) the joint
        rates are the model's, not the measured ones (:mod:`.servo_model`: why)."""
        x = inp.nmpc_state()
        servo = self.servo_model
        if servo is not None and servo.initialised:
            x[X_ETA_DOT] = servo.eta_dot
        return self.disturbance.initial_state(x)

    @property
    def has_deferred_solve(self) -> bool:
        """The last tick deferred its NMPC solve to :meth:`finish_tick`."""
        return self.clock.pending is not None

    def finish_tick(self) -> bool:
        """Run the NMPC solve deferred by the last tick (``schedule.after_command``); returns
        whether there was one. Its plan is flown from ``schedule.delay_ticks`` ticks after that
        tick (with a delay > 1 the solve is only started here and runs in the background)."""
        pending, self.clock.pending = self.clock.pending, None
        if pending is None:
            return False
        t_s, inp, wrench, k = pending
        self._update_wrench(t_s, wrench)
        self._solve_nmpc(t_s, inp, k)
        return True

    def _adopt_job(self) -> None:
        """Fly the background solve's plan (waiting for it if it is still running)."""
        job = self.clock.take_job()
        self._adopt(job.result(), job.tick, job.x0)

    def _predict_state(self, x: np.ndarray, dt_s: float) -> np.ndarray:
        """x (17,) advanced by ``dt_s`` as the inner loops make the vehicle follow the plan
        (:func:`.schedule.predict_state`)."""
        return predict_state(self.kind, x, dt_s, self._vi)

    def _solve_nmpc(self, t_s: float, inp: ControlInput, tick: int | None = None) -> None:
        x0 = self.nmpc_initial_state(inp)
        lead = self.clock.lead_ticks(tick is not None)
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
        if self._servo_goal_from_reference:  # the joint references of the plan solved from this tick
            key = self.clock.last_solve_k if tick is None else tick
            x_ref = np.asarray(ref.x_ref, dtype=float)  # None: too fast to follow, the plan's lead instead
            fast = np.max(np.abs(x_ref[:, X_ETA_DOT])) > self.controller.servo_model.followable_rate_rad_s
            self._joint_refs[key] = None if fast else x_ref
        ref = self.surface.adjust(ref, t_s, inp.q, self._wrench.force_world_n)
        self.disturbance.read_reference(ref)
        ref = self.disturbance.nmpc_reference(ref, inp.q, self._wrench, self.name)
        if lead:  # deferred: flown from tick + 1 (= the solve's tick + delay)
            if self.clock.job is not None:  # (frames were skipped: the last plan is not flown yet)
                self._adopt_job()
            start = getattr(self.nmpc, "start", None)
            if callable(start):  # in the background (NmpcFF.start)
                job = start(x0, ref)
                self.clock.job = PlanJob(job.result, job.done, tick, x0)
            else:
                sol = self.nmpc.solve(x0, ref)
                self.clock.job = PlanJob(lambda: sol, lambda: True, tick, x0)
            return
        self._adopt(self.nmpc.solve(x0, ref), self.clock.last_solve_k if tick is None else tick, x0)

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
        self.clock.plan_tick = tick  # the tick whose state the plan starts from
        if self._servo_goal_from_reference:
            refs = self._joint_refs
            self._joint_ref = refs.get(tick)
            for key in [key for key in refs if key <= tick]:
                del refs[key]
        self._vi = virtual_inputs_from_plan(x, self.step_s)
        self._u0 = np.array(plan.u0, dtype=float)
        self._q_ref = x[1, X_QUAT].copy()  # q_b^r, omega_b^r: the plan's second state (4-3-3)
        self._w_ref = x[1, X_OMEGA].copy()
        w2 = self._u0[0:4] * self._u0[0:4]
        self._thrust_plan = float(self.inner_constants.G1t_thrust @ w2)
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
        """The position goal for the joint servos (module doc, "Joint goal"). A position servo
        that is not the PD model turns eta_r's lead (eta_r - eta = (eta_ddot + kd eta_dot)/kp)
        into velocity, which the NMPC then chases; the planned position has no such lead."""
        if self.variant.joint_command == "pd_reference":
            return u0[4:6]
        x = getattr(plan, "x_traj", None)
        if x is None or len(x) < 2:
            return u0[4:6]
        age = k - self.clock.plan_tick
        if self._servo_inverse:  # the goal under which the servos follow the plan / its reference
            ahead_s = (age + 1) / self.inner_rate_hz
            if not self._servo_goal_from_reference:
                return inverse_goal(self.controller.servo_model, x, ahead_s, self.step_s)
            if self._joint_ref is not None:
                return inverse_goal(self.controller.servo_model, self._joint_ref, ahead_s, self.step_s)
        return planned_joint_goal(x, age, self.inner_rate_hz, self.step_s, self._servo_lead_stages)

    def _inner_step(self, inp: ControlInput, w_meas: np.ndarray, k: int, *, commit: bool = True) -> dict:
        """The compiled numeric step (:mod:`.inner`) on this tick's inputs and the plan in use;
        ``commit=False`` leaves the filters where they are. Returns the outputs by name."""
        st, dist = self.inner, self.disturbance
        a, sl = st.inputs, self._in_slices
        a[sl["q"]] = inp.q
        a[sl["v"]] = inp.v
        a[sl["specific_force"]] = inp.specific_force_body_mps2
        a[sl["gyro"]] = inp.gyro_body_rad_s
        a[sl["omega_p"]] = w_meas
        if self.plan is not None:
            a[sl["eta_servo"]] = self._servo_goal(self.plan, self._u0, k)
        a[sl["dist_tilt"]] = dist.dist_tilt
        a[sl["arm_shift"]] = dist.arm_shift
        a[sl["free_flight"]] = dist.free_flight
        a[sl["F_known"]] = dist.F_known
        servo = self.servo_model
        if servo is not None:
            a[sl["eta_ddot_servo"]] = servo.acceleration()
        o = st.out.split(st(commit=commit))
        if commit and servo is not None:  # the goal sent this tick drives the model from now on
            servo.step(o["joints"], inp.q[7:9], inp.v[6:8], 1.0 / self.inner_rate_hz)
        return o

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
        clock = self.clock
        if clock.pending is not None:  # the caller did not call finish_tick after the last tick
            self.finish_tick()
        k = clock.frame_tick(t_s)
        if clock.job_due(k):
            self._adopt_job()
        w_hist = self._w_hist  # rotor speeds held back by filters.rotor_speed_delay_ticks
        w_hist.append(inp.rotor_speeds_rad_s)
        solve_now = clock.solve_due(k)
        defer = clock.defers(solve_now, self.plan is not None)
        if solve_now and not defer:  # the solve in the tick: the wrench from this tick's filter outputs
            o = self._inner_step(inp, w_hist[0], k, commit=False)
            self._update_wrench(t_s, o["wrench"])
            self._solve_nmpc(t_s, inp)
        plan = self.plan
        o = self._inner_step(inp, w_hist[0], k)
        if defer:
            clock.pending = (t_s, inp, o["wrench"], k)  # solved by finish_tick, flown from k + 1
        self.disturbance.take_inner_outputs(o)
        diag = self._diagnostics(k, solve_now, plan, o)
        self.n_ticks += 1
        self._last_t_s = t_s
        return Command(t_s, o["rotors"], o["joints"], diag)

    def _diagnostics(self, k: int, solve_now: bool, plan: Any, o: dict) -> Diagnostics:
        """The tick's :class:`Diagnostics` from the plan it flew and the inner step's outputs."""
        alloc = None
        tau_cmd = thrust_cmd = wdot_cmd = T_cmd = q_d = None
        if self.kind.has_attitude_indi:
            alloc = self.allocator.unpack(o["allocation"])
            tau_cmd, thrust_cmd, wdot_cmd = o["torque_cmd"], float(o["thrust_cmd"][0]), o["omega_dot_cmd"]
            if self.kind.has_position_indi:
                T_cmd, q_d = o["T_cmd"], o["q_d"]
        dist = self.disturbance
        return Diagnostics(
            tick=k,
            nmpc_solved=solve_now,
            nmpc_ok=bool(getattr(plan, "ok", False)),
            nmpc_status=getattr(plan, "status_str", getattr(plan, "status", None)),
            nmpc_fallback_used=getattr(plan, "fallback_used", None),
            nmpc_rejected=self._rejected,
            plan_age_ticks=k - self.clock.plan_tick,
            n_nmpc_solves=self.n_nmpc_solves,
            wrench=self._wrench,
            virtual_inputs=self._vi,
            allocation=alloc,
            torque_cmd_body_nm=tau_cmd,
            thrust_cmd_n=thrust_cmd,
            omega_dot_cmd_body=wdot_cmd,
            thrust_cmd_world_n=T_cmd,
            q_desired=q_d,
            rotor_saturated=o["rotor_saturated"] > 0.5,
            joint_saturated=o["joint_saturated"] > 0.5,
            disturbance_tilt_body_rad=dist.dist_tilt.copy() if self.consistent_nmpc_state else None,
            nmpc_disturbance_wrench=dist.wrench.copy() if self.disturbance_model else None,
        )


def build_scheme(
    name: str | SchemeKind,
    vehicle: VehicleParams,
    controller: ControllerParams,
    reference: ReferenceProvider,
    variant: SchemeVariant | None = None,
    *,
    nmpc: NmpcSolver | None = None,
    **nmpc_kwargs,
) -> Scheme:
    """A :class:`Scheme` of ``variant`` (default ``SchemeVariant()``); without ``nmpc``, builds
    ``NmpcFF(vehicle, controller, force_in_dynamics=..., force_in_cost=..., **nmpc_kwargs)`` with
    the variant's contact-force options."""
    variant = SchemeVariant() if variant is None else variant
    if nmpc is None:
        from .nmpc import NmpcFF  # the real NMPC (compiles/loads its cached solver)

        force = {"force_in_dynamics": variant.force_in_dynamics, "force_in_cost": variant.force_in_cost}
        nmpc = NmpcFF(vehicle, controller, **{**force, **nmpc_kwargs})
    return Scheme(name, vehicle, controller, nmpc, reference, variant)
