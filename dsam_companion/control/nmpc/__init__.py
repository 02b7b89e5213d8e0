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
        (the tables' Q_eta_ddot; docs/thesis-deviations.md), relative to that of the reference (zero for a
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

Modules
-------
:mod:`.ocp` the optimal control problem (symbolic dynamics, cost, bounds, QP assembly, the
theta layout); :mod:`.solver` :class:`NmpcFF` (compile, solve / RTI, the worker thread and its
timing); :mod:`.warm_start` the shifted warm start and quaternion alignment; :mod:`.fallback`
the shifted and hover fallbacks; :mod:`.solution` :class:`NmpcSolution`. The reference a solve
takes, :class:`NmpcReference`, and its stage layout live in
:mod:`dsam_companion.reference.window`; the state layout in :mod:`dsam_companion.model.state`.
"""

from ...model.state import NX, X_ETA, X_ETA_DOT, X_OMEGA, X_POS, X_QUAT, X_VEL
from ...reference.window import NP, NU, WINDOW_FIELDS, NmpcReference, StageTable
from .ocp import NTHETA, U_ETA_REF, U_ROTORS
from .solution import INJECTED_FAILURE_STATUS, STATUS_NAMES, NmpcSolution
from .solver import NmpcFF, NmpcJob

__all__ = [
    "INJECTED_FAILURE_STATUS",
    "NP",
    "NTHETA",
    "NU",
    "NX",
    "STATUS_NAMES",
    "U_ETA_REF",
    "U_ROTORS",
    "WINDOW_FIELDS",
    "X_ETA",
    "X_ETA_DOT",
    "X_OMEGA",
    "X_POS",
    "X_QUAT",
    "X_VEL",
    "NmpcFF",
    "NmpcJob",
    "NmpcReference",
    "NmpcSolution",
    "StageTable",
]
