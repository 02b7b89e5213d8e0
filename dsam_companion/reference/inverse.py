"""From an end-effector reference to base-position, base-attitude and joint references with
consistent velocities and accelerations (the feed-forward the NMPC tracks).

The thesis uses the planner of its reference [63]; this is an inverse-kinematics solution
consistent with the model instead:

1. heading: psi = atan2(n_e,y, n_e,x), or the given psi when n_e is (near) vertical;
2. joints: eta2 from the trajectory (0 in every experiment of the thesis; it moves neither the
   EE position nor its direction); eta1 from the trajectory's schedule,
   or, where the trajectory leaves it free (``eta1_rad = None``), the angle that points the arm
   along n_e given the base attitude: eta1 = atan2(-n_B,z, n_B,x) with n_B = R_IB^T n_e;
3. base attitude: body z along the thrust the whole vehicle needs,
   T = m a_com + m g e3 - i_c f_n e_n  (composite CoG acceleration, reference contact force on
   the vehicle), body x in the heading plane (as 4-58 ... 4-60);
4. base position: p_b = p_e - R_IB (p_br + R_BA(eta) p_re);
5. 3. and 4. depend on each other through a_com: a fixed-point iteration on a fine time grid,
   with velocities and accelerations from central differences of the grid (so they are
   consistent with the positions to O(dt^2)); angular velocity omega_b = vee(R^T R_dot).
   The iteration is smoothed at ``smoothing_hz`` (2 Hz): the attitude-acceleration coupling
   makes plain iteration diverge above ~1 Hz. Measured residual (tests): the force the base
   must produce deviates from body z by < 2.5 % of the thrust (worst during min-jerk approaches),
   < 0.6 % on the eight.

Joint-input references (the NMPC's eta_r) are eta itself, or with ``arm_model_gains = (kp, kd)``
the set point of the PD arm model 4-13 that reproduces the reference joint motion,
eta + (eta_ddot + kd eta_dot) / kp.

Rotor-speed references are the G~1^-1 speeds of the reference's own inverse dynamics
(M v_dot + h - J_E^T F over the six base rows), clipped to the rotor limits.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from scipy.signal import butter, sosfiltfilt

from ..config.vehicle import VehicleParams
from ..model import DSAMModel
from ..model.contact import contact_indicator
from ..model.so3 import rot_to_quat_np as rot_to_quat
from ..model.state import NX as NX  # the 17-state x (re-exported by the reference package)
from .trajectories import Trajectory


def attitude_from_thrust(thrust_dir_world: np.ndarray, psi_rad: float) -> np.ndarray:
    """R_IB with body z along the thrust and body x in the vertical plane of heading psi."""
    z = thrust_dir_world / np.linalg.norm(thrust_dir_world)
    x_c = np.array([np.cos(psi_rad), np.sin(psi_rad), 0.0])
    y = np.cross(z, x_c)
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    return np.column_stack([x, y, z])


def attitudes_from_thrust(thrust_world: np.ndarray, psi_rad: np.ndarray) -> np.ndarray:
    """Vectorised :func:`attitude_from_thrust` over rows: (K, 3), (K,) -> (K, 3, 3)."""
    z = thrust_world / np.linalg.norm(thrust_world, axis=1, keepdims=True)
    x_c = np.stack([np.cos(psi_rad), np.sin(psi_rad), np.zeros_like(psi_rad)], axis=1)
    y = np.cross(z, x_c)
    y /= np.linalg.norm(y, axis=1, keepdims=True)
    x = np.cross(y, z)
    return np.stack([x, y, z], axis=2)


def _ry(a):
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


class TaskReference(NamedTuple):
    """The end-effector task at one time (:meth:`ReferenceTable.task_at`)."""

    p_e_ref_world_m: np.ndarray  # (3,)
    n_e_ref_world: np.ndarray  # (3,) unit
    f_n_ref_n: float
    contact_indicator: float


@dataclass(frozen=True)
class ReferenceTable:
    """A sampled full-state reference on a uniform grid; ``window`` interpolates it."""

    t_s: np.ndarray  # (K,)
    x_ref: np.ndarray  # (K, 17)
    a_b_world_mps2: np.ndarray  # (K, 3) base acceleration
    omega_dot_b_body_rad_s2: np.ndarray  # (K, 3)
    eta_ddot_rad_s2: np.ndarray  # (K, 2)
    u_ref: np.ndarray  # (K, 6): rotor speeds (rad/s), eta_r (rad)
    p_e_ref_world_m: np.ndarray  # (K, 3)
    n_e_ref_world: np.ndarray  # (K, 3)
    f_ref_world_n: np.ndarray  # (K, 3): reference contact force on the vehicle, i_c f_n e_n
    f_n_ref_n: np.ndarray  # (K,) reference normal-force magnitude (not scaled by i_c)
    contact_indicator: np.ndarray  # (K,)
    p_c_world_m: np.ndarray  # (K, 3)
    e_n_world: np.ndarray  # (K, 3)

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0])

    @property
    def duration_s(self) -> float:
        return float(self.t_s[-1])

    def window(self, t0_s: float, n_stages: int, step_s: float) -> ReferenceWindow:
        """The reference at t0 + k step for k = 0 ... n_stages-1 (clamped at the end)."""
        ts = t0_s + step_s * np.arange(n_stages)
        return self.at(ts)

    def task_at(self, t_s: float) -> TaskReference:
        """The end-effector task at one time (what a flight record keeps per tick): the same
        interpolation as :meth:`at`, without building a whole window."""
        row, sl = self._row(t_s)
        n = row[sl["n_e_ref_world"]]
        return TaskReference(
            row[sl["p_e_ref_world_m"]],
            n / math.sqrt(float(n @ n)),
            float(row[sl["f_n_ref_n"]][0]),
            float(row[sl["contact_indicator"]][0]),
        )

    def base_position_at(self, t_s: float) -> np.ndarray:
        """The reference base position (world, m) at one time: the interpolation of :meth:`at`."""
        row, sl = self._row(t_s)
        return row[sl["x_ref"]][0:3]

    def _row(self, t_s: float) -> tuple[np.ndarray, dict[str, slice]]:
        """One row of the packed table, linearly interpolated at t (clamped to the table)."""
        u = min(max(float(t_s) / self.dt_s, 0.0), len(self.t_s) - 1.000001)
        i = int(u)
        w = u - i
        packed, sl = self._packed
        return (1.0 - w) * packed[i] + w * packed[i + 1], sl

    @functools.cached_property
    def _packed(self) -> tuple[np.ndarray, dict[str, slice]]:
        """Every per-sample field (all but ``t_s``) side by side in one (K, 48) matrix, so that a
        window is one interpolation instead of twelve (the NMPC tick's reference costs less in the
        loop), and a single time one row."""
        cols, slices, c = [], {}, 0
        for name in (f.name for f in dataclasses.fields(self) if f.name != "t_s"):
            a = getattr(self, name)
            a = a[:, None] if a.ndim == 1 else a
            slices[name] = slice(c, c + a.shape[1])
            c += a.shape[1]
            cols.append(a)
        return np.ascontiguousarray(np.hstack(cols)), slices

    def interpolate(self, rows: np.ndarray, ts) -> np.ndarray:
        """Rows (K, m) given at this table's sample times, linearly interpolated at the times
        ``ts`` (clamped to the table) -> (len(ts), m): the lerp of :meth:`at`, for any matrix
        aligned with the samples (the NMPC's stage table packs its own)."""
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        u = np.clip(ts / self.dt_s, 0.0, len(self.t_s) - 1.000001)
        i = np.floor(u).astype(int)
        w = (u - i)[:, None]
        return (1 - w) * rows[i] + w * rows[i + 1]

    def at(self, ts) -> ReferenceWindow:
        ts = np.atleast_1d(np.asarray(ts, dtype=float))
        packed, sl = self._packed
        rows = self.interpolate(packed, ts)  # the same lerp, all fields at once
        f = {name: rows[:, s] for name, s in sl.items()}
        x = f["x_ref"]
        x[:, 6:10] /= np.linalg.norm(x[:, 6:10], axis=1, keepdims=True)
        n = f["n_e_ref_world"]
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        f["f_n_ref_n"] = f["f_n_ref_n"][:, 0]
        f["contact_indicator"] = f["contact_indicator"][:, 0]
        return ReferenceWindow(t_s=ts, **f)


@dataclass(frozen=True)
class ReferenceWindow:
    """Per-stage reference arrays (stage first), the input the NMPC and the inner loops take."""

    t_s: np.ndarray
    x_ref: np.ndarray
    a_b_world_mps2: np.ndarray
    omega_dot_b_body_rad_s2: np.ndarray
    eta_ddot_rad_s2: np.ndarray
    u_ref: np.ndarray
    p_e_ref_world_m: np.ndarray
    n_e_ref_world: np.ndarray
    f_ref_world_n: np.ndarray
    f_n_ref_n: np.ndarray
    contact_indicator: np.ndarray
    p_c_world_m: np.ndarray
    e_n_world: np.ndarray


def _vee(S: np.ndarray) -> np.ndarray:
    return 0.5 * np.stack(
        [S[..., 2, 1] - S[..., 1, 2], S[..., 0, 2] - S[..., 2, 0], S[..., 1, 0] - S[..., 0, 1]], -1
    )


def _sample_targets(trajectory: Trajectory, t: np.ndarray, transition_width_m: float) -> dict:
    """The task of ``trajectory`` at every time of ``t``: EE position and direction, the joint
    angle it asks (NaN: free), the contact surface and the reference force on it, the yaw."""
    targets = [trajectory(float(tk)) for tk in t]
    p_e = np.array([g.p_e_world_m for g in targets])
    n_e = np.array([g.n_e_world for g in targets])
    eta1 = np.array([np.nan if g.eta1_rad is None else g.eta1_rad for g in targets])
    eta2 = np.array([g.eta2_rad for g in targets])
    f_n = np.array([g.f_n_ref_n for g in targets])
    p_c = np.array([g.p_c_world_m for g in targets])
    e_n = np.array([g.e_n_world for g in targets])
    psi = np.empty(len(t))
    for k, g in enumerate(targets):
        horiz = np.hypot(g.n_e_world[0], g.n_e_world[1])
        psi[k] = np.arctan2(g.n_e_world[1], g.n_e_world[0]) if horiz > 1e-3 else g.psi_rad
    psi = np.unwrap(psi)
    d_pen_ref = np.einsum("ij,ij->i", p_c - p_e, e_n)
    i_c = np.array([float(contact_indicator(d, transition_width_m)) for d in d_pen_ref])
    f_ref = (i_c * f_n)[:, None] * e_n
    return dict(
        p_e=p_e, n_e=n_e, eta1=eta1, eta2=eta2, f_n=f_n, p_c=p_c, e_n=e_n, psi=psi, i_c=i_c, f_ref=f_ref
    )


def _base_motion(tg: dict, vehicle: VehicleParams, dt_s: float, iterations: int, smoothing_hz: float):
    """The base attitude R (K, 3, 3), position p_b and joint angle eta1 that put the EE on the
    task while the rotors' thrust balances the composite CoG's motion and the contact force."""
    p_e, n_e, eta1, psi, f_ref = tg["p_e"], tg["n_e"], tg["eta1"], tg["psi"], tg["f_ref"]
    K = len(p_e)
    arm = vehicle.arm
    m_b, m_a = vehicle.base.mass_kg, arm.mass_kg
    m = m_b + m_a
    g_vec = np.array([0.0, 0.0, vehicle.gravity_mps2])
    free = np.isnan(eta1)

    def arm_offsets(eta1_now):
        R_BA = np.array([_ry(a) for a in eta1_now])  # eta2 turns neither point (on the arm x axis)
        return (
            arm.p_br_body_m + np.einsum("kij,j->ki", R_BA, arm.p_re_arm_m),
            arm.p_br_body_m + np.einsum("kij,j->ki", R_BA, arm.p_ra_arm_m),
        )

    def eta1_from_direction(R):
        n_B = np.einsum("kji,kj->ki", R, n_e)
        return np.where(free, np.arctan2(-n_B[:, 2], n_B[:, 0]), eta1)

    # The composite CoG sits at p_e - R c with c = r_be - (m_a/m) r_ba (body frame), so a_com
    # contains d^2(R c)/dt^2: the attitude appears on both sides. Plain iteration amplifies the
    # grid's highest frequencies (second differences), so each iterate's thrust direction is
    # passed through a zero-phase low-pass (smoothing_hz) before the attitude is rebuilt.
    sos = butter(2, smoothing_hz, fs=1.0 / dt_s, output="sos")
    R = attitudes_from_thrust(np.tile([0.0, 0.0, 1.0], (K, 1)), psi)
    for _ in range(iterations):
        eta1 = eta1_from_direction(R)
        r_be, r_ba = arm_offsets(eta1)
        p_b = p_e - np.einsum("kij,kj->ki", R, r_be)
        p_com = p_b + (m_a / m) * np.einsum("kij,kj->ki", R, r_ba)
        a_com = np.gradient(np.gradient(p_com, dt_s, axis=0), dt_s, axis=0)
        thrust = m * a_com + m * g_vec - f_ref
        thrust = sosfiltfilt(sos, thrust, axis=0, padtype="constant") if K > 30 else thrust
        R = attitudes_from_thrust(thrust, psi)
    eta1 = eta1_from_direction(R)
    r_be, _ = arm_offsets(eta1)
    p_b = p_e - np.einsum("kij,kj->ki", R, r_be)
    return R, p_b, eta1


def _rotor_references(model: DSAMModel, vehicle: VehicleParams, q_v_vdot, R, f_ref) -> np.ndarray:
    """(K, 4) rotor speeds of the reference's inverse dynamics, within the rotors' range."""
    rotors = model.rotors
    w_lo, w_hi = vehicle.rotors.speed_min_rad_s, vehicle.rotors.speed_max_rad_s
    p_b, quat, eta, v_b, omega, eta_dot, a_b, omega_dot, eta_ddot = q_v_vdot
    w = np.empty((len(p_b), 4))
    for k in range(len(p_b)):
        q = np.r_[p_b[k], quat[k], eta[k]]
        v = np.r_[v_b[k], omega[k], eta_dot[k]]
        vdot = np.r_[a_b[k], omega_dot[k], eta_ddot[k]]
        J = model.ee_jacobian(q)
        gen = model.mass_matrix(q) @ vdot + model.bias(q, v) - J[:3].T @ f_ref[k]
        force_body_z = (R[k].T @ gen[:3])[2]
        w2 = rotors.speeds_squared_for(gen[3:6], force_body_z)
        w[k] = np.sqrt(np.clip(w2, w_lo**2, w_hi**2))
    return w


def build_reference(
    trajectory: Trajectory,
    vehicle: VehicleParams,
    duration_s: float,
    *,
    dt_s: float = 0.005,
    transition_width_m: float = 0.01,
    arm_model_gains: tuple[float, float] | None = None,
    iterations: int = 5,
    smoothing_hz: float = 2.0,
    model: DSAMModel | None = None,
) -> ReferenceTable:
    """Sample ``trajectory`` on [0, duration_s] and solve for the full-state reference."""
    if duration_s <= 0 or dt_s <= 0:
        raise ValueError("duration_s and dt_s must be positive")
    model = model or DSAMModel(vehicle)
    K = int(round(duration_s / dt_s)) + 1
    t = dt_s * np.arange(K)
    tg = _sample_targets(trajectory, t, transition_width_m)
    R, p_b, eta1 = _base_motion(tg, vehicle, dt_s, iterations, smoothing_hz)
    v_b = np.gradient(p_b, dt_s, axis=0)
    a_b = np.gradient(v_b, dt_s, axis=0)
    R_dot = np.gradient(R, dt_s, axis=0)
    omega = _vee(np.einsum("kji,kjl->kil", R, R_dot))
    omega_dot = np.gradient(omega, dt_s, axis=0)
    eta = np.c_[eta1, tg["eta2"]]
    eta_dot = np.gradient(eta, dt_s, axis=0)
    eta_ddot = np.gradient(eta_dot, dt_s, axis=0)
    quat = rot_to_quat(R)
    for k in range(1, K):  # continuous sign
        if quat[k] @ quat[k - 1] < 0:
            quat[k] = -quat[k]
    x_ref = np.c_[p_b, v_b, quat, omega, eta, eta_dot]
    f_ref = tg["f_ref"]
    u_ref = np.empty((K, 6))
    motion = (p_b, quat, eta, v_b, omega, eta_dot, a_b, omega_dot, eta_ddot)
    u_ref[:, :4] = _rotor_references(model, vehicle, motion, R, f_ref)
    u_ref[:, 4:] = eta
    if arm_model_gains is not None:  # the PD set point (4-13) that produces the reference motion
        kp, kd = arm_model_gains
        u_ref[:, 4:] = eta + (eta_ddot + kd * eta_dot) / kp
    p_e, n_e, f_n, i_c, p_c, e_n = (tg[k] for k in ("p_e", "n_e", "f_n", "i_c", "p_c", "e_n"))
    return ReferenceTable(
        t_s=t,
        x_ref=x_ref,
        a_b_world_mps2=a_b,
        omega_dot_b_body_rad_s2=omega_dot,
        eta_ddot_rad_s2=eta_ddot,
        u_ref=u_ref,
        p_e_ref_world_m=p_e,
        n_e_ref_world=n_e,
        f_ref_world_n=f_ref,
        f_n_ref_n=f_n,
        contact_indicator=i_c,
        p_c_world_m=p_c,
        e_n_world=e_n,
    )
