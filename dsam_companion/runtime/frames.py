"""What comes out of one tick of the companion core, transport-free.

The core's input is the one FC frame type, :class:`~dsam_companion.io.mavlink.SensorSample`
(SI units; its ``t_s`` on the core's FC clock, set by the runtime after :mod:`.fc_clock` checked
the stamp; in-process callers build it with ``SensorSample.at``). :class:`TickOutput` is what
the core asks the runtime to send and log after the frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from .statemachine import Event, State


def finite(a) -> bool:
    """Every number of ``a`` is finite (a sum is finite only then, short of overflow; ~5x
    cheaper than np.all(np.isfinite(a)) for a few numbers)."""
    return math.isfinite(float(np.add.reduce(np.asarray(a, dtype=float), axis=None)))


@dataclass(slots=True)
class TickOutput:
    t_s: float
    state: State
    rotor_speed_cmd_rad_s: np.ndarray | None  # None: send nothing (the FC's failsafe rules)
    joint_cmd_rad: np.ndarray | None
    events: list[Event]
    q_est: np.ndarray
    v_est: np.ndarray
    p_e_ref_world_m: np.ndarray
    n_e_ref_world: np.ndarray
    f_n_ref_n: float  # the reference normal force on the surface, N (0 outside contact)
    contact_indicator_ref: float  # 0..1: the reference expects contact
    nmpc_ok: bool
    nmpc_solved: bool
    f_ext_world_n: np.ndarray
    diagnostics: object = None  # the scheme's Diagnostics of this tick (None outside flight)
    # CRASHED: the runtime must force the FC's disarm (COMMAND_LONG ARM_DISARM param2 = 21196);
    # True on every tick in CRASHED, so a refused or lost disarm is asked again
    stop_motors: bool = False


class JointTracker:
    """alpha-beta tracker of the joint angles: smooth angle and rate from held encoder values.
    Critically damped g-h gains for theta = 0.8: alpha = 1 - theta^2, beta = (1 - theta)^2."""

    def __init__(self, alpha: float = 0.36, beta: float = 0.04):
        self.alpha, self.beta = alpha, beta
        self.eta = np.zeros(2)
        self.eta_dot = np.zeros(2)
        self.t: float | None = None

    def update(self, t_s: float, eta_meas: np.ndarray) -> None:
        if self.t is None:
            self.eta = np.array(eta_meas, dtype=float)
            self.t = t_s
            return
        dt = t_s - self.t
        self.t = t_s
        if dt <= 0:
            return
        pred = self.eta + dt * self.eta_dot
        r = eta_meas - pred
        self.eta = pred + self.alpha * r
        self.eta_dot = self.eta_dot + (self.beta / dt) * r
