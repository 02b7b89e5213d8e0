"""The numeric part of a scheme's 500 Hz tick as one compiled CasADi function.

Per tick :meth:`Scheme.tick <dsam_companion.control.schemes.Scheme.tick>` keeps the bookkeeping
(frame clock, NMPC cadence, plans, the rotor-speed history, the servo goal along the plan) in
Python and hands everything numeric to :class:`InnerStep`: the rotation of the accelerometer and
the thrust vector into the world, the filter bank's step, the mass matrix, the position INDI
(4-50 / 4-54), the tilt-prioritised attitude (4-57 ... 4-61), the disturbance tilt and the arm
correction, the attitude INDI (4-41 / 4-48), the Newton allocation (4-63 ... 4-70), the
clipping to the rotor and joint limits, and the external wrench estimate (4-4 / 4-5, read on NMPC
ticks). The expression is built from the laws' own functions
(:mod:`.indi`, :mod:`.tilt`, :meth:`.allocation.NewtonAllocator.expression`,
:meth:`~dsam_companion.estimation.lowpass.FilterBank.step_expression`,
:func:`dsam_companion.model.dynamics.mass_matrix`): nothing is written twice. Everything the
step depends on besides its inputs (the scheme's kind and variant, gains, limits, the vehicle,
the filter bank, the tilt layer and the allocator) is listed in :class:`InnerConstants`, the
expression's constants; the scheme builds one step for its configuration.

Why: the same laws as a sequence of small numpy calls cost about 0.3 ms per tick on the target
class of machine, most of it Python's per-call overhead; compiled (:class:`~dsam_companion.codegen.FastFunction`)
the step is a few microseconds plus the writing of its inputs and the reading of its outputs.

Inputs and outputs are one flat vector each, laid out by :class:`Layout` (named slices).
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..codegen import FastFunction
from ..config.controller import SchemeKind
from ..config.vehicle import VehicleParams
from ..estimation.lowpass import FilterBank
from ..estimation.wrench import external_force_world, external_moment_body
from ..model import dynamics as dyn
from ..model import so3
from .allocation import PACKED_SIZE as ALLOCATION_PACKED_SIZE
from .allocation import NewtonAllocator
from .indi import (
    arm_pd_acceleration,
    attitude_indi_decoupled,
    attitude_indi_whole_body,
    position_indi_decoupled,
    position_indi_whole_body,
)
from .tilt import TiltPrioritizedAttitude, eta1_correction, tilt_offset_body_expr


class Layout:
    """Named slices of a flat vector, in the order they were added."""

    def __init__(self, fields: list[tuple[str, int]]):
        self.slices: dict[str, slice] = {}
        off = 0
        for name, n in fields:
            self.slices[name] = slice(off, off + n)
            off += n
        self.size = off

    def __getitem__(self, name: str) -> slice:
        return self.slices[name]

    def split(self, v) -> dict:
        return {name: v[s] for name, s in self.slices.items()}


def _clip(x, lo, hi):
    return ca.fmin(ca.fmax(x, ca.DM(lo)), ca.DM(hi))


def _ne(a, b):
    return ca.vertcat(*[a[i] != b[i] for i in range(a.shape[0])])


@dataclass(frozen=True)
class InnerConstants:
    """Every value the inner step is built from besides its inputs (a scheme's
    :attr:`~dsam_companion.control.schemes.Scheme.inner_constants`)."""

    kind: SchemeKind
    coupling: str  # "whole-body" | "decoupled", both INDI layers
    consistent_nmpc_state: bool  # (CINDI) compute the disturbance tilt the NMPC's x0 leaves out
    arm_correction: bool  # (CINDI) correct the joint goal for the position INDI's tilt
    position_arm_correction: bool  # ... on a position goal (else 4-62 as printed)
    dist_alpha: float  # per-tick first-order gain of the disturbance tilt's low pass
    servo_alpha: float  # per-tick first-order gain of the realised arm shift
    kp_arm: float  # 4-13 / 4-37 (1/s^2)
    kd_arm: float  # (1/s)
    total_mass_kg: float
    g_world: np.ndarray  # (3,) [0, 0, -g]
    G1: np.ndarray  # (6, 4) rotor wrench map (4-42)
    G1t_tau: np.ndarray  # (3, 4) rows 0:3 of G~1: body torque of w^2
    G1t_thrust: np.ndarray  # (4,) row 3 of G~1: body-z thrust of w^2
    speed_min: float  # rotor speed limits (rad/s)
    speed_max: float
    joint_min: np.ndarray  # (2,) joint limits (rad)
    joint_max: np.ndarray
    vehicle: VehicleParams  # the mass matrix's parameters
    filters: FilterBank
    tilt: TiltPrioritizedAttitude
    allocator: NewtonAllocator
    # the whole-body laws' joint acceleration: False, the PD arm model 4-37; True, the input
    # eta_ddot_servo (the servo model's, :mod:`.servo_model`)
    servo_model: bool = False

    @property
    def whole_body(self) -> bool:
        return self.coupling == "whole-body"

    @property
    def servo_model_used(self) -> bool:
        return self.servo_model and self.whole_body


class InnerStep:
    """The compiled inner step of one :class:`~dsam_companion.control.schemes.Scheme` (module doc).

    Built from an :class:`InnerConstants` (or a scheme, whose ``inner_constants`` it takes).
    ``inputs`` / ``outputs`` are the flat buffers (layouts ``inp`` / ``out``); the filter bank's
    state lives in ``inputs`` (slice ``filter_state``, flag ``filters_initialised``) and is
    carried over by :meth:`__call__`."""

    def __init__(self, constants: InnerConstants, *, compiled: bool = True):
        if not isinstance(constants, InnerConstants):
            constants = constants.inner_constants
        self.constants = c = constants
        fb = c.filters
        self.inp = Layout(
            [
                ("q", 9),
                ("v", 8),
                ("specific_force", 3),
                ("gyro", 3),
                ("omega_p", 4),  # measured rotor speeds, held back (filters.rotor_speed_delay_ticks)
                ("filter_state", fb.n_state),
                ("filters_initialised", 1),
                ("v_dot_mpc", 3),
                ("omega_dot_mpc", 3),
                ("eta_ddot_mpc", 2),
                ("q_ref", 4),
                ("omega_ref", 3),
                ("u0", 6),
                ("thrust_plan", 1),
                ("eta_servo", 2),
                ("dist_tilt", 3),
                ("arm_shift", 1),
                ("free_flight", 1),
                ("F_known", 3),
                ("eta_ddot_servo", 2),  # the joint acceleration of the servo model (rad/s^2)
            ]
        )
        self.out = Layout(
            [
                ("rotors", 4),
                ("joints", 2),
                ("rotor_saturated", 4),
                ("joint_saturated", 2),
                ("filter_state", fb.n_state),
                ("filtered", fb.n_channels),
                ("T_cmd", 3),
                ("q_d", 4),
                ("omega_dot_cmd", 3),
                ("torque_cmd", 3),
                ("thrust_cmd", 1),
                ("dist_tilt", 3),
                ("arm_shift", 1),
                ("allocation", ALLOCATION_PACKED_SIZE),
                ("wrench", 6),  # 4-4 / 4-5: [F_ext world N; M_ext body N m]
            ]
        )
        a = ca.SX.sym("inner_in", self.inp.size)
        outputs = self._expression(c, self.inp.split(a))
        b = ca.vertcat(*[outputs[name] for name in self.out.slices])
        if b.shape[0] != self.out.size:
            raise RuntimeError("inner step: output layout mismatch")
        name = f"inner_step_{c.kind.value.replace('-', '_')}_{c.coupling.replace('-', '_')}"
        self.function = ca.Function(name, [a], [b], {"cse": True})
        self._fast = FastFunction(self.function, compiled=compiled)
        self.compiled = self._fast.compiled
        self.inputs = self._fast.inputs[0]
        self.outputs = self._fast.outputs[0]
        self._state_in = self.inp["filter_state"]
        self._state_out = self.out["filter_state"]
        self._init = self.inp["filters_initialised"].start

    def reset(self) -> None:
        """Restart the filters (the next step starts them steady at its inputs)."""
        self.inputs[self._init] = 0.0

    def __call__(self, *, commit: bool = True) -> np.ndarray:
        """Evaluate on :attr:`inputs`; returns a copy of the outputs. ``commit``: the filters
        advance (their new state becomes the next step's input)."""
        self._fast()
        out = self.outputs.copy()
        if commit:
            self.inputs[self._state_in] = out[self._state_out]
            self.inputs[self._init] = 1.0
        return out

    # -- the expression --------------------------------------------------------------------------
    @staticmethod
    def _expression(c: InnerConstants, i: dict) -> dict:
        q = i["q"]
        R = so3.quat_to_rot(q[3:7])
        g_world = ca.DM(c.g_world)
        y, filter_state, filt = _filters(c, i, R, g_world)
        M = dyn.mass_matrix(q, c.vehicle)
        u0, eta_servo = i["u0"], i["eta_servo"]
        nan3 = ca.DM.nan(3)
        out = {"T_cmd": nan3, "q_d": ca.DM.nan(4), "omega_dot_cmd": nan3, "torque_cmd": nan3}
        out.update(thrust_cmd=ca.DM.nan(1), dist_tilt=i["dist_tilt"], arm_shift=i["arm_shift"])
        out["allocation"] = ca.DM.nan(ALLOCATION_PACKED_SIZE)
        if not c.kind.has_attitude_indi:
            rotors = _clip(u0[0:4], c.speed_min, c.speed_max)
            rotor_sat = _ne(rotors, u0[0:4])
            eta_r = eta_servo
        else:
            if not c.kind.has_position_indi:
                eta_r = eta_servo
                out.update(omega_dot_cmd=i["omega_dot_mpc"], thrust_cmd=i["thrust_plan"])
            else:
                eta_r = _position_layer(c, i, R, M, filt, g_world, out)
            _attitude_layer(c, i, M, filt, eta_r, out)
            alloc = c.allocator.expression(
                ca.vertcat(out["torque_cmd"], out["thrust_cmd"]), filt("allo", "omega_p")
            )
            rotors, rotor_sat = alloc.rotor_speeds_rad_s, alloc.saturated
            out["allocation"] = alloc.packed
        joints = _clip(eta_r, c.joint_min, c.joint_max)
        out.update(
            rotors=rotors, joints=joints, rotor_saturated=rotor_sat, joint_saturated=_ne(joints, eta_r)
        )
        out.update(filter_state=filter_state, filtered=y, wrench=ca.vertcat(*_wrench(c, R, M, filt)))
        return out


def _filters(c: InnerConstants, i: dict, R, g_world):
    """The filter bank's step on this tick's signals (rotated to the world where they are world
    quantities): its outputs, its new state and ``filt(group, signal, rate=False)`` reading them."""
    fb = c.filters
    v, f, w_meas = i["v"], i["specific_force"], i["omega_p"]
    G1t_thrust = ca.DM(c.G1t_thrust).T
    thrust_z = ca.mtimes(G1t_thrust, w_meas * w_meas)
    y, filter_state = fb.step_expression(
        {
            "omega_p": w_meas,
            "acc_world": ca.mtimes(R, f) + g_world,
            "gyro": i["gyro"],
            "eta_dot": v[6:8],
            "thrust_world": R[:, 2] * thrust_z,
            "specific_force": f,
        },
        i["filter_state"],
        i["filters_initialised"],
    )

    def filt(group: str, sig: str, rate: bool = False):
        sl = fb.rate_slice(group, sig) if rate else fb.value_slice(group, sig)
        return y[sl.start : sl.stop]

    return y, filter_state, filt


def _position_layer(c: InnerConstants, i: dict, R, M, filt, g_world, out: dict):
    """NMPC-FF-CINDI's outer layers: position INDI (4-50 / 4-54), the tilt-prioritised attitude
    (4-57 ... 4-61), the disturbance tilt and the joint goal's correction. Writes ``T_cmd``,
    ``q_d``, ``omega_dot_cmd``, ``thrust_cmd``, ``dist_tilt``, ``arm_shift`` into ``out``; returns
    the joint goal eta_r."""
    q, eta_servo = i["q"], i["eta_servo"]
    v_dot, w_dot, eta_dd = i["v_dot_mpc"], i["omega_dot_mpc"], i["eta_ddot_mpc"]
    dist_tilt, arm_shift = out["dist_tilt"], out["arm_shift"]
    T_f, a_f = filt("outer", "thrust_world"), filt("outer", "acc_world")
    wd_f, ed_f = filt("outer", "gyro", True), filt("outer", "eta_dot", True)
    if c.whole_body:
        if c.servo_model_used:  # what the servos make of the goals sent
            eta_dd = i["eta_ddot_servo"]
        T_cmd = position_indi_whole_body(M, T_f, v_dot, w_dot, eta_dd, a_f, wd_f, ed_f)
    else:
        T_cmd = position_indi_decoupled(M[0:3, 0:3], T_f, v_dot, a_f)
    wdot_cmd, q_d, _, _, _ = c.tilt.expression(q[3:7], i["gyro"], T_cmd, i["q_ref"], i["omega_ref"], w_dot)
    if c.consistent_nmpc_state:
        acc_f = ca.vertcat(a_f, wd_f, ed_f)
        F_ext = ca.mtimes(M[0:3, :], acc_f) - g_world * c.total_mass_kg - T_f
        F_unk = i["free_flight"] * (F_ext - i["F_known"])
        d = tilt_offset_body_expr(T_cmd + F_unk, T_cmd, R)
        dist_tilt = dist_tilt + c.dist_alpha * (d - dist_tilt)
    if not c.arm_correction:
        eta_r = eta_servo
    elif c.position_arm_correction:  # turn the arm back by the tilt the NMPC does not see
        eta_r = ca.vertcat(eta_servo[0] - dist_tilt[1], eta_servo[1])
        arm_shift = arm_shift + c.servo_alpha * (dist_tilt[1] - arm_shift)
    else:  # the NMPC sees the measured state: 4-62 as printed
        eta_r = eta1_correction(eta_servo, wdot_cmd, w_dot, c.kp_arm)
    out.update(T_cmd=T_cmd, q_d=q_d, omega_dot_cmd=wdot_cmd, dist_tilt=dist_tilt, arm_shift=arm_shift)
    out["thrust_cmd"] = ca.dot(T_cmd, R[:, 2])
    return eta_r


def _attitude_layer(c: InnerConstants, i: dict, M, filt, eta_r, out: dict) -> None:
    """The attitude INDI (4-41 / 4-48) on ``out["omega_dot_cmd"]``: writes ``torque_cmd``."""
    q, v, u0, eta_servo = i["q"], i["v"], i["u0"], i["eta_servo"]
    wdot_cmd = out["omega_dot_cmd"]
    G1t_tau = ca.DM(c.G1t_tau)
    w_att = filt("att", "omega_p")
    tau_f = ca.mtimes(G1t_tau, w_att * w_att)
    if c.whole_body:
        # 4-37 on the NMPC's PD set point u0[4:6] moved by the correction applied to the servo
        # goal (not the servo goal itself, which leads the joint by the plan's motion)
        if c.servo_model_used:  # the acceleration the servos produce for the goals sent
            eta_dd_cmd = i["eta_ddot_servo"]
        else:
            eta_pd = u0[4:6] + (eta_r - eta_servo)
            eta_dd_cmd = arm_pd_acceleration(eta_pd, q[7:9], v[6:8], c.kp_arm, c.kd_arm)
        res = attitude_indi_whole_body(
            M,
            tau_f,
            wdot_cmd,
            eta_dd_cmd,
            i["v_dot_mpc"],
            filt("att", "gyro", True),
            filt("att", "eta_dot", True),
            filt("att", "acc_world"),
        )
    else:
        res = attitude_indi_decoupled(M[3:6, 3:6], tau_f, wdot_cmd, filt("att", "gyro", True))
    out["torque_cmd"] = res.torque_body_nm


def _wrench(c: InnerConstants, R, M, filt):
    """The external wrench estimate 4-4 / 4-5 from the outer-layer filter outputs (see
    :mod:`dsam_companion.estimation.wrench`, including the arm's static moment)."""
    w_f = filt("outer", "omega_p")
    w2 = w_f * w_f
    f_f = filt("outer", "specific_force")
    force = external_force_world(R, c.total_mass_kg, f_f, ca.mtimes(ca.DM(c.G1[3:6]), w2))
    arm_coupling = ca.mtimes(M[3:6, 0:3], ca.mtimes(R, f_f))  # M12^T R_IB f
    moment = external_moment_body(
        M[3:6, 3:6],
        filt("outer", "gyro", True),
        filt("outer", "gyro"),
        ca.mtimes(ca.DM(c.G1t_tau), w2),
        arm_coupling,
    )
    return force, moment
