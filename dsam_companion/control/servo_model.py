"""An internal model of the arm's position servos: the joint acceleration the goals sent will
produce, for the whole-body INDI laws (4-41, 4-50) in place of the PD arm model 4-37.

Why: a position-servoed joint (Dynamixel-like: set-point slew, position loop, PI velocity loop,
current limit) does not follow 4-37, so the whole-body laws' coupling terms
M13 (eta_ddot_cmd - eta_ddot_f) and M23 (...) act on an acceleration the arm never has and make
the whole-body laws worse than the decoupled ones when the arm moves fast.

The model (parameters ``config.controller.ServoModelParams``, the servo's control table) runs
each joint's cascade at the servo's own rate against the joint's inertia about its axis (from the
vehicle's arm: I_yy + m |p_ra|^2 for joint 1, I_xx for joint 2), with no gravity and no base
motion: the servo's integral holds those, and the goal's effect on the acceleration is what the
whole-body terms need. Its joint angle is pulled towards the measured one by
``observer_gain`` per tick, so it cannot drift away from the arm; its joint rate is its own
(the cascade's position loop brings it back with the angle). The measured rate is not used: on
the vehicle it is the companion's tracker on the encoders (200 Hz, held between samples, a few ms
late), which lags the joint by about 24 ms with errors of 0.5 rad/s RMS at +-45 deg, 1 Hz, and
the velocity loop turns a rate error into acceleration (k_v / inertia, about 50 /s on the
nominal arm): pulled towards that rate, the model's acceleration was off by more than the
joint's own (RMS), and the whole-body laws flew worse than the decoupled ones on the estimate.
For the same reason the model's joint rate (``eta_dot``) is the NMPC's x0 joint rate, under
either coupling (``Scheme.nmpc_initial_state``): planned from the tracker's late rate, NMPC-FF
(no inner loops) lost the 0.5 kg arm's 2 Hz swing on the estimate within 2.4 s.
Use: ``acceleration()`` before a tick's laws (the response to the goals sent up to the last
tick, i.e. what the joint does now), ``step(goal, eta, eta_dot, dt_s)`` after it with the goal
this tick sends.

The same cascade inverted gives the servo goal (controller ``[servo_model] goal``,
:func:`inverse_goal`): the goal under which the servos follow a joint trajectory (the plan's or
its joint reference) instead of lagging it, so that the base coupling, where the whole-body
laws help, is what separates whole-body from decoupled control.
"""

from __future__ import annotations

import math

import numpy as np

from ..config.controller import ServoModelParams
from ..config.vehicle import VehicleParams
from ..model.state import X_ETA, X_ETA_DOT


def joint_inertias_kgm2(vehicle: VehicleParams) -> np.ndarray:
    """The arm's inertia about joint 1 (body y through the shoulder) and joint 2 (the arm's x)."""
    arm = vehicle.arm
    inertia = np.asarray(arm.inertia_arm_kgm2, dtype=float)
    r = np.asarray(arm.p_ra_arm_m, dtype=float)
    i1 = inertia[1, 1] + arm.mass_kg * float(r[0] ** 2 + r[2] ** 2)
    i2 = inertia[0, 0] + arm.mass_kg * float(r[1] ** 2 + r[2] ** 2)
    return np.array([i1, i2])


class ServoModel:
    """The two joints' servo cascades (module doc)."""

    def __init__(self, params: ServoModelParams, vehicle: VehicleParams):
        self.p = params
        self.inertia_kgm2 = joint_inertias_kgm2(vehicle)
        self.Ts = 1.0 / params.control_rate_hz
        self._vel_alpha = 1.0 - math.exp(-2.0 * math.pi * params.velocity_filter_cutoff_hz * self.Ts)
        self._torque_alpha = 1.0 - math.exp(-self.Ts / params.torque_time_constant_s)
        self.kv = np.asarray(params.velocity_gain_nm_s_per_rad, dtype=float)
        self.ki = np.asarray(params.velocity_integral_gain_nm_per_rad, dtype=float)
        self.tlim = np.asarray(params.torque_limit_nm, dtype=float)
        self.initialised = False

    def reset(self, eta_rad: np.ndarray | None = None) -> None:
        """At rest at ``eta_rad`` (None: at the first measured joints of :meth:`step`)."""
        self.initialised = eta_rad is not None
        e = np.zeros(2) if eta_rad is None else np.asarray(eta_rad, dtype=float).copy()
        self.setpoint = e.copy()
        self.eta = e.copy()
        self.eta_dot = np.zeros(2)
        self.vel_est = np.zeros(2)
        self.integ = np.zeros(2)
        self.torque = np.zeros(2)
        self.eta_ddot = np.zeros(2)

    def acceleration(self) -> np.ndarray:
        """The joint acceleration (rad/s^2) the model's servos produce now."""
        return self.eta_ddot if self.initialised else np.zeros(2)

    def step(self, goal_rad, eta_rad, eta_dot_rad_s, dt_s: float) -> None:
        """Advance by ``dt_s`` with ``goal_rad`` sent; pull the model's angle towards the
        measured joints first. ``eta_dot_rad_s`` (the measured rate) sets the rate only at the
        first step (module doc: why not after)."""
        eta_m = np.asarray(eta_rad, dtype=float)
        if not self.initialised:
            self.reset(eta_m)
            self.eta_dot = np.asarray(eta_dot_rad_s, dtype=float).copy()
        self.eta += self.p.observer_gain * (eta_m - self.eta)
        goal = np.asarray(goal_rad, dtype=float)
        n = max(1, int(round(dt_s / self.Ts)))
        h = dt_s / n
        acc_sum = np.zeros(2)
        for _ in range(n):
            acc_sum += self._substep(goal, h)
        self.eta_ddot = acc_sum / n

    def _substep(self, goal: np.ndarray, h: float) -> np.ndarray:
        p = self.p
        step = p.profile_velocity_rad_s * h
        self.setpoint += np.clip(goal - self.setpoint, -step, step)
        self.vel_est += self._vel_alpha * (self.eta_dot - self.vel_est)
        w_des = np.clip(
            p.position_gain_per_s * (self.setpoint - self.eta),
            -p.velocity_limit_rad_s,
            p.velocity_limit_rad_s,
        )
        e = w_des - self.vel_est
        self.integ = np.clip(self.integ + self.ki * e * h, -self.tlim, self.tlim)
        tau_cmd = np.clip(self.kv * e + self.integ, -self.tlim, self.tlim)
        self.torque += self._torque_alpha * (tau_cmd - self.torque)
        acc = self.torque / self.inertia_kgm2
        self.eta = self.eta + h * self.eta_dot + 0.5 * h * h * acc
        self.eta_dot = self.eta_dot + h * acc
        return acc


def plan_joints_at(x_traj: np.ndarray, stage: np.ndarray, step_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The plan's joint angles (rad) and rates (rad/s) at the fractional stage ``stage`` (one per
    joint), cubic Hermite between the plan's states (angle and rate of both ends), held at the
    plan's last state beyond it."""
    x = x_traj
    eta, eta_dot = np.empty(2), np.empty(2)
    for j in range(2):
        i = min(int(stage[j]), len(x) - 2)
        s = min(stage[j] - i, 1.0)
        p0, p1 = x[i, X_ETA][j], x[i + 1, X_ETA][j]
        m0, m1 = step_s * x[i, X_ETA_DOT][j], step_s * x[i + 1, X_ETA_DOT][j]
        s2, s3 = s * s, s * s * s
        eta[j] = (
            (2 * s3 - 3 * s2 + 1) * p0 + (s3 - 2 * s2 + s) * m0 + (-2 * s3 + 3 * s2) * p1 + (s3 - s2) * m1
        )
        d = (6 * s2 - 6 * s) * p0 + (3 * s2 - 4 * s + 1) * m0 + (-6 * s2 + 6 * s) * p1 + (3 * s2 - 2 * s) * m1
        eta_dot[j] = d / step_s
    return eta, eta_dot


def inverse_goal(params: ServoModelParams, x_traj: np.ndarray, ahead_s: float, step_s: float) -> np.ndarray:
    """The position goal (rad) under which the servos follow the joint trajectory of
    ``x_traj`` ((N + 1, 17) states ``step_s`` apart: a plan or its reference): its angle plus its
    rate / k_pos at the time the goal acts (``ahead_s`` after the first state), the lead bounded
    by what the servo can ask (velocity_limit / k_pos).

    Why this inverse: the position loop asks omega_des = k_pos (set point - eta), and the PI
    velocity loop follows omega_des with no first-order lag (its integral drives the filtered
    velocity onto the demand; what is left is second order, a few per cent at 1 Hz), so
    eta_dot = k_pos (goal - eta) and goal = eta + eta_dot / k_pos. The plan's angle a fixed time
    ahead (``goal = "plan_lead"``) is that only to first order; its curvature term (lead^2 / 2 *
    eta_ddot) is 0.025 rad at +-45 deg, 1 Hz. Measured on the SITL's servo alone, a 1 Hz +-45 deg
    sinusoid on the nominal arm: eta1 RMS error 0.018 rad with a 40 ms lead, 0.0056 rad with this
    goal."""
    stage = np.full(2, ahead_s / step_s)
    eta, eta_dot = plan_joints_at(x_traj, stage, step_s)
    k = params.position_gain_per_s
    lead = np.clip(eta_dot / k, -params.velocity_limit_rad_s / k, params.velocity_limit_rad_s / k)
    return eta + lead
