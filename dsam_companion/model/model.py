"""The DSAM model's numeric API: CasADi functions built once per vehicle, called with numpy.

    model = DSAMModel(load_vehicle("sim_nominal"))
    M = model.mass_matrix(q)              # (8, 8)
    h = model.bias(q, v)                  # (8,)  C(q, v) v + g(q)
    vdot = model.forward_dynamics(q, v, tau)
    p_e, R_IE = model.ee_pose(q)          # world position of the end effector, rotation I<-E
    J_E = model.ee_jacobian(q)            # (6, 8): [world EE linear velocity; world arm angular velocity]

The underlying :class:`casadi.Function` objects are in ``model.fn`` (``fn.mass_matrix``, ...);
they accept SX/MX arguments too, so the NMPC builds its OCP on exactly this model.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..config.vehicle import VehicleParams
from . import dynamics as dyn
from .kinematics import NQ, NV, kinematics, q_dot
from .rotors import RotorMaps, rotor_maps
from .so3 import quat_to_rot_np


@dataclass(frozen=True)
class ModelFunctions:
    mass_matrix: ca.Function  # (q) -> M
    bias: ca.Function  # (q, v) -> C v + g
    coriolis: ca.Function  # (q, v) -> C v
    gravity: ca.Function  # (q) -> g
    forward_dynamics: ca.Function  # (q, v, tau) -> v_dot
    q_dot: ca.Function  # (q, v) -> q_dot
    ee_pose: ca.Function  # (q) -> (p_e (3), R_IE (3x3))
    ee_jacobian: ca.Function  # (q) -> J_E (6x8)
    arm_com: ca.Function  # (q) -> p_a world (3)
    energy: ca.Function  # (q, v) -> (kinetic, potential)


def _build(vehicle: VehicleParams) -> ModelFunctions:
    q = ca.SX.sym("q", NQ)
    v = ca.SX.sym("v", NV)
    tau = ca.SX.sym("tau", NV)
    k = kinematics(q, vehicle)
    M = dyn.mass_matrix(q, vehicle, k)
    cv = dyn.coriolis_times_v(q, v, vehicle, k)
    g = dyn.gravity(q, vehicle, k)
    vdot = ca.solve(M, tau - cv - g)
    T = 0.5 * ca.dot(v, M @ v)
    V = dyn.potential_energy(q, vehicle)
    opts = {"cse": True}
    return ModelFunctions(
        mass_matrix=ca.Function("mass_matrix", [q], [M], ["q"], ["M"], opts),
        bias=ca.Function("bias", [q, v], [cv + g], ["q", "v"], ["h"], opts),
        coriolis=ca.Function("coriolis", [q, v], [cv], ["q", "v"], ["Cv"], opts),
        gravity=ca.Function("gravity", [q], [g], ["q"], ["g"], opts),
        forward_dynamics=ca.Function(
            "forward_dynamics", [q, v, tau], [vdot], ["q", "v", "tau"], ["v_dot"], opts
        ),
        q_dot=ca.Function("q_dot", [q, v], [q_dot(q, v)], ["q", "v"], ["q_dot"], opts),
        ee_pose=ca.Function("ee_pose", [q], [k.p_e_world, k.R_IE], ["q"], ["p_e", "R_IE"], opts),
        ee_jacobian=ca.Function("ee_jacobian", [q], [k.J_E], ["q"], ["J_E"], opts),
        arm_com=ca.Function("arm_com", [q], [k.p_a_world], ["q"], ["p_a"], opts),
        energy=ca.Function("energy", [q, v], [T, V], ["q", "v"], ["T", "V"], opts),
    )


def _vec(x) -> np.ndarray:
    return np.asarray(x, dtype=float).reshape(-1)


class DSAMModel:
    """The controller's model of one vehicle (numpy in, numpy out)."""

    def __init__(self, vehicle: VehicleParams):
        self.vehicle = vehicle
        self.fn = _build(vehicle)
        self.rotors: RotorMaps = rotor_maps(vehicle)

    # -- dynamics ------------------------------------------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        return self.fn.mass_matrix(_vec(q)).full()

    def bias(self, q, v) -> np.ndarray:
        """C(q, v) v + g(q)."""
        return _vec(self.fn.bias(_vec(q), _vec(v)))

    def coriolis(self, q, v) -> np.ndarray:
        """C(q, v) v."""
        return _vec(self.fn.coriolis(_vec(q), _vec(v)))

    def gravity(self, q) -> np.ndarray:
        return _vec(self.fn.gravity(_vec(q)))

    def forward_dynamics(self, q, v, tau) -> np.ndarray:
        """v_dot = M^-1 (tau - C v - g); tau is generalized (2-15), external terms included."""
        return _vec(self.fn.forward_dynamics(_vec(q), _vec(v), _vec(tau)))

    def q_dot(self, q, v) -> np.ndarray:
        return _vec(self.fn.q_dot(_vec(q), _vec(v)))

    def energy(self, q, v) -> tuple[float, float]:
        """(kinetic, potential) energy in J; potential is zero at z = 0."""
        T, V = self.fn.energy(_vec(q), _vec(v))
        return float(T), float(V)

    # -- kinematics ----------------------------------------------------------------------------
    def ee_pose(self, q) -> tuple[np.ndarray, np.ndarray]:
        p, R = self.fn.ee_pose(_vec(q))
        return _vec(p), R.full()

    def ee_jacobian(self, q) -> np.ndarray:
        return self.fn.ee_jacobian(_vec(q)).full()

    def arm_com(self, q) -> np.ndarray:
        return _vec(self.fn.arm_com(_vec(q)))

    # -- actuation -----------------------------------------------------------------------------
    def generalized_force(self, q, torque_body_nm, force_body_n, tau_eta_nm=(0.0, 0.0), f_ee_world_n=None):
        """tau of 2-15 (+ J_P,E^T F for an end-effector force in the world frame)."""
        q = _vec(q)
        R_IB = quat_to_rot_np(q[3:7])
        tau = np.r_[R_IB @ _vec(force_body_n), _vec(torque_body_nm), _vec(tau_eta_nm)]
        if f_ee_world_n is not None:
            tau = tau + self.ee_jacobian(q)[:3].T @ _vec(f_ee_world_n)
        return tau

    def rotor_generalized_force(self, q, omega_rad_s, omega_dot_rad_s2=None, tau_eta_nm=(0.0, 0.0)):
        torque, force = self.rotors.body_wrench(omega_rad_s, omega_dot_rad_s2)
        return self.generalized_force(q, torque, force, tau_eta_nm)

    def hover_rotor_speeds(self, eta_rad) -> np.ndarray:
        """Rotor speeds (rad/s) from G~1^-1 that balance the weight and the arm's gravity torque
        with the base level and at rest, arm at ``eta_rad``."""
        q = np.r_[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, _vec(eta_rad)]
        g = self.gravity(q)
        w2 = self.rotors.speeds_squared_for(g[3:6], float(g[2]))
        if np.any(w2 < 0):
            raise ValueError(f"no hover with real rotor speeds at eta = {eta_rad}: w^2 = {w2}")
        return np.sqrt(w2)
