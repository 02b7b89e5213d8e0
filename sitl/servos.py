"""Dynamixel-like joint position servos (not the PD law 4-13 the NMPC assumes).

Per joint, at the firmware rate ``control_rate_hz`` (zero-order hold in between):

1. encoder: theta_enc = tick * round(eta / tick) (``encoder_ticks_per_rev``, 4096 by default);
2. velocity estimate: difference of encoder readings, first-order low-pass at
   ``velocity_filter_cutoff_hz``;
3. profile: the set point slews towards the goal at no more than ``profile_velocity_rad_s``. The
   goal is held as the goal-position register holds it: clipped to the joint limits and rounded
   to the encoder tick (the nearest tick inside the limits), so a settled joint reads its goal
   exactly instead of hunting between the two ticks around it;
4. position loop: omega_des = clip(k_pos (set point - theta_enc), +-velocity_limit);
5. velocity PI loop: tau_cmd = clip(k_v e + integral, +-torque_limit), integral += k_i e T_s
   clamped to the torque limit (anti-windup);
6. current/torque lag: the applied torque follows tau_cmd with ``torque_time_constant_s``
   (exact first-order update per physics step).

The torque acts between base and arm about the joint axis (generalized force on the joint row
only). Gearbox viscous friction and soft end stops beyond the vehicle's joint limits are added
as joint torques as well. ``torque_enabled = False`` makes the joints limp (only friction and
end stops act), like Dynamixel's Torque Enable register.
"""

from __future__ import annotations

import math

import numpy as np

from dsam_companion.config.sitl import ServoParams
from dsam_companion.config.vehicle import VehicleParams


class ServoPair:
    def __init__(self, params: ServoParams, vehicle: VehicleParams):
        p = params
        self.params = p
        self.tick = p.tick_rad
        self.Ts = 1.0 / p.control_rate_hz
        self.alpha = 1.0 - math.exp(-2.0 * math.pi * p.velocity_filter_cutoff_hz * self.Ts)
        self.kp = float(p.position_gain_per_s)
        self.vlim = float(p.velocity_limit_rad_s)
        self.pv = float(p.profile_velocity_rad_s)
        self.kv = [float(x) for x in p.velocity_gain_nm_s_per_rad]
        self.ki = [float(x) for x in p.velocity_integral_gain_nm_per_rad]
        self.tlim = [float(x) for x in p.torque_limit_nm]
        self.visc = [float(x) for x in p.viscous_friction_nm_s_per_rad]
        self.k_stop = float(p.joint_stop_stiffness_nm_per_rad)
        self.c_stop = float(p.joint_stop_damping_nm_s_per_rad)
        self.lo = [float(x) for x in vehicle.arm.joint_min_rad]
        self.hi = [float(x) for x in vehicle.arm.joint_max_rad]
        self.t_e = float(p.torque_time_constant_s)
        self.torque_enabled = True
        self._lag_h = None
        self._lag = 0.0
        self.reset([0.0, 0.0], [0.0, 0.0])

    def reset(self, eta, hold_torque_nm) -> None:
        """Servos at rest at ``eta`` already producing ``hold_torque_nm`` (integrators preloaded):
        goal and set point on the tick the encoder reads at ``eta``, so no position error."""
        self.goal_command = [self._clip_goal(float(eta[j]), j) for j in range(2)]
        self.goal = [self.register_goal(self.goal_command[j], j) for j in range(2)]
        self.setpoint = list(self.goal)
        self.enc_prev = [self.quantise(float(eta[j])) for j in range(2)]
        self.vel_est = [0.0, 0.0]
        self.integ = [max(-self.tlim[j], min(self.tlim[j], float(hold_torque_nm[j]))) for j in range(2)]
        self.tau_cmd = list(self.integ)
        self.tau = list(self.integ)
        self.omega_des = [0.0, 0.0]
        self.next_update_s = 0.0

    def quantise(self, x: float) -> float:
        return self.tick * round(x / self.tick)

    def _clip_goal(self, x: float, j: int) -> float:
        if not math.isfinite(x):
            raise ValueError(f"joint command must be finite, got {x}")
        return self.lo[j] if x < self.lo[j] else self.hi[j] if x > self.hi[j] else x

    def register_goal(self, x: float, j: int) -> float:
        """Joint j's goal ``x`` as the goal-position register holds it: clipped to the joint
        limits, then the nearest tick, moved one tick inwards where that lies beyond a limit."""
        tick = self.tick
        n = round(self._clip_goal(x, j) / tick)
        if tick * n > self.hi[j]:
            n -= 1
        elif tick * n < self.lo[j]:
            n += 1
        return tick * n

    def set_goal(self, eta_goal) -> None:
        """New goal: ``goal_command`` clipped to the joint limits (what the PD model arm
        follows), ``goal`` that on the tick grid (what the firmware's loops follow)."""
        self.goal_command = [self._clip_goal(float(eta_goal[0]), 0), self._clip_goal(float(eta_goal[1]), 1)]
        self.goal = [self.register_goal(self.goal_command[0], 0), self.register_goal(self.goal_command[1], 1)]

    def control(self, eta) -> None:
        """One firmware tick with the true joint angles ``eta`` (read through the encoder)."""
        Ts = self.Ts
        tick = self.tick
        alpha = self.alpha
        enc_prev = self.enc_prev
        vel = self.vel_est
        on = self.torque_enabled
        step = self.pv * Ts
        kp = self.kp
        vlim = self.vlim
        for j in (0, 1):
            enc = tick * round(eta[j] / tick)
            vel[j] += alpha * ((enc - enc_prev[j]) / Ts - vel[j])
            enc_prev[j] = enc
            if not on:
                self.integ[j] = 0.0
                self.tau_cmd[j] = 0.0
                self.setpoint[j] = enc
                self.omega_des[j] = 0.0
                continue
            sp = self.setpoint[j]
            dg = self.goal[j] - sp
            sp += step if dg > step else -step if dg < -step else dg
            self.setpoint[j] = sp
            wd = kp * (sp - enc)
            wd = vlim if wd > vlim else -vlim if wd < -vlim else wd
            self.omega_des[j] = wd
            e = wd - vel[j]
            lim = self.tlim[j]
            it = self.integ[j] + self.ki[j] * e * Ts
            it = lim if it > lim else -lim if it < -lim else it
            self.integ[j] = it
            u = self.kv[j] * e + it
            self.tau_cmd[j] = lim if u > lim else -lim if u < -lim else u

    def advance_torque(self, h: float) -> None:
        if self._lag_h != h:
            self._lag = 1.0 - math.exp(-h / self.t_e)
            self._lag_h = h
        a = self._lag
        self.tau[0] += a * (self.tau_cmd[0] - self.tau[0])
        self.tau[1] += a * (self.tau_cmd[1] - self.tau[1])

    def joint_torque(self, eta, eta_dot) -> tuple[float, float]:
        """Total joint torques (motor + gearbox friction + end stops) at angles/rates given."""
        t0 = self.tau[0] - self.visc[0] * eta_dot[0]
        t1 = self.tau[1] - self.visc[1] * eta_dot[1]
        lo = self.lo
        hi = self.hi
        x0 = eta[0]
        x1 = eta[1]
        if x0 > hi[0] or x0 < lo[0] or x1 > hi[1] or x1 < lo[1]:
            t0 += self._stop(x0, eta_dot[0], 0)
            t1 += self._stop(x1, eta_dot[1], 1)
        return t0, t1

    def _stop(self, x: float, xd: float, j: int) -> float:
        if x > self.hi[j]:
            return -self.k_stop * (x - self.hi[j]) - (self.c_stop * xd if xd > 0.0 else 0.0)
        if x < self.lo[j]:
            return -self.k_stop * (x - self.lo[j]) - (self.c_stop * xd if xd < 0.0 else 0.0)
        return 0.0

    def state(self) -> dict[str, np.ndarray]:
        return {
            "goal_rad": np.array(self.goal),
            "setpoint_rad": np.array(self.setpoint),
            "encoder_rad": np.array(self.enc_prev),
            "velocity_estimate_rad_s": np.array(self.vel_est),
            "velocity_command_rad_s": np.array(self.omega_des),
            "torque_command_nm": np.array(self.tau_cmd),
            "torque_nm": np.array(self.tau),
        }
