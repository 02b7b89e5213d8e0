"""NMPC-FF: the contact-aware nonlinear MPC of thesis 4-1 (eqs. 4-1 ... 4-30), solved by a
Gauss–Newton real-time iteration (RTI).

    nmpc = NmpcFF(load_vehicle("sim_nominal"), load_controller("sim"))
    ref = NmpcReference.stationary(nmpc, x_hover)           # or fill the arrays yourself
    sol = nmpc.solve(x0, ref)                              # one RTI step, ~1 ms compiled
    sol.u0            # [omega_p (4, rad/s), eta_r (2, rad)] to apply now
    sol.x_traj        # (N+1, 17) planned states, sol.u_traj (N, 6) planned inputs

The OCP (4-15 ... 4-18)
-----------------------
State (4-11) ``x = [p_b (3, m, world), v_b (3, m/s, world), q_IB (4, wxyz), omega_b (3, rad/s,
body), eta (2, rad), eta_dot (2, rad/s)]`` (17); input (4-12) ``u = [omega_p (4, rad/s), eta_r
(2, rad)]`` (6).

Dynamics: the DSAM model of :mod:`dsam_companion.model` (mass matrix and bias from
``DSAMModel.fn``), actuated by the rotor wrench ``G1 (omega_p o omega_p)`` (4-14, the full 6x4 G1
with the thrust moment arms and the body-y force of the tilted rotors, no spin-up term) as the
generalized force ``[R_IB F_B; tau_B]`` (2-15), plus the contact force ``J_E^T F_c,dyn`` with
``F_c,dyn = i_c F_ref`` (4-9, 4-10). The joints follow the PD arm model (4-13)
``eta_ddot = k_p,arm (eta_r - eta) - k_d,arm eta_dot``; with eta_ddot prescribed, the base
accelerations solve the first six rows of ``M v_dot + h = tau + J_E^T F`` (a 6x6 SPD system,
solved by an unpivoted LDL^T written out in scalar operations). Discretisation: RK4 over
``step_s`` with ``substeps`` sub-steps. Measured against a 1e-12-accurate integration of the
model, one 50 ms step errs by ~3e-4 (largest state component) near hover with the arm at rest
and by ~5e-3 (joint and body rates) when the joint reference jumps by 0.3 rad (the PD arm model
has a double pole at -10 1/s); two sub-steps cut that ~20x but double the linearisation time,
so the default is 1. The quaternion is renormalised at the end of every RK4 step (the discrete
dynamics maps unit quaternions to unit quaternions exactly) and after every QP step.

Cost (4-19 ... 4-30), least squares ``sum_j e_j^T Q_j e_j`` with the diagonal weights of the
parameter file:
    e_p,B = p_b - p_b,r;  e_v = v - v_r;  e_q,B = vec(q^-1 (x) q_r) (4-21);
    e_omega = omega - R_BBr omega_r (4-22);  e_eta, e_eta_dot;  e_p,E = p_E - p_E,r;
    e_n,E = R_IE e_x - n_E,r (4-26, the end-effector x axis);
    e_u = (omega_p - omega_p,r) / rotor_speed_cost_scale_rad_s (4-27; the scale is a documented
        parameter assumption: the thesis does not give the unit of Q_u);
    e_eta_ddot = eta_ddot(x, u) - eta_ddot(x_r, u_r): the modelled joint acceleration of 4-13
        (the tables' Q_eta_ddot; SEED_NOTES), relative to that of the reference (zero for a
        stationary reference whose eta_r equals its eta);
    e_f = ||F_c,cost|| - ||F_ref|| (4-28) with F_c,cost of 4-6 built from the CURRENT force
        estimate F_hat (one 3-vector per solve) and the indicator i_c of 4-8 evaluated on the
        reference penetration (4-7). Because F_c,cost = m e_n with m >= 0 and a unit e_n, its norm
        is computed as F_c,cost . e_n (identical, and differentiable at zero).
The terminal cost (4-30) drops e_u and e_eta_ddot (they need an input).

Bounds (4-18): rotor speeds in [speed_min, speed_max] of the vehicle file, eta_r within the
joint limits.

Offset-free disturbance model (a departure from the thesis)
------------------------------------------------------------
The thesis's NMPC has no integral action (its stated limitation): a constant force or moment its
model lacks (the 5-1-2 mismatch: heavier arm, stronger rotors; a gust; the 2 N pulse) leaves a
steady end-effector offset (measured on the SITL, hover, 5-1-2 plant: 4.7 cm). The standard
remedy (offset-free MPC with a disturbance estimate) is built in: the prediction model carries a
constant disturbance wrench on the base over the whole horizon,
``tau6 += [F_dist (world, N); M_dist (body, N m)]`` (``NmpcReference.F_dist``/``M_dist``, one per
solve; zero -- the default -- is the thesis's model exactly). The scheme fills it from its
external wrench estimate (4-4, 4-5) outside contact only (``Scheme._nmpc_disturbance``):
``F_dist = (1 - i_c) (F_hat - F_ref,0)``, ``M_dist = (1 - i_c) (M_hat - p_E x F_ref,0)`` with
``1 - i_c`` the scheme's free-flight factor (1 - the largest contact indicator 4-8 of the
reference over the next 0.5 s; 1 for references that ask no force). In contact the estimate is
mostly the contact force, which the OCP already has -- the reference force i_c F_ref in the
dynamics (4-9) and the measured F_hat in the force cost (4-6) -- and which depends on the
penetration, not a constant: adding it again as a disturbance would count it twice, so there
the model is the thesis's. The moment is needed as well as the force: most of the 5-1-2 offset is
the heavier arm's moment (force only: 4.7 -> 3.4 cm; force and moment: 0.6 cm). Which schemes use
it is the controller parameter ``nmpc.disturbance_model_schemes`` (params/controller/sim.toml
gives the measurements behind the default): not NMPC-FF-CINDI, whose position INDI already
rejects the force and whose NMPC plans without the INDI's disturbance tilt (with it the 2 N pulse
peak rose 4.7 -> 17 cm: compensated twice). ``force_in_dynamics`` / ``force_in_cost`` do not
touch it.

Ablations (5-1-4): ``force_in_dynamics=False`` drops J_E^T F_c,dyn (NMPC without the reference
force in the dynamics), ``force_in_cost=False`` drops e_f (NMPC-noFF); both False is the
contact-unaware NMPC.

Solver
------
One Gauss–Newton SQP iteration per call (RTI), warm-started from the last valid iterate
advanced by the time since it was computed (``shift_s`` per call, default one NMPC period
1/nmpc_rate_hz = 0.2 stage: states and inputs interpolated linearly in stage time, quaternions
renormalised and put in x0's hemisphere). The very first call (or the first after ``reset`` or
a hover fallback) starts from x0 held over the horizon and the reference inputs
(``initial_guess="hold"``; ``"rollout"`` simulates the reference inputs instead, which tumbles
when the reference force is not balanced). Multiple shooting with the initial state
eliminated (stage 0 has no state variable), so the QP has the OCP structure
nx = [0, 17, ..., 17], nu = [6, ..., 6, 0] that HPIPM's Riccati recursion exploits (mode
``speed_abs``, ~3 interior-point iterations per step); rotor-speed QP variables are scaled by
speed_max. The whole step — linearisation (RK4 with its exact Jacobian by sensitivity
propagation, residual Jacobians, Gauss–Newton Hessians), QP assembly, HPIPM and the update — is
one CasADi function. With ``codegen=True`` (default) it is generated as C, compiled with
``gcc -O1`` and cached (:mod:`dsam_companion.codegen`), and called through ctypes on preallocated buffers;
``codegen=False`` evaluates the same pieces in CasADi's virtual machine (~4 ms per step, no
compiler needed; results agree to rounding). Weights, contact constants, the arm model gains
and the ablation switches are runtime parameters of the compiled function: one library serves
every tuning of a vehicle / horizon / step.

RTI is a local method without globalisation. In closed loop it converges (tests; also from
30 cm / 17 deg off). Repeated full steps at a FIXED state (``iterations`` > 1) converge only
near the solution (a few cm off hover with the sim tuning): when the optimal plan drives a rotor
to its 0 rad/s bound, where d(omega^2)/d omega = 0 makes the linearisation degenerate, full
steps cycle; ``step_size`` < 1 damps them.

Failure handling (defined, tested)
----------------------------------
A step fails if HPIPM reports a status other than success, if any number of the new iterate is
not finite, or if the step took longer than ``deadline_s`` (default: one NMPC period). On
failure the solver returns the last good solution shifted forward by the time elapsed since it
was computed (``fallback_used="shifted"``), for up to ``max_shifted_fallbacks`` consecutive
failures; after that a hover command (G~1^-1 hover speeds for the measured joint angles, the
joints held where they are; ``fallback_used="hover"``) until a step succeeds again. A failed
iterate is never used as the next warm start (a late but valid one is); after a hover fallback
the next step starts afresh from x0. ``solve`` never raises
for numerical trouble. Malformed inputs (wrong shapes, non-finite numbers, a non-unit surface
normal) are caller bugs and raise ``ValueError`` naming the offending field: a flight
controller should not silently fly on a garbage reference.
"""

from __future__ import annotations

import math
import time
import warnings
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .. import codegen as _codegen
from ..config.controller import ControllerParams
from ..config.vehicle import VehicleParams
from ..model import DSAMModel
from ..model.contact import contact_indicator, ee_force_generalized, force_in_cost, penetration_depth
from ..model.so3 import quat_conj, quat_mul, quat_rate_matrix, quat_to_rot

NX = 17
NU = 6
NP = 38  # per-stage parameters, see _P_SLICES
NTHETA = 37  # 29 weights, 7 model/contact constants and switches, the SQP step size
X_POS, X_VEL, X_QUAT, X_OMEGA, X_ETA, X_ETA_DOT = (
    slice(0, 3),
    slice(3, 6),
    slice(6, 10),
    slice(10, 13),
    slice(13, 15),
    slice(15, 17),
)
U_ROTORS, U_ETA_REF = slice(0, 4), slice(4, 6)
_P_SLICES = {
    "x_ref": slice(0, 17),
    "u_ref": slice(17, 23),
    "p_E_ref": slice(23, 26),
    "n_E_ref": slice(26, 29),
    "F_ref": slice(29, 32),
    "p_c": slice(32, 35),
    "e_n": slice(35, 38),
}
# the NmpcReference arrays and the ReferenceWindow fields they are taken from
WINDOW_FIELDS = {
    "x_ref": "x_ref",
    "u_ref": "u_ref",
    "p_E_ref": "p_e_ref_world_m",
    "n_E_ref": "n_e_ref_world",
    "F_ref": "f_ref_world_n",
    "p_c": "p_c_world_m",
    "e_n": "e_n_world",
}
_P_QUAT = slice(_P_SLICES["x_ref"].start + 6, _P_SLICES["x_ref"].start + 10)  # q_IB,r in x_ref
_UNIT_COLUMNS = (_P_QUAT, _P_SLICES["n_E_ref"], _P_SLICES["e_n"])  # renormalised after interpolation
# residual layout of a stage: (name, size); the terminal stage drops e_u and e_eta_ddot
_RESIDUALS = (
    ("Q_p_B", 3),
    ("Q_v", 3),
    ("Q_q_B", 3),
    ("Q_omega", 3),
    ("Q_eta", 2),
    ("Q_eta_dot", 2),
    ("Q_p_E", 3),
    ("Q_n_E", 3),
    ("Q_u", 4),
    ("Q_eta_ddot", 2),
    ("Q_f", 1),
)

STATUS_NAMES = {
    -1: "call_failed",
    0: "success",
    1: "max_iterations",
    2: "min_step",
    3: "nan",
    4: "inconsistent_equality",
    99: "injected",
}
INJECTED_FAILURE_STATUS = 99  # NmpcFF.inject_failure: a failure put there on purpose (tests)


# ---------------------------------------------------------------------------------------------
# data classes
# ---------------------------------------------------------------------------------------------
@dataclass
class NmpcReference:
    """Per-stage references of one solve, stage first (N + 1 rows), world frame.

    x_ref (N+1, 17) state reference (4-11: v world, unit quaternion q_IB,r [w,x,y,z], omega in
    the reference body frame B_r); u_ref (N+1, 6) input reference (rotor speeds for e_u, eta_r
    for the reference joint acceleration; the first N rows are the initial guess of a cold start,
    the last row is unused); p_E_ref (N+1, 3) end-effector position; n_E_ref (N+1, 3) unit
    end-effector x axis; F_ref (N+1, 3) reference contact force on the vehicle (N, along e_n for
    a push); p_c (N+1, 3) a point of the contact surface; e_n (N+1, 3) the unit surface normal
    pointing out of the surface, towards the vehicle; F_hat (3,) the current external force
    estimate (N, world, on the vehicle), one per solve, used in the force cost 4-6 only;
    F_dist (3,) (N, world) and M_dist (3,) (N m, body) the constant disturbance wrench on the base
    that the prediction model carries over the whole horizon (offset-free model, module doc; zero:
    the thesis's model), one per solve. Stage k is at time k * step_s from now.
    """

    x_ref: np.ndarray
    u_ref: np.ndarray
    p_E_ref: np.ndarray
    n_E_ref: np.ndarray
    F_ref: np.ndarray
    p_c: np.ndarray
    e_n: np.ndarray
    F_hat: np.ndarray = field(default_factory=lambda: np.zeros(3))
    F_dist: np.ndarray = field(default_factory=lambda: np.zeros(3))
    M_dist: np.ndarray = field(default_factory=lambda: np.zeros(3))

    # the stage matrix this reference was built from (:meth:`from_stage_matrix`), or None
    _stage: np.ndarray | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_window(cls, w) -> NmpcReference:
        """From a :class:`~dsam_companion.reference.ReferenceWindow` (stage-first arrays)."""
        return cls(**{name: getattr(w, src) for name, src in WINDOW_FIELDS.items()})

    @classmethod
    def from_stage_matrix(cls, P: np.ndarray) -> NmpcReference:
        """The reference whose arrays are the columns of a stage matrix (N+1, 38) already in
        the layout :meth:`stage_matrix` produces (finite, unit quaternions and normals): its
        ``stage_matrix`` is then a copy of ``P``, not a re-validation (as long as every array
        is still that view of ``P``; one replaced by another array is packed and checked)."""
        P = np.ascontiguousarray(P, dtype=float)
        if P.ndim != 2 or P.shape[1] != NP:
            raise ValueError(f"a stage matrix has shape (N+1, {NP}), got {P.shape}")
        return cls(**{name: P[:, sl] for name, sl in _P_SLICES.items()}, _stage=P)

    @classmethod
    def stationary(
        cls,
        nmpc: NmpcFF,
        x_ref,
        u_ref=None,
        *,
        p_E_ref=None,
        n_E_ref=None,
        F_ref=(0.0, 0.0, 0.0),
        p_c=(0.0, 0.0, -1.0e3),
        e_n=(0.0, 0.0, 1.0),
        F_hat=(0.0, 0.0, 0.0),
        F_dist=(0.0, 0.0, 0.0),
        M_dist=(0.0, 0.0, 0.0),
    ) -> NmpcReference:
        """The same reference at every stage. Defaults: hover inputs for the reference joint
        angles, the end-effector pose of ``x_ref``, no force and a surface far below (no contact)."""
        x_ref = np.asarray(x_ref, dtype=float).reshape(NX)
        if u_ref is None:
            u_ref = nmpc.hover_input(x_ref[X_ETA])
        p_e, n_e = nmpc.ee_position_direction(x_ref)
        rows = nmpc.N + 1

        def tile(a, n):
            return np.tile(np.asarray(a, dtype=float).reshape(1, n), (rows, 1))

        return cls(
            x_ref=tile(x_ref, NX),
            u_ref=tile(u_ref, NU),
            p_E_ref=tile(p_e if p_E_ref is None else p_E_ref, 3),
            n_E_ref=tile(n_e if n_E_ref is None else n_E_ref, 3),
            F_ref=tile(F_ref, 3),
            p_c=tile(p_c, 3),
            e_n=tile(e_n, 3),
            F_hat=np.asarray(F_hat, dtype=float).reshape(3).copy(),
            F_dist=np.asarray(F_dist, dtype=float).reshape(3).copy(),
            M_dist=np.asarray(M_dist, dtype=float).reshape(3).copy(),
        )

    def stage_matrix(self, N: int, out: np.ndarray | None = None) -> np.ndarray:
        """Validate and pack into the (N+1, 38) parameter matrix of the compiled step (into
        ``out`` if given); quaternions and normals within 1e-3 of unit length are normalised."""
        rows = N + 1
        S = self._stage
        if S is not None and S.shape[0] == rows and all(getattr(self, n).base is S for n in _P_SLICES):
            if out is None:
                return S.copy()
            out[:] = S
            return out
        P = np.empty((rows, NP)) if out is None else out
        for name, sl in _P_SLICES.items():
            a = getattr(self, name)
            if not isinstance(a, np.ndarray):
                a = np.asarray(a, dtype=float)
            if a.shape != (rows, sl.stop - sl.start):
                raise ValueError(
                    f"NmpcReference.{name}: shape {a.shape}, expected ({rows}, {sl.stop - sl.start})"
                )
            P[:, sl] = a
        if not np.isfinite(P).all():
            bad = [n for n, sl in _P_SLICES.items() if not np.isfinite(P[:, sl]).all()]
            raise ValueError(f"NmpcReference: non-finite values in {', '.join(bad)}")
        # unit vectors: rounding (e.g. interpolated quaternions) is normalised away, anything
        # further than 1e-3 from unit length is a caller bug
        for sl, what in (
            (_P_SLICES["e_n"], "e_n: every surface normal"),
            (_P_QUAT, "x_ref: every quaternion"),
        ):
            v = P[:, sl]
            n2 = np.einsum("ij,ij->i", v, v)
            if np.abs(n2 - 1.0).max() > 2e-3:
                raise ValueError(f"NmpcReference.{what} must have unit length (norms {np.sqrt(n2).round(6)})")
            v /= np.sqrt(n2)[:, None]
        return P


@dataclass
class NmpcSolution:
    """Result of one :meth:`NmpcFF.solve`.

    u0 (6,) input to apply now (= u_traj[0]); x_traj (N+1, 17) planned states (x_traj[0] is the
    measured x0; for a "shifted" fallback it is the old plan's state at this time); u_traj (N, 6)
    planned inputs; status: HPIPM status code (0 success, 1..4 see ``STATUS_NAMES``, -1 a
    non-finite result or a failed call); status_str: "success", an HPIPM failure name, "late"
    (solved, but after ``deadline_s``), "non_finite" or "call_failed"; ok: this step's own
    solution is used; solve_time_s: wall time of the whole ``solve`` call;
    iterations: interior-point iterations of the last QP; fallback_used: None, "shifted" or
    "hover"; cost: the Gauss–Newton objective at the linearisation point; max_gap: the largest
    multiple-shooting gap |x_{k+1} - f_d(x_k, u_k)| at the linearisation point.
    """

    u0: np.ndarray
    x_traj: np.ndarray
    u_traj: np.ndarray
    status: int
    status_str: str
    ok: bool
    solve_time_s: float
    iterations: int
    fallback_used: str | None = None
    cost: float = float("nan")
    max_gap: float = float("nan")


# ---------------------------------------------------------------------------------------------
# symbolic OCP
# ---------------------------------------------------------------------------------------------
def _ldl_solve(A, b):
    """x = A^-1 b for a symmetric positive definite A (n x n, small), by an unpivoted LDL^T
    factorisation written out in scalar operations (much cheaper than CasADi's symbolic QR)."""
    n = A.shape[0]
    L = [[None] * n for _ in range(n)]
    d = [None] * n
    for j in range(n):
        s = A[j, j]
        for k in range(j):
            s = s - L[j][k] * L[j][k] * d[k]
        d[j] = s
        for i in range(j + 1, n):
            s = A[i, j]
            for k in range(j):
                s = s - L[i][k] * L[j][k] * d[k]
            L[i][j] = s / d[j]
    y = [None] * n
    for i in range(n):
        s = b[i]
        for k in range(i):
            s = s - L[i][k] * y[k]
        y[i] = s
    x = [None] * n
    for i in reversed(range(n)):
        s = y[i] / d[i]
        for k in range(i + 1, n):
            s = s - L[k][i] * x[k]
        x[i] = s
    return ca.vertcat(*x)


class _Ocp:
    """The symbolic pieces of the OCP for one vehicle / horizon / step (see module doc)."""

    def __init__(self, model: DSAMModel, N: int, step_s: float, substeps: int):
        self.model = model
        self.N, self.step_s, self.substeps = N, step_s, substeps
        v = model.vehicle
        self.G1 = ca.DM(model.rotors.G1)
        self.u_scale = np.r_[np.full(4, v.rotors.speed_max_rad_s), 1.0, 1.0]
        self.u_min = np.r_[np.full(4, v.rotors.speed_min_rad_s), v.arm.joint_min_rad]
        self.u_max = np.r_[np.full(4, v.rotors.speed_max_rad_s), v.arm.joint_max_rad]
        self._build()

    # -- dynamics --------------------------------------------------------------------------------
    def xdot(self, x, u, f_ee_world, kp, kd, w_dist):
        """State derivative; ``w_dist`` = [F_dist (3, world, N) on the base; M_dist (3, body, N m)],
        the constant disturbance wrench of the offset-free model (zero: the thesis's model)."""
        fn = self.model.fn
        q_b = x[X_QUAT]
        qg = ca.vertcat(x[X_POS], q_b, x[X_ETA])
        vg = ca.vertcat(x[X_VEL], x[X_OMEGA], x[X_ETA_DOT])
        M = fn.mass_matrix(qg)
        h = fn.bias(qg, vg)
        J_E = fn.ee_jacobian(qg)
        wrench = self.G1 @ (u[U_ROTORS] * u[U_ROTORS])  # [torque_B; force_B] (4-14)
        tau6 = ca.vertcat(quat_to_rot(q_b) @ wrench[3:6], wrench[0:3])  # (2-15)
        tau6 = tau6 + ee_force_generalized(J_E, f_ee_world)[0:6]  # J_E^T F_c,dyn (4-10)
        tau6 = tau6 + w_dist  # disturbance wrench on the base (offset-free model, module doc)
        eta_ddot = kp * (u[U_ETA_REF] - x[X_ETA]) - kd * x[X_ETA_DOT]  # (4-13)
        a = _ldl_solve(M[0:6, 0:6], tau6 - h[0:6] - M[0:6, 6:8] @ eta_ddot)
        return ca.vertcat(
            x[X_VEL], a[0:3], 0.5 * quat_rate_matrix(q_b) @ x[X_OMEGA], a[3:6], x[X_ETA_DOT], eta_ddot
        )

    def _rk4_with_jacobian(self, fj, x, u, F, kp, kd, wd):
        """RK4 step and its exact Jacobian w.r.t. [x; u] by forward sensitivity propagation
        through the RK4 stages (the variational equations of the discrete scheme): the same
        numbers as differentiating the RK4 expression, at ~55 % of CasADi's operation count."""
        dt = self.step_s / self.substeps
        E = ca.horzcat(ca.DM.eye(NX), ca.DM(NX, NU))
        Z = ca.DM(NX, NX)
        D = E  # d x / d [x0; u]
        for _ in range(self.substeps):
            k1, J1 = fj(x, u, F, kp, kd, wd)
            dk1 = J1[:, 0:NX] @ D + ca.horzcat(Z, J1[:, NX:])
            x2, D2 = x + 0.5 * dt * k1, D + 0.5 * dt * dk1
            k2, J2 = fj(x2, u, F, kp, kd, wd)
            dk2 = J2[:, 0:NX] @ D2 + ca.horzcat(Z, J2[:, NX:])
            x3, D3 = x + 0.5 * dt * k2, D + 0.5 * dt * dk2
            k3, J3 = fj(x3, u, F, kp, kd, wd)
            dk3 = J3[:, 0:NX] @ D3 + ca.horzcat(Z, J3[:, NX:])
            x4, D4 = x + dt * k3, D + dt * dk3
            k4, J4 = fj(x4, u, F, kp, kd, wd)
            dk4 = J4[:, 0:NX] @ D4 + ca.horzcat(Z, J4[:, NX:])
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            D = D + dt / 6.0 * (dk1 + 2 * dk2 + 2 * dk3 + dk4)
            q = x[X_QUAT]
            nq = ca.norm_2(q)
            qn = q / nq
            Dq = (ca.DM.eye(4) - qn @ qn.T) @ D[X_QUAT, :] / nq
            x = ca.vertcat(x[0:6], qn, x[10:17])
            D = ca.vertcat(D[0:6, :], Dq, D[10:17, :])
        return x, D

    def _rk4(self, f, x, u, F, kp, kd, wd):
        dt = self.step_s / self.substeps
        for _ in range(self.substeps):
            k1 = f(x, u, F, kp, kd, wd)
            k2 = f(x + 0.5 * dt * k1, u, F, kp, kd, wd)
            k3 = f(x + 0.5 * dt * k2, u, F, kp, kd, wd)
            k4 = f(x + dt * k3, u, F, kp, kd, wd)
            x = x + dt / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
            q = x[X_QUAT]
            x = ca.vertcat(x[0:6], q / ca.norm_2(q), x[10:17])
        return x

    # -- costs -----------------------------------------------------------------------------------
    def _residual(self, x, u, p, F_hat, th, terminal: bool):
        """Stage residual vector (29, or 23 terminal) and its weights."""
        xr = p[_P_SLICES["x_ref"]]
        ur = p[_P_SLICES["u_ref"]]
        p_E_ref, n_E_ref = p[_P_SLICES["p_E_ref"]], p[_P_SLICES["n_E_ref"]]
        F_ref, p_c, e_n = p[_P_SLICES["F_ref"]], p[_P_SLICES["p_c"]], p[_P_SLICES["e_n"]]
        inv_scale, k_contact, w_t, kp, kd, _c_dyn, c_cost = (th[29 + i] for i in range(7))
        q, q_r = x[X_QUAT], xr[X_QUAT]
        R_IB, R_IBr = quat_to_rot(q), quat_to_rot(q_r)
        p_e, R_IE = self.model.fn.ee_pose(ca.vertcat(x[X_POS], q, x[X_ETA]))
        e_q = quat_mul(quat_conj(q), q_r)[1:4]  # (4-21)
        e_w = x[X_OMEGA] - R_IB.T @ R_IBr @ xr[X_OMEGA]  # (4-22)
        # force cost (4-6 ... 4-8, 4-28)
        i_c = contact_indicator(penetration_depth(p_c, p_E_ref, e_n), w_t)
        d_pen = penetration_depth(p_c, p_e, e_n)
        F_cost = force_in_cost(i_c, F_hat, e_n, d_pen, k_contact)
        e_f = ca.dot(F_cost, e_n) - ca.norm_2(F_ref)
        r = [
            x[X_POS] - xr[X_POS],
            x[X_VEL] - xr[X_VEL],
            e_q,
            e_w,
            x[X_ETA] - xr[X_ETA],
            x[X_ETA_DOT] - xr[X_ETA_DOT],
            p_e - p_E_ref,
            R_IE[:, 0] - n_E_ref,
        ]
        W = [th[0:22]]
        if not terminal:
            eta_ddot = kp * (u[U_ETA_REF] - x[X_ETA]) - kd * x[X_ETA_DOT]
            eta_ddot_ref = kp * (ur[U_ETA_REF] - xr[X_ETA]) - kd * xr[X_ETA_DOT]
            r += [(u[U_ROTORS] - ur[U_ROTORS]) * inv_scale, eta_ddot - eta_ddot_ref]
            W.append(th[22:28])
        r.append(e_f)
        W.append(th[28] * c_cost)
        return ca.vertcat(*r), ca.vertcat(*W)

    def _build(self):
        x = ca.SX.sym("x", NX)
        u = ca.SX.sym("u", NU)
        x_next = ca.SX.sym("x_next", NX)
        p = ca.SX.sym("p", NP)
        F_hat = ca.SX.sym("F_hat", 3)
        th = ca.SX.sym("theta", NTHETA)
        F = ca.SX.sym("F", 3)
        kp, kd = ca.SX.sym("kp"), ca.SX.sym("kd")
        wd = ca.SX.sym("w_dist", 6)
        opts = {"cse": True}
        f_ct = ca.Function("nmpc_xdot", [x, u, F, kp, kd, wd], [self.xdot(x, u, F, kp, kd, wd)], opts)
        self.f_cont = f_ct
        self.f_disc = ca.Function(
            "nmpc_fd",
            [x, u, F, kp, kd, wd],
            [self._rk4(f_ct, x, u, F, kp, kd, wd)],
            ["x", "u", "F", "kp", "kd", "w_dist"],
            ["x_next"],
            opts,
        )
        # contact force in the dynamics of a stage (4-9), switched by theta's c_dyn
        i_c = contact_indicator(
            penetration_depth(p[_P_SLICES["p_c"]], p[_P_SLICES["p_E_ref"]], p[_P_SLICES["e_n"]]), th[31]
        )
        F_dyn = th[34] * i_c * p[_P_SLICES["F_ref"]]
        self.force_dyn = ca.Function("nmpc_fdyn", [p, th], [F_dyn], opts)
        su = ca.DM(self.u_scale)
        # stage linearisation: gap, A, B (scaled), GN Hessian and gradient over [x; u_scaled]
        xu = ca.vertcat(x, u)
        xd = self.xdot(x, u, F, kp, kd, wd)
        f_jac = ca.Function("nmpc_xdot_jac", [x, u, F, kp, kd, wd], [xd, ca.jacobian(xd, xu)], opts)
        xn, D = self._rk4_with_jacobian(f_jac, x, u, F_dyn, th[32], th[33], wd)
        gap = xn - x_next
        A = D[:, 0:NX]
        B = D[:, NX:] @ ca.diag(su)
        r, W = self._residual(x, u, p, F_hat, th, terminal=False)
        Jr = ca.horzcat(ca.jacobian(r, x), ca.jacobian(r, u) @ ca.diag(su))
        WJ = ca.diag(W) @ Jr
        H = 2.0 * (Jr.T @ WJ)
        g = 2.0 * (WJ.T @ r)
        cost = ca.dot(W * r, r)
        self.stage_lin = ca.Function(
            "nmpc_stage", [x, u, x_next, p, F_hat, th, wd], [gap, A, B, H, g, cost], opts
        )
        rN, WN = self._residual(x, u, p, F_hat, th, terminal=True)
        JN = ca.jacobian(rN, x)
        WJN = ca.diag(WN) @ JN
        self.term_lin = ca.Function(
            "nmpc_term",
            [x, p, F_hat, th],
            [2.0 * (JN.T @ WJN), 2.0 * (WJN.T @ rN), ca.dot(WN * rN, rN)],
            opts,
        )
        self.stage_cost = ca.Function("nmpc_stage_cost", [x, u, p, F_hat, th], [cost], opts)
        self.term_cost = ca.Function("nmpc_term_cost", [x, p, F_hat, th], [ca.dot(WN * rN, rN)], opts)

    # -- QP assembly -------------------------------------------------------------------------------
    def build_functions(self):
        """MX functions ``qp_build`` (guess, parameters -> QP data, cost, max gap) and ``update``
        (guess, QP step, step size -> new iterate). QP variables: z = [du_0, dx_1, du_1, ...,
        du_{N-1}, dx_N] with the rotor parts of du scaled by speed_max."""
        N = self.N
        x0 = ca.MX.sym("x0", NX)
        Xg = ca.MX.sym("Xg", NX, N)  # guesses of x_1 ... x_N
        Ug = ca.MX.sym("Ug", NU, N)
        P = ca.MX.sym("P", NP, N + 1)
        F_hat = ca.MX.sym("F_hat", 3)
        th = ca.MX.sym("theta", NTHETA)
        wd = ca.MX.sym("w_dist", 6)
        X_prev = ca.horzcat(x0, Xg[:, 0 : N - 1])
        gap, A, B, H, g, cost = self.stage_lin.map(N, "serial")(X_prev, Ug, Xg, P[:, 0:N], F_hat, th, wd)
        HN, gN, costN = self.term_lin(Xg[:, N - 1], P[:, N], F_hat, th)
        nz = (NX + NU) * N
        # Hessian: stage 0 keeps only its input block (x0 is eliminated)
        blocks_H = [H[NX:, NX : NX + NU]]
        blocks_g = [g[NX:, 0]]
        for k in range(1, N):
            blocks_H.append(H[:, (NX + NU) * k : (NX + NU) * (k + 1)])
            blocks_g.append(g[:, k])
        blocks_H.append(HN)
        blocks_g.append(gN)
        Hqp = ca.diagcat(*blocks_H)
        gqp = ca.vertcat(*blocks_g)
        # dynamics rows: A_k dx_k + B_k du_k - dx_{k+1} = -gap_k
        rows = []
        minus_I = -ca.DM.eye(NX)
        for k in range(N):
            Bk = B[:, NU * k : NU * (k + 1)]
            if k == 0:
                left = [Bk]
                col = NU
            else:
                Ak = A[:, NX * k : NX * (k + 1)]
                col0 = NU + (NX + NU) * (k - 1)
                left = [ca.MX(NX, col0), Ak, Bk] if col0 > 0 else [Ak, Bk]
                col = col0 + NX + NU
            right = nz - col - NX
            row = [*left, ca.MX(minus_I)]
            if right > 0:
                row.append(ca.MX(NX, right))
            rows.append(ca.horzcat(*row))
        Aqp = ca.vertcat(*rows)
        b = -ca.vec(gap)
        # bounds: inputs only (scaled deltas)
        su = ca.DM(self.u_scale)
        lo = (ca.repmat(ca.DM(self.u_min), 1, N) - Ug) / ca.repmat(su, 1, N)
        hi = (ca.repmat(ca.DM(self.u_max), 1, N) - Ug) / ca.repmat(su, 1, N)
        inf_x = ca.DM.inf(NX, 1)
        lbx_parts, ubx_parts = [lo[:, 0]], [hi[:, 0]]
        for k in range(1, N):
            lbx_parts += [-inf_x, lo[:, k]]
            ubx_parts += [inf_x, hi[:, k]]
        lbx_parts.append(-inf_x)
        ubx_parts.append(inf_x)
        lbx, ubx = ca.vertcat(*lbx_parts), ca.vertcat(*ubx_parts)
        total_cost = ca.sum2(cost) + costN
        max_gap = ca.mmax(ca.fabs(gap))
        ins = [x0, Xg, Ug, P, F_hat, th, wd]
        names = ["x0", "Xg", "Ug", "P", "F_hat", "theta", "w_dist"]
        qp_build = ca.Function(
            "nmpc_qp_build",
            ins,
            [Hqp, gqp, Aqp, b, lbx, ubx, total_cost, max_gap],
            names,
            ["h", "g", "a", "b", "lbx", "ubx", "cost", "max_gap"],
        )
        # update: z = [du0, dx1, du1, ..., dx_N]
        dz = ca.MX.sym("dz", nz)
        alpha = ca.MX.sym("alpha")
        du_cols, dx_cols = [], []
        du_cols.append(dz[0:NU])
        for k in range(1, N + 1):
            o = NU + (NX + NU) * (k - 1)
            dx_cols.append(dz[o : o + NX])
            if k < N:
                du_cols.append(dz[o + NX : o + NX + NU])
        dX = alpha * ca.horzcat(*dx_cols)
        dU = alpha * ca.horzcat(*du_cols) * ca.repmat(su, 1, N)
        Xn = Xg + dX
        qn = Xn[X_QUAT, :]
        qn = qn / ca.repmat(ca.sqrt(ca.sum1(qn * qn)), 4, 1)
        Xn = ca.vertcat(Xn[0:6, :], qn, Xn[10:17, :])
        Un = Ug + dU
        update = ca.Function(
            "nmpc_update", [Xg, Ug, dz, alpha], [Xn, Un], ["Xg", "Ug", "dz", "step_size"], ["X", "U"]
        )
        return qp_build, update

    def rollout(self):
        """MX function: x0, U (6xN), P, theta, w_dist -> X (17xN) by the discrete dynamics."""
        N = self.N
        x0 = ca.MX.sym("x0", NX)
        U = ca.MX.sym("U", NU, N)
        P = ca.MX.sym("P", NP, N + 1)
        th = ca.MX.sym("theta", NTHETA)
        wd = ca.MX.sym("w_dist", 6)
        xs = []
        xk = x0
        F = self.force_dyn.map(N)(P[:, 0:N], th)
        for k in range(N):
            xk = self.f_disc(xk, U[:, k], F[:, k], th[32], th[33], wd)
            xs.append(xk)
        return ca.Function("nmpc_rollout", [x0, U, P, th, wd], [ca.horzcat(*xs)])


def _hpipm_options(user: dict | None) -> dict:
    opts = {"mode": "speed_abs", "iter_max": 30, "warm_start": 0}
    if user:
        opts.update(user)
    return opts


# ---------------------------------------------------------------------------------------------
# the controller
# ---------------------------------------------------------------------------------------------
def _finite(X: np.ndarray, U: np.ndarray, cost: float) -> bool:
    return bool(np.all(np.isfinite(X)) and np.all(np.isfinite(U)) and np.isfinite(cost))


def _usable(out) -> bool:
    """Whether a call's ``(X, U, cost, max_gap, status, iters)`` is an iterate to go on from."""
    X, U, cost, _, status, _ = out
    return status == 0 and X is not None and _finite(X, U, cost)


def _wrench6(f_dist_world, m_dist_body) -> np.ndarray:
    """[F_dist (world, N); M_dist (body, N m)] as the OCP's w_dist input."""
    return np.r_[np.asarray(f_dist_world, float).reshape(3), np.asarray(m_dist_body, float).reshape(3)]


@dataclass
class _Step:
    """One step's checked inputs and warm start (``NmpcFF._begin``)."""

    t0: float  # time.perf_counter() at the start
    x0: np.ndarray
    P: np.ndarray
    F_hat: np.ndarray
    Xg: np.ndarray
    Ug: np.ndarray
    shift_s: float
    step_size: float


class StageTable:
    """A :class:`~dsam_companion.reference.ReferenceTable` packed once in the NMPC's
    stage-parameter layout: ``window(t0_s, n, step_s)`` is ``NmpcReference.from_window(
    table.window(t0_s, n, step_s))`` as one interpolation of the packed rows (the table's own
    lerp, :meth:`ReferenceTable.interpolate`) with the quaternions and unit vectors
    renormalised, and a reference whose stage matrix needs no re-validation
    (:meth:`NmpcReference.from_stage_matrix`). The table is checked finite once, here."""

    def __init__(self, table):
        self.table = table
        K = len(table.t_s)
        P = np.empty((K, NP))
        for name, src in WINDOW_FIELDS.items():
            P[:, _P_SLICES[name]] = getattr(table, src)
        if not np.isfinite(P).all():
            raise ValueError("the reference table has non-finite values")
        self._P = P

    def window(self, t0_s: float, n_stages: int, step_s: float) -> NmpcReference:
        P = self.table.interpolate(self._P, t0_s + step_s * np.arange(n_stages))
        for sl in _UNIT_COLUMNS:
            v = P[:, sl]
            v /= np.sqrt(np.einsum("ij,ij->i", v, v))[:, None]
        return NmpcReference.from_stage_matrix(P)


class NmpcJob:
    """A step started by :meth:`NmpcFF.start`."""

    def __init__(self, solver: NmpcFF | None, step: _Step | None, solution: NmpcSolution | None = None):
        self._solver = solver
        self.step = step
        self._solution = solution

    @classmethod
    def finished(cls, solution: NmpcSolution) -> NmpcJob:
        return cls(None, None, solution)

    def done(self) -> bool:
        """Whether ``result()`` would return without waiting."""
        return self._solution is not None or self._solver._worker.done()

    def result(self, timeout_s: float | None = None) -> NmpcSolution | None:
        """The step's solution (or fallback, as :meth:`NmpcFF.solve` returns it), waiting up to
        ``timeout_s`` (None: as long as it takes); None if it is still running then. Taking it
        again returns the same solution."""
        if self._solution is None:
            self._solution = self._solver._collect(self, timeout_s)
        return self._solution


class NmpcFF:
    """The NMPC-FF controller (see module doc). ``solve(x0, ref)`` runs one RTI step.

    Arguments: ``force_in_dynamics`` / ``force_in_cost`` select the ablations of 5-1-4;
    ``codegen`` True (compile, raise if impossible), False (interpreted) or "auto" (compile; if
    that is impossible — no gcc, generated code of an unsupported CasADi version — interpreted,
    with a warning); ``substeps`` RK4 sub-steps per stage;
    ``deadline_s`` a step slower than this counts as failed (default one NMPC period);
    ``max_shifted_fallbacks`` consecutive failures answered by the shifted plan before hover;
    ``shift_s`` warm-start advance per call (default one NMPC period); ``initial_guess`` "hold"
    or "rollout"; ``hpipm_options`` overrides of the HPIPM options (changes the compiled code);
    ``cache_dir`` for the compiled library; ``model`` an existing DSAMModel of ``vehicle``;
    ``worker_cpus`` the CPUs of :meth:`start`'s worker thread (None: wherever its creator may run).

    Not thread-safe: one instance per thread (the compiled library's QP status is a static).
    """

    def __init__(
        self,
        vehicle: VehicleParams,
        controller: ControllerParams,
        *,
        force_in_dynamics: bool = True,
        force_in_cost: bool = True,
        codegen: bool | str = "auto",
        substeps: int = 1,
        deadline_s: float | None = None,
        max_shifted_fallbacks: int = 5,
        shift_s: float | None = None,
        initial_guess: str = "hold",
        hpipm_options: dict | None = None,
        cache_dir=None,
        model: DSAMModel | None = None,
        worker_cpus=None,
    ):
        if substeps < 1:
            raise ValueError("substeps must be >= 1")
        if max_shifted_fallbacks < 0:
            raise ValueError("max_shifted_fallbacks must be >= 0")
        self.vehicle = vehicle
        self.controller = controller
        self.model = model if model is not None else DSAMModel(vehicle)
        nm = controller.nmpc
        self.N = int(nm.horizon_steps)
        self.step_s = float(nm.step_s)
        period = 1.0 / controller.rates.nmpc_rate_hz
        self.deadline_s = period if deadline_s is None else float(deadline_s)
        self.shift_s = period if shift_s is None else float(shift_s)
        self.max_shifted_fallbacks = int(max_shifted_fallbacks)
        # fault injection (tests, ``[fault_injection]`` of a campaign): every step fails as an
        # HPIPM failure would, so the fallbacks run exactly as on a real failure
        self.inject_failure = False
        if initial_guess not in ("hold", "rollout"):
            raise ValueError("initial_guess must be 'hold' or 'rollout'")
        self.initial_guess = initial_guess
        self.force_in_dynamics = bool(force_in_dynamics)
        self.force_in_cost = bool(force_in_cost)
        self._ocp = _Ocp(self.model, self.N, self.step_s, substeps)
        self.u_min = self._ocp.u_min.copy()
        self.u_max = self._ocp.u_max.copy()
        self.theta = self._theta(controller)
        qp_build, update = self._ocp.build_functions()
        self._qp_build, self._update = qp_build, update
        self._rollout = self._ocp.rollout()
        hpipm = _hpipm_options(hpipm_options)
        # structure of the QP
        sp = qp_build.sparsity_out
        h_sp, a_sp = sp("h"), sp("a")
        N = self.N
        qp_opts = {
            "N": N,
            "nx": [0] + [NX] * N,
            "nu": [NU] * N + [0],
            "ng": [0] * (N + 1),
            "hpipm": hpipm,
            "error_on_fail": False,
        }
        self._conic = ca.conic("nmpc_qp", "hpipm", {"h": h_sp, "a": a_sp}, qp_opts)
        if codegen not in (True, False, "auto"):
            raise ValueError("codegen must be True, False or 'auto'")
        self._compiled = None
        self.last_compiled_call_s = float("nan")  # wall time of the compiled call inside the last step
        # the worker thread's CPU time in it (start(); below the wall time: the worker waited for a CPU)
        self.last_compiled_call_cpu_s = float("nan")
        if codegen is not False:
            try:
                self._compiled = _codegen.compile_cached(
                    self._rti_function(), link_hpipm=True, directory=cache_dir, worker=True
                )
            except _codegen.CodegenError as exc:
                if codegen is True:
                    raise
                warnings.warn(
                    f"NmpcFF: no compiled solver ({exc}); using the interpreted one (about 5x slower)",
                    RuntimeWarning,
                    stacklevel=2,
                )
        self.codegen = self._compiled is not None
        self._worker: _codegen.NativeWorker | None = None  # started by the first start()
        self.worker_cpus = None if worker_cpus is None else set(worker_cpus)
        self._job: NmpcJob | None = None
        if self.codegen:
            self._rti = self._compiled.function
            f = self._rti
            self._buf_in = [np.zeros(f.sparsity_in(i).nnz()) for i in range(f.n_in())]
            self._buf_out = [np.zeros(f.sparsity_out(i).nnz()) for i in range(f.n_out())]
            self._run = self._compiled.bind(self._buf_in, self._buf_out)
            self._buf_in[5][:] = self.theta
        self.reset()
        self._warm_up()

    # -- construction helpers -------------------------------------------------------------------
    def _theta(self, c: ControllerParams) -> np.ndarray:
        w = c.nmpc.weights
        parts = [np.asarray(getattr(w, name), dtype=float).reshape(n) for name, n in _RESIDUALS]
        extra = [
            1.0 / c.nmpc.rotor_speed_cost_scale_rad_s,
            c.contact.k_p_contact_n_per_m,
            c.contact.transition_width_m,
            c.arm_model.kp_arm_per_s2,
            c.arm_model.kd_arm_per_s,
            1.0 if self.force_in_dynamics else 0.0,
            1.0 if self.force_in_cost else 0.0,
            1.0,  # SQP step size (solve(..., step_size=))
        ]
        th = np.concatenate([*parts, extra])
        assert th.shape == (NTHETA,)
        return th

    def _rti_function(self) -> ca.Function:
        """The whole RTI step as one MX function (for code generation)."""
        N = self.N
        x0 = ca.MX.sym("x0", NX)
        Xg = ca.MX.sym("Xg", NX, N)
        Ug = ca.MX.sym("Ug", NU, N)
        P = ca.MX.sym("P", NP, N + 1)
        F_hat = ca.MX.sym("F_hat", 3)
        th = ca.MX.sym("theta", NTHETA)
        wd = ca.MX.sym("w_dist", 6)
        h, g, a, b, lbx, ubx, cost, max_gap = self._qp_build(x0, Xg, Ug, P, F_hat, th, wd)
        sol = self._conic(h=h, g=g, a=a, lba=b, uba=b, lbx=lbx, ubx=ubx)
        X, U = self._update(Xg, Ug, sol["x"], th[36])
        # the multipliers are outputs so that the generated HPIPM code never writes through NULL
        return ca.Function(
            "dsam_nmpc_rti",
            [x0, Xg, Ug, P, F_hat, th, wd],
            [X, U, cost, max_gap, sol["lam_a"], sol["lam_x"], sol["cost"]],
            ["x0", "Xg", "Ug", "P", "F_hat", "theta", "w_dist"],
            ["X", "U", "cost", "max_gap", "lam_a", "lam_x", "qp_cost"],
        )

    def _warm_up(self):
        """A throw-away step at hover. CasADi 3.8.2's generated HPIPM code left option fields
        uninitialised, so early calls could fail at random; :mod:`dsam_companion.codegen` patches the cause,
        and this call stays as cheap insurance (it also loads every page of the library)."""
        x = self.hover_state()
        ref = NmpcReference.stationary(self, x)
        self.solve(x, ref)
        self.reset()

    # -- public helpers ---------------------------------------------------------------------------
    @property
    def worker_native_id(self) -> int | None:
        """The OS thread id of :meth:`start`'s worker thread (None before the first start)."""
        return None if self._worker is None else self._worker.native_id

    @property
    def library_path(self):
        """Path of the compiled shared library (None in interpreted mode)."""
        return self._compiled.path if self._compiled is not None else None

    @property
    def nx(self) -> int:
        return NX

    @property
    def nu(self) -> int:
        return NU

    def hover_input(self, eta_rad) -> np.ndarray:
        """[G~1^-1 hover speeds for eta, eta] clipped to the bounds; arm-centred hover speeds if
        eta cannot hover."""
        eta = np.clip(np.asarray(eta_rad, dtype=float).reshape(2), self.u_min[4:], self.u_max[4:])
        try:
            w = self.model.hover_rotor_speeds(eta)
        except ValueError:
            w = self.model.hover_rotor_speeds(np.zeros(2))
        return np.r_[np.clip(w, self.u_min[:4], self.u_max[:4]), eta]

    def hover_state(self, position=(0.0, 0.0, 1.0), eta=(0.0, 0.0)) -> np.ndarray:
        x = np.zeros(NX)
        x[X_POS] = position
        x[X_QUAT] = [1.0, 0.0, 0.0, 0.0]
        x[X_ETA] = eta
        return x

    def ee_position_direction(self, x) -> tuple[np.ndarray, np.ndarray]:
        """End-effector position and x axis (world) of a state (17,)."""
        x = np.asarray(x, dtype=float).reshape(NX)
        p, R = self.model.ee_pose(np.r_[x[X_POS], x[X_QUAT], x[X_ETA]])
        return p, R[:, 0]

    def discrete_dynamics(
        self, x, u, f_ee_world=(0.0, 0.0, 0.0), f_dist_world=(0.0, 0.0, 0.0), m_dist_body=(0.0, 0.0, 0.0)
    ) -> np.ndarray:
        """f_d of the OCP (RK4 over step_s, quaternion renormalised) with a given end-effector force
        and disturbance wrench on the base."""
        th = self.theta
        wd = _wrench6(f_dist_world, m_dist_body)
        return np.asarray(
            self._ocp.f_disc(
                np.asarray(x, float), np.asarray(u, float), np.asarray(f_ee_world, float), th[32], th[33], wd
            )
        ).reshape(NX)

    def continuous_dynamics(
        self, x, u, f_ee_world=(0.0, 0.0, 0.0), f_dist_world=(0.0, 0.0, 0.0), m_dist_body=(0.0, 0.0, 0.0)
    ) -> np.ndarray:
        th = self.theta
        wd = _wrench6(f_dist_world, m_dist_body)
        return np.asarray(
            self._ocp.f_cont(
                np.asarray(x, float), np.asarray(u, float), np.asarray(f_ee_world, float), th[32], th[33], wd
            )
        ).reshape(NX)

    def dynamics_force(self, ref: NmpcReference) -> np.ndarray:
        """(N+1, 3) contact force F_c,dyn = i_c F_ref the OCP puts in each stage's dynamics (4-9)."""
        P = ref.stage_matrix(self.N)
        return np.asarray(self._ocp.force_dyn.map(self.N + 1)(P.T, self.theta)).T

    def objective(self, x_traj, u_traj, ref: NmpcReference) -> float:
        """The OCP objective (4-15) of a trajectory."""
        P = ref.stage_matrix(self.N)
        F_hat = np.asarray(ref.F_hat, float)
        total = 0.0  # (the disturbance wrench enters the dynamics, not the cost)
        for k in range(self.N):
            total += float(self._ocp.stage_cost(x_traj[k], u_traj[k], P[k], F_hat, self.theta))
        return total + float(self._ocp.term_cost(x_traj[self.N], P[self.N], F_hat, self.theta))

    def set_tuning(self, controller: ControllerParams) -> None:
        """Switch to another tuning (weights, contact constants, arm model gains) of the same
        horizon and step without rebuilding: they are runtime parameters."""
        if controller.nmpc.horizon_steps != self.N or controller.nmpc.step_s != self.step_s:
            raise ValueError("set_tuning: horizon_steps and step_s must match; build a new NmpcFF")
        self.theta = self._theta(controller)
        self.controller = controller

    def time_compiled_step(self) -> float:
        """Re-run the compiled RTI function on the inputs of the last compiled call and return
        its wall time in s (for benchmarks; the solver state is not changed)."""
        if not self.codegen:
            raise RuntimeError("time_compiled_step needs codegen=True")
        t = time.perf_counter()
        self._run()
        return time.perf_counter() - t

    def reset(self):
        """Forget the warm start and the failure history (a job in flight is waited for and
        dropped)."""
        job = getattr(self, "_job", None)
        if job is not None:
            self._worker.wait(None)
            self._job = None
        self._w_dist = np.zeros(6)  # [F_dist; M_dist] of the current solve
        self._Xg = None  # (N, 17): warm start x_1..x_N (last valid iterate)
        self._Ug = None  # (N, 6)
        self._x0_prev = None  # the x_0 that trajectory starts from
        self._pending_s = 0.0  # age of that iterate beyond one shift (failed steps since)
        self._hold_x = None  # the hover fallback's state, while steps fail
        self._shift_buf = np.empty((self.N + 1, NX))
        self._shift_cache = {}
        self._last_good: NmpcSolution | None = None
        self._since_good_s = 0.0
        self._fails = 0

    # -- the step ---------------------------------------------------------------------------------
    def _check_x0(self, x0) -> np.ndarray:
        x0 = np.array(x0, dtype=float)  # a copy
        if x0.shape != (NX,):
            raise ValueError(f"x0: shape {x0.shape}, expected ({NX},)")
        if not np.isfinite(x0).all():
            raise ValueError("x0: non-finite values")
        q = x0[X_QUAT]
        nq = math.sqrt(float(q @ q))
        if abs(nq - 1.0) > 1e-3:
            raise ValueError(f"x0: quaternion norm {nq:.6f}, expected a unit quaternion")
        q /= nq
        return x0

    def _shift_indices(self, stages: float):
        key = round(float(stages), 12)
        idx = self._shift_cache.get(key)
        if idx is None:
            N = self.N
            t = np.arange(1, N + 1) + stages  # new stage k+1 sits at old stage time k+1+stages
            i = np.minimum(np.floor(t).astype(int), N)
            a = np.clip(t - i, 0.0, 1.0)[:, None]
            tu = np.arange(N) + stages
            iu = np.minimum(np.floor(tu).astype(int), N - 1)
            au = np.clip(tu - iu, 0.0, 1.0)[:, None]
            idx = (i, np.minimum(i + 1, N), a, iu, np.minimum(iu + 1, N - 1), au)
            if len(self._shift_cache) < 64:
                self._shift_cache[key] = idx
        return idx

    def _shift(self, X: np.ndarray, U: np.ndarray, x0_prev: np.ndarray, stages: float):
        """A trajectory (states x_1..x_N after ``x0_prev``, inputs u_0..u_{N-1}) advanced by
        ``stages`` (fractional) stages: linear interpolation in stage time, held at the end;
        quaternions renormalised. Inputs are interpolated too (this is a warm start; for the
        'shifted' fallback the first input is taken from the held stage, see ``solve``)."""
        if stages <= 0.0:
            return X.copy(), U.copy()
        i, j, a, iu, ju, au = self._shift_indices(stages)
        Xf = self._shift_buf
        Xf[0] = x0_prev
        Xf[1:] = X
        Xs = Xf[i]
        Xs += a * (Xf[j] - Xs)
        q = Xs[:, X_QUAT]
        q /= np.sqrt(np.einsum("ij,ij->i", q, q))[:, None]
        Us = U[iu]
        Us += au * (U[ju] - Us)
        return Xs, Us

    @staticmethod
    def _align_quaternions(x0: np.ndarray, X: np.ndarray) -> None:
        """Flip the sign of planned quaternions in the other hemisphere from x0's (q and -q are
        the same attitude; an estimator may switch sign between calls), in place."""
        # the plan is continuous in time, so one test against x0 decides for all of it
        if float(X[0, X_QUAT] @ x0[X_QUAT]) < 0.0:
            X[:, X_QUAT] *= -1.0

    def _initial_guess(self, x0, P):
        """Inputs from the reference (clipped to the bounds), states by rolling the discrete
        dynamics forward from x0 (all gaps zero)."""
        Ug = np.clip(P[: self.N, 17:23], self.u_min, self.u_max)
        if self.initial_guess == "rollout":
            X = np.asarray(self._rollout(x0, Ug.T, P.T, self.theta, self._w_dist)).T
            if np.all(np.isfinite(X)):
                return X, Ug
        return np.tile(x0, (self.N, 1)), Ug

    def _load(self, x0, Xg, Ug, P, F_hat, step_size) -> None:
        """Write one step's inputs into the compiled function's buffers."""
        b_in = self._buf_in
        b_in[0][:] = x0
        b_in[1][:] = Xg.reshape(-1)  # (N, 17) C order == CasADi's column-major 17 x N
        b_in[2][:] = Ug.reshape(-1)
        b_in[3][:] = P.reshape(-1)
        b_in[4][:] = F_hat
        b_in[5][:] = self.theta
        b_in[5][36] = step_size
        b_in[6][:] = self._w_dist

    def _outputs(self, rc: int):
        """(X (N,17), U (N,6), cost, max_gap, status, iters) of the compiled call that returned
        ``rc``; X is None if the compiled function itself reported an error."""
        if rc != 0:
            return None, None, float("nan"), float("nan"), -1, -1
        b_out = self._buf_out
        status, iters = self._compiled.qp_info()[0:2]
        return (
            b_out[0].reshape(self.N, NX).copy(),
            b_out[1].reshape(self.N, NU).copy(),
            float(b_out[2][0]),
            float(b_out[3][0]),
            status,
            iters,
        )

    def _call(self, x0, Xg, Ug, P, F_hat, step_size=1.0):
        """One RTI step from the guess (Xg: x_1..x_N, Ug: u_0..u_{N-1}).
        Returns (X (N,17), U (N,6), cost, max_gap, status, iters); X is None if the compiled
        function itself reported an error."""
        if self.codegen:
            self._load(x0, Xg, Ug, P, F_hat, step_size)
            t = time.perf_counter()
            rc = self._run()
            self.last_compiled_call_s = time.perf_counter() - t
            return self._outputs(rc)
        wd = self._w_dist
        h, g, a, b, lbx, ubx, cost, gap = self._qp_build(x0, Xg.T, Ug.T, P.T, F_hat, self.theta, wd)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            sol = self._conic(h=h, g=g, a=a, lba=b, uba=b, lbx=lbx, ubx=ubx)
        st = self._conic.stats()
        status, iters = int(st.get("return_status", -1)), int(st.get("iter_count", -1))
        X, U = self._update(Xg.T, Ug.T, sol["x"], step_size)
        return np.asarray(X).T.copy(), np.asarray(U).T.copy(), float(cost), float(gap), status, iters

    def _begin(self, x0, ref: NmpcReference, shift_s, step_size) -> _Step:
        """Validate one step's inputs and form its warm start."""
        t0 = time.perf_counter()
        x0 = self._check_x0(x0)
        P = ref.stage_matrix(self.N)
        F_hat = np.asarray(ref.F_hat, dtype=float)
        if F_hat.shape != (3,) or not np.all(np.isfinite(F_hat)):
            raise ValueError(f"NmpcReference.F_hat: expected 3 finite numbers, got {ref.F_hat!r}")
        wd = self._w_dist
        for sl, name in ((slice(0, 3), "F_dist"), (slice(3, 6), "M_dist")):
            a = np.asarray(getattr(ref, name, (0.0, 0.0, 0.0)), dtype=float)
            if a.shape != (3,) or not np.all(np.isfinite(a)):
                raise ValueError(f"NmpcReference.{name}: expected 3 finite numbers, got {a!r}")
            wd[sl] = a
        if not 0.0 < step_size <= 1.0:
            raise ValueError(f"step_size must be in (0, 1], got {step_size!r}")
        shift = self.shift_s if shift_s is None else float(shift_s)
        if shift < 0.0 or not np.isfinite(shift):
            raise ValueError(f"shift_s must be a finite number >= 0, got {shift!r}")
        if self._Xg is None:
            Xg, Ug = self._initial_guess(x0, P)
        else:  # the last valid iterate, advanced by the time since it was computed
            Xg, Ug = self._shift(self._Xg, self._Ug, self._x0_prev, (self._pending_s + shift) / self.step_s)
            self._align_quaternions(x0, Xg)
        return _Step(t0, x0, P, F_hat, Xg, Ug, shift, float(step_size))

    def solve(
        self,
        x0,
        ref: NmpcReference,
        *,
        iterations: int = 1,
        shift_s: float | None = None,
        step_size: float = 1.0,
    ) -> NmpcSolution:
        """One RTI step from the measured state ``x0`` (17,) for the reference ``ref``.

        ``iterations`` > 1 runs that many SQP iterations at this x0 (tests, initialisation);
        ``shift_s`` is how far the previous solution is advanced for the warm start (default:
        ``self.shift_s``, one NMPC period); ``step_size`` in (0, 1] damps the SQP step (1: the
        plain Gauss–Newton RTI; see the module doc on local convergence). Never raises for numerical trouble (see the module
        doc for the fallbacks); raises ValueError for malformed inputs."""
        st = self._begin(x0, ref, shift_s, step_size)
        Xg, Ug = st.Xg, st.Ug
        out = None
        for _ in range(max(1, int(iterations))):
            out = self._call(st.x0, Xg, Ug, st.P, st.F_hat, step_size)
            if not _usable(out):
                break
            Xg, Ug = out[0], out[1]
        return self._conclude(st, out, time.perf_counter() - st.t0)

    def start(self, x0, ref: NmpcReference, *, shift_s: float | None = None) -> NmpcJob:
        """:meth:`solve` (one RTI iteration) in the background: the inputs are checked and the
        warm start formed now, in the caller's thread; the compiled step runs on the solver's
        worker thread, a POSIX thread of the compiled library that never takes the GIL
        (:class:`~dsam_companion.codegen.NativeWorker`); :meth:`NmpcJob.result` waits for it and concludes the step exactly as
        ``solve`` does. One job at a time: take its result before the next ``start``,
        ``solve`` or ``reset``. Without the compiled solver the step runs here and now."""
        if self._job is not None:
            raise RuntimeError("NmpcFF.start: the previous job's result() was not taken")
        if not self.codegen:
            return NmpcJob.finished(self.solve(x0, ref, shift_s=shift_s))
        st = self._begin(x0, ref, shift_s, 1.0)
        self._load(st.x0, st.Xg, st.Ug, st.P, st.F_hat, 1.0)
        if self._worker is None:
            self._worker = self._compiled.worker(self._run, self.worker_cpus)
        self._job = job = NmpcJob(self, st)
        self._worker.submit()
        return job

    def _collect(self, job: NmpcJob, timeout_s: float | None) -> NmpcSolution | None:
        if not self._worker.wait(timeout_s):
            return None
        rc, t_call0, t_call1, cpu_s = self._worker.result()
        self._job = None
        self.last_compiled_call_s = t_call1 - t_call0
        self.last_compiled_call_cpu_s = cpu_s
        st = job.step
        # the step's own time: from its start to the compiled call's end, plus the conclusion
        # (not the time the caller let the finished job wait)
        return self._conclude(st, self._outputs(rc), t_call1 - st.t0)

    def _conclude(self, st: _Step, out, elapsed_s: float) -> NmpcSolution:
        """The solution (or fallback) of a step whose last call returned ``out`` after
        ``elapsed_s`` of work; updates the warm start and the failure history. The solution's
        ``solve_time_s`` is ``elapsed_s`` plus this conclusion."""
        t = time.perf_counter()
        sol = self._conclude_step(st, out, elapsed_s)
        sol.solve_time_s += time.perf_counter() - t
        return sol

    def _conclude_step(self, st: _Step, out, elapsed_s: float) -> NmpcSolution:
        X, U, cost, gap, status, iters = out
        if self.inject_failure:
            status = INJECTED_FAILURE_STATUS
        finite = X is not None and _finite(X, U, cost)
        x0, shift = st.x0, st.shift_s
        qp_ok = status == 0 and finite
        late = elapsed_s > self.deadline_s
        if qp_ok:  # a valid iterate, even if late, is the next warm start
            self._Xg, self._Ug, self._x0_prev = X, U, x0
            self._pending_s = 0.0
        elif self._Xg is not None:  # keep the last valid iterate, remember it is older now
            self._pending_s += shift
        if qp_ok and not late:
            self._fails = 0
            self._since_good_s = 0.0
            self._hold_x = None
            sol = NmpcSolution(
                u0=U[0].copy(),
                x_traj=np.vstack([x0, X]),
                u_traj=U,
                status=status,
                status_str=STATUS_NAMES.get(status, f"hpipm_{status}"),
                ok=True,
                solve_time_s=elapsed_s,
                iterations=iters,
                cost=cost,
                max_gap=gap,
            )
            self._last_good = sol
            return sol
        return self._fallback(x0, shift, qp_ok, status, iters, cost, gap, elapsed_s)

    def _fallback(self, x0, shift, qp_ok, status, iters, cost, gap, elapsed_s) -> NmpcSolution:
        if qp_ok:
            reason = "late"
        elif status == 0:
            reason, status = "non_finite", -1
        else:
            reason = STATUS_NAMES.get(status, f"hpipm_{status}")
        self._fails += 1
        self._since_good_s += shift
        lg = self._last_good
        if lg is not None and self._fails <= self.max_shifted_fallbacks:
            stages = self._since_good_s / self.step_s
            Xs, _ = self._shift(lg.x_traj[1:], lg.u_traj, lg.x_traj[0], stages)
            # inputs as the last good plan holds them (zero-order hold over its stages) at the
            # times of the new stages; the first is the one to apply now
            held = np.minimum(np.floor(np.arange(self.N) + stages + 1e-9).astype(int), self.N - 1)
            Us = lg.u_traj[held]
            return NmpcSolution(
                u0=Us[0].copy(),
                x_traj=np.vstack([self._shift_x0(lg, stages), Xs]),
                u_traj=Us,
                status=status,
                status_str=reason,
                ok=False,
                solve_time_s=elapsed_s,
                iterations=iters,
                fallback_used="shifted",
                cost=cost,
                max_gap=gap,
            )
        u_h = self.hover_input(x0[X_ETA])
        if not qp_ok:  # too old to be a useful warm start: restart from x0 once a step works
            self._Xg = self._Ug = self._x0_prev = None
            self._pending_s = 0.0
        if self._hold_x is None:  # hold where the failure began, at rest: a reference that followed
            # the vehicle (x0 at every step) let it sink or drift without the inner loops noticing
            self._hold_x = np.array(x0, dtype=float)
            self._hold_x[X_VEL] = 0.0
            self._hold_x[X_OMEGA] = 0.0
            self._hold_x[X_ETA_DOT] = 0.0
        return NmpcSolution(
            u0=u_h.copy(),
            x_traj=np.tile(self._hold_x, (self.N + 1, 1)),
            u_traj=np.tile(u_h, (self.N, 1)),
            status=status,
            status_str=reason,
            ok=False,
            solve_time_s=elapsed_s,
            iterations=iters,
            fallback_used="hover",
            cost=cost,
            max_gap=gap,
        )

    def _shift_x0(self, sol: NmpcSolution, stages: float) -> np.ndarray:
        """The state of a plan at ``stages`` (fractional) stages after its start."""
        X = sol.x_traj
        k = min(int(np.floor(stages)), self.N)
        a = min(stages - k, 1.0) if k < self.N else 0.0
        x = (1.0 - a) * X[k] + a * X[min(k + 1, self.N)]
        x[X_QUAT] /= np.linalg.norm(x[X_QUAT])
        return x
