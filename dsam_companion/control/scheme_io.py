"""The interface types of a scheme (:mod:`.schemes`): what a tick takes (:class:`ControlInput`)
and returns (:class:`Command` with its :class:`Diagnostics`), and what it needs of the NMPC and
the reference."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..estimation.wrench import WrenchEstimate
from ..model.state import x_from_qv
from .allocation import AllocationResult
from .indi import VirtualInputs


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
