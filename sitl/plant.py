"""The SITL plant: the "real world" the controllers fly in (the role SimScape played in the thesis).

    plant = Plant(vehicle, sitl_params, seed=0)
    plant.reset(q0, v0, omega_rotor0)                  # or plant.reset() (level at the origin)
    w_hover = plant.hover_rotor_speeds()               # the plant's own physics, not the model's
    for _ in range(n):
        plant.step(rotor_speed_cmd_rad_s, joint_cmd_rad, dt_s)   # dt_s = k physics steps
        batch = plant.sensors()                        # new IMU/mocap/joint/rotor samples + truth
    plant.state                                        # ground truth now

Physics per step h = 1 / physics.rate_hz (``semi_implicit``): servo firmware tick (ZOH torque),
rotor wrench (thrust incl. body y, moment arms, drag, spin-up, gyroscopic), disturbances, the
landing gear on the floor when ``ground.enabled`` (``world.Ground``: explicit spring-damper
feet with anchor-spring Coulomb friction), the RNEA bias and the factorised forward dynamics
(``rigid_body``), symplectic Euler with the end-effector contact force solved implicitly (``world.solve_contact``), quaternion updated by the exponential
map and renormalised; rotor speeds and servo torque lags advance exactly. ``rk4`` integrates the
same forces with classical Runge-Kutta (explicit contact: for accuracy checks in free flight).

The plant's true vehicle is the given vehicle with ``sitl.mismatch`` applied
(:func:`true_vehicle`); the controllers keep the nominal one.
"""

from __future__ import annotations

import dataclasses
import math
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from dsam_companion.config.core import vary
from dsam_companion.config.sitl import MismatchParams, SitlParams
from dsam_companion.config.vehicle import VehicleParams

from .rigid_body import RigidBodyDynamics
from .rotors import RotorSet
from .sensors import (
    ImuModel,
    ImuSample,
    JointEncoderModel,
    JointSample,
    MocapModel,
    MocapSample,
    RotorSample,
    RotorTelemetryModel,
)
from .servos import ServoPair
from .world import Disturbances, Ground, Surface, active_surfaces, solve_contact


def true_vehicle(vehicle: VehicleParams, mismatch: MismatchParams) -> VehicleParams:
    """The vehicle the plant simulates: ``vehicle`` with the mismatch factors applied."""
    if mismatch.is_nominal:
        return vehicle
    r = vehicle.rotors
    return vary(
        vehicle,
        **{
            "arm.mass_kg": vehicle.arm.mass_kg * mismatch.arm_mass_scale,
            "arm.inertia_arm_kgm2": np.asarray(vehicle.arm.inertia_arm_kgm2) * mismatch.arm_inertia_scale,
            "rotors.thrust_coeff_n_per_rad2_s2": np.asarray(r.thrust_coeff_n_per_rad2_s2)
            * mismatch.thrust_coeff_scale,
            "rotors.drag_coeff_nm_per_rad2_s2": np.asarray(r.drag_coeff_nm_per_rad2_s2)
            * mismatch.drag_coeff_scale,
            "rotors.time_constant_s": np.asarray(r.time_constant_s) * mismatch.rotor_time_constant_scale,
        },
    )


@dataclass(frozen=True)
class ContactState:
    active: bool
    surface: str  # name of the (first) touching surface, "" if none
    penetration_m: float
    normal_force_world_n: np.ndarray
    friction_force_world_n: np.ndarray
    p_ee_world_m: np.ndarray
    v_ee_world_mps: np.ndarray
    n_ee_world: np.ndarray  # (3,) the end effector's x axis (pointing direction) in the world


@dataclass(frozen=True)
class PlantState:
    """Ground truth at ``t_s``; ``v_dot`` is the acceleration over the last step."""

    t_s: float
    q: np.ndarray  # (9,) [p_b world, q_IB wxyz, eta]
    v: np.ndarray  # (8,) [v_b world, omega_b body, eta_dot]
    v_dot: np.ndarray  # (8,)
    rotor_speed_rad_s: np.ndarray  # (4,)
    rotor_speed_cmd_rad_s: np.ndarray  # (4,) after clipping to the limits
    joint_torque_nm: np.ndarray  # (2,) total joint torque (servo + friction + end stops)
    servo: dict  # servo internals, see ServoPair.state()
    contact: ContactState
    disturbance_force_world_n: np.ndarray
    disturbance_torque_body_nm: np.ndarray
    gyro_bias_rad_s: np.ndarray
    accel_bias_mps2: np.ndarray
    ground_force_world_n: np.ndarray = field(default_factory=lambda: np.zeros(3))  # landing gear, total
    ground_feet_in_contact: int = 0


@dataclass(frozen=True)
class TruthLog:
    """Ground truth recorded at each IMU sample's physical time (rows), beside the measurements."""

    t_s: np.ndarray  # (N,)
    q: np.ndarray  # (N, 9)
    v: np.ndarray  # (N, 8)
    v_dot: np.ndarray  # (N, 8)
    rotor_speed_rad_s: np.ndarray  # (N, 4)
    joint_torque_nm: np.ndarray  # (N, 2)
    contact_normal_force_world_n: np.ndarray  # (N, 3)
    contact_friction_force_world_n: np.ndarray  # (N, 3)
    p_ee_world_m: np.ndarray  # (N, 3)
    disturbance_force_world_n: np.ndarray  # (N, 3)
    gyro_bias_rad_s: np.ndarray  # (N, 3)
    accel_bias_mps2: np.ndarray  # (N, 3)
    ground_force_world_n: np.ndarray  # (N, 3) landing-gear force on the base (zero without ground)

    _COLS = (
        ("t_s", 1),
        ("q", 9),
        ("v", 8),
        ("v_dot", 8),
        ("rotor_speed_rad_s", 4),
        ("joint_torque_nm", 2),
        ("contact_normal_force_world_n", 3),
        ("contact_friction_force_world_n", 3),
        ("p_ee_world_m", 3),
        ("disturbance_force_world_n", 3),
        ("gyro_bias_rad_s", 3),
        ("accel_bias_mps2", 3),
        ("ground_force_world_n", 3),
    )

    @classmethod
    def from_rows(cls, rows: list) -> TruthLog:
        width = sum(n for _, n in cls._COLS)
        a = np.array(rows, dtype=float).reshape(len(rows), width)
        out = {}
        i = 0
        for name, n in cls._COLS:
            out[name] = a[:, i] if n == 1 else a[:, i : i + n]
            i += n
        return cls(**out)

    def __len__(self) -> int:
        return self.t_s.shape[0]


@dataclass(frozen=True)
class SensorBatch:
    imu: list[ImuSample] = field(default_factory=list)
    mocap: list[MocapSample] = field(default_factory=list)
    joints: list[JointSample] = field(default_factory=list)
    rotors: list[RotorSample] = field(default_factory=list)
    truth: TruthLog | None = None


class Plant:
    def __init__(
        self, vehicle: VehicleParams, sitl_params: SitlParams, seed: int = 0, *, sample_sensors: bool = True
    ):
        if not isinstance(vehicle, VehicleParams):
            raise TypeError("vehicle must be a VehicleParams (dsam_companion.config.vehicle.load_vehicle)")
        if not isinstance(sitl_params, SitlParams):
            raise TypeError("sitl_params must be a SitlParams (dsam_companion.config.sitl.load_sitl)")
        self.nominal_vehicle = vehicle
        self.params = sitl_params
        # False: no sensor samples (IMU, mocap, encoders, rotor telemetry, the truth rows of
        # ``sensors``) for a caller that feeds back the true state and never reads them; the
        # physics is the same (the sensors have their own random streams)
        self.sample_sensors = bool(sample_sensors)
        self.vehicle = true_vehicle(vehicle, sitl_params.mismatch)
        self.dyn = RigidBodyDynamics(self.vehicle)
        self.rotors = RotorSet(self.vehicle)
        self.h = 1.0 / sitl_params.physics.rate_hz
        self._ih = sitl_params.physics.rate_hz
        self.integrator = sitl_params.physics.integrator
        sv = sitl_params.servos
        self.pd_model_arm = sv.model == "pd_model"
        if self.pd_model_arm and self.integrator != "semi_implicit":
            raise ValueError("servos.model = 'pd_model' needs physics.integrator = 'semi_implicit'")
        self._pd_kp, self._pd_kd = float(sv.pd_model_kp_per_s2), float(sv.pd_model_kd_per_s)
        self.gyroscopic = sitl_params.physics.rotor_gyroscopic
        self.surfaces = [Surface(s) for s in sitl_params.world.surfaces]
        self.ground = Ground(sitl_params.ground) if sitl_params.ground.enabled else None
        self.seed = seed
        self.reset()

    # ------------------------------------------------------------------------------------------
    # set-up
    # ------------------------------------------------------------------------------------------
    def reset(self, q0=None, v0=None, omega_rotor0=None, t0_s: float = 0.0) -> None:
        """Start at q0 (default: origin, level, arm at 0), v0 (default rest) with rotor speeds
        ``omega_rotor0`` (default: the plant's hover speeds at q0). Servos start holding q0's
        joint angles against gravity; sensors and disturbances restart from ``seed``."""
        q = np.array([0, 0, 0, 1, 0, 0, 0, 0, 0], dtype=float) if q0 is None else np.array(q0, dtype=float)
        v = np.zeros(8) if v0 is None else np.array(v0, dtype=float)
        if q.shape != (9,) or not np.all(np.isfinite(q)):
            raise ValueError(f"q0 must be 9 finite numbers [p_b, q_IB wxyz, eta], got shape {q.shape}")
        if v.shape != (8,) or not np.all(np.isfinite(v)):
            raise ValueError(f"v0 must be 8 finite numbers [v_b, omega_b, eta_dot], got shape {v.shape}")
        nq = float(np.linalg.norm(q[3:7]))
        if abs(nq - 1.0) > 1e-3:
            raise ValueError(f"q0's quaternion must be unit length, got norm {nq:.6g}")
        q[3:7] /= nq
        self._q = [float(x) for x in q]
        self._v = [float(x) for x in v]
        self._k = 0
        self._t0 = float(t0_s)
        self._vdot = [0.0] * 8
        w = self._initial_rotor_speeds(q, omega_rotor0)
        self._w = [float(x) for x in w]
        self._w_cmd = list(self._w)
        # servos holding the plant's own gravity joint torque at q0
        p = self.params
        self.servos = ServoPair(p.servos, self.vehicle)
        g = self.dyn.gravity(q)
        self.servos.reset(q[7:9], g[6:8])
        self._servo_next = 0
        self._servo_every = max(1, round(p.physics.rate_hz / p.servos.control_rate_hz))
        self._tau_joint = (0.0, 0.0)
        # randomness
        ss = np.random.SeedSequence(self.seed)
        r_imu, r_mocap, r_joint, r_rotor, r_dist = (np.random.default_rng(s) for s in ss.spawn(5))
        self.imu = ImuModel(p.imu, r_imu)
        self.mocap = MocapModel(p.mocap, r_mocap, faults=p.faults)
        self.joint_encoders = JointEncoderModel(p.joint_encoders, p.servos.tick_rad, r_joint)
        self.rotor_telemetry = RotorTelemetryModel(p.rotor_telemetry, r_rotor)
        dist = p.disturbances
        fault_pulse = p.faults.torque_pulse()  # [faults] torque pulse: one more torque pulse
        if fault_pulse is not None:
            dist = dataclasses.replace(dist, torque_pulses=(*dist.torque_pulses, fault_pulse))
        self.disturbances = Disturbances(dist, r_dist)
        d = self.disturbances
        self._has_disturbances = bool(
            d.has_gust or d.fp or d.tp or any(x != 0.0 for x in d.wind) or any(x != 0.0 for x in d.torque)
        )
        self._next_imu = self._t0
        self._imu_period = self.imu.period_s
        self._joint_period = self.joint_encoders.period_s
        self._rotor_period = self.rotor_telemetry.period_s
        self._g = self.dyn.g
        self._next_joint = self._t0
        self._next_rotor = self._t0
        self._q_imu: deque = deque()
        self._q_joint: deque = deque()
        self._q_rotor: deque = deque()
        self._q_mocap: deque = deque()
        self._truth: deque = deque()
        self._reset_contact()
        if self.ground is not None:
            self.ground.reset()
        self.contact_solver_failures = 0
        self._state_cache = None

    def _initial_rotor_speeds(self, q, omega_rotor0) -> np.ndarray:
        """``omega_rotor0`` checked, or (None) the plant's hover speeds at q (the weight split
        evenly where there is no level hover)."""
        if omega_rotor0 is None:
            try:
                return self.hover_rotor_speeds(q)
            except ValueError:  # no level hover at this pose: start from the weight split evenly
                G = self.rotors.wrench_map()
                return np.full(4, math.sqrt(self.dyn.m * self.dyn.g / float(np.sum(G[5]))))
        w = np.asarray(omega_rotor0, dtype=float)
        if w.shape != (4,) or not np.all(np.isfinite(w)):
            raise ValueError(f"omega_rotor0 must be 4 finite rotor speeds, got shape {w.shape}")
        return w

    def _reset_contact(self) -> None:
        """No contact and no disturbance in the last step."""
        self._contact_n = (0.0, 0.0, 0.0)
        self._contact_f = (0.0, 0.0, 0.0)
        self._contact_d = 0.0
        self._contact_name = ""
        self._contact_v = None
        self._dist_F = (0.0, 0.0, 0.0)
        self._dist_T = (0.0, 0.0, 0.0)

    @property
    def t_s(self) -> float:
        return self._t0 + self._k * self.h

    # ------------------------------------------------------------------------------------------
    # plant's own physics helpers
    # ------------------------------------------------------------------------------------------
    def mass_matrix(self, q) -> np.ndarray:
        return self.dyn.mass_matrix(q)

    def bias(self, q, v) -> np.ndarray:
        return self.dyn.bias(q, v)

    def gravity(self, q) -> np.ndarray:
        return self.dyn.gravity(q)

    def rotor_wrench_map(self) -> np.ndarray:
        """6x4: w^2 -> [torque B; force B] of the true rotors (moment arms, drag, body y)."""
        return self.rotors.wrench_map()

    def hover_rotor_speeds(self, q=None) -> np.ndarray:
        """Rotor speeds for hover at pose q (default: the current pose) with a level base: solve
        the plant's own reduced 4x4 map [body torque; thrust z] w^2 = [g_torque(q); m g]."""
        q = np.array(self._q if q is None else q, dtype=float)
        G = self.rotors.wrench_map()
        Gr = np.vstack([G[0:3], G[5:6]])
        g = self.dyn.gravity(q)
        rhs = np.r_[g[3:6], self.dyn.m * self.dyn.g]
        w2 = np.linalg.solve(Gr, rhs)
        if np.any(w2 < 0.0):
            raise ValueError(f"no hover with non-negative rotor speeds at this pose (w^2 = {w2})")
        return np.sqrt(w2)

    def ground_rest_pose(self, x_m: float = 0.0, y_m: float = 0.0, yaw_rad: float = 0.0, eta_rad=(0.0, 0.0)):
        """q of the vehicle standing level on its gear at (x, y) with heading ``yaw_rad`` (the
        static sink of the gear included, equal load per foot). Raises if there is no ground, or
        if the arm pose ``eta_rad`` puts the tool tip under the floor (the vehicle could not
        stand there: the tip's contact would start deep in the floor and throw it up)."""
        if self.ground is None:
            raise ValueError("this SITL parameter set has no ground (ground.enabled = false)")
        z = self.ground.rest_height_m(self.dyn.m, self.dyn.g)
        c, s = math.cos(0.5 * yaw_rad), math.sin(0.5 * yaw_rad)
        e1, e2 = (float(e) for e in eta_rad)
        q = np.array([x_m, y_m, z, c, 0.0, 0.0, s, e1, e2])
        kin = self.dyn.kin(q)
        R, re = kin[0], kin[6]
        tip_z = z + R[6] * re[0] + R[7] * re[1] + R[8] * re[2]
        floor = self.ground.height
        if tip_z < floor:
            raise ValueError(
                f"arm pose eta = ({e1:g}, {e2:g}) rad puts the tool tip {100.0 * (floor - tip_z):.1f} cm "
                f"under the floor (tip z {tip_z:.4f} m, floor z {floor:g} m): a vehicle standing on "
                "its gear needs the tool tip at or above the floor"
            )
        return q

    def energy(self) -> tuple[float, float]:
        """(kinetic, potential) energy of the current state, from the body velocities."""
        return self.dyn.kinetic_energy(self._q, self._v), self.dyn.potential_energy(self._q)

    def set_servo_torque_enabled(self, enabled: bool) -> None:
        """Dynamixel Torque Enable: False makes the joints limp (friction and end stops only)."""
        sv = self.servos
        sv.torque_enabled = bool(enabled)
        if not enabled:  # the motor current stops at once
            sv.tau = [0.0, 0.0]
            sv.tau_cmd = [0.0, 0.0]
            sv.integ = [0.0, 0.0]
        else:  # restart holding the present angles
            sv.setpoint = [sv.register_goal(self._q[7], 0), sv.register_goal(self._q[8], 1)]
            sv.goal = list(sv.setpoint)
            sv.goal_command = list(sv.setpoint)

    # ------------------------------------------------------------------------------------------
    # stepping
    # ------------------------------------------------------------------------------------------
    def step(self, rotor_speed_cmd_rad_s, joint_cmd_rad=None, dt_s: float | None = None) -> None:
        """Advance by ``dt_s`` (a whole number of physics steps; default one) holding the rotor
        speed commands (clipped to the limits) and the joint goal (None: keep the last goal)."""
        if len(rotor_speed_cmd_rad_s) != 4:
            raise ValueError(f"rotor_speed_cmd_rad_s must have 4 entries, got {len(rotor_speed_cmd_rad_s)}")
        self._w_cmd = self.rotors.clip_command(rotor_speed_cmd_rad_s)
        if joint_cmd_rad is not None:
            if len(joint_cmd_rad) != 2:
                raise ValueError(f"joint_cmd_rad must have 2 entries, got {len(joint_cmd_rad)}")
            self.servos.set_goal(joint_cmd_rad)
        if dt_s is None:
            n = 1
        else:
            x = float(dt_s) / self.h
            n = round(x)
            if n < 1 or abs(x - n) > 1e-6 * max(1.0, x):
                raise ValueError(
                    f"dt_s = {dt_s} must be a positive whole multiple of the physics step {self.h:g} s"
                )
        sub = self._substep_semi_implicit if self.integrator == "semi_implicit" else self._substep_rk4
        for _ in range(n):
            sub()

    def hold_still(self, dt_s: float) -> None:
        """Advance the clock by ``dt_s`` (a whole number of physics steps) with the vehicle held
        still at its pose, as on a stand: velocity and acceleration zero, rotor speeds and joint
        angles as they are, no dynamics, no contact, no disturbance. The sensors sample that pose
        (the IMU reads gravity's reaction with its noise and bias). Used to let an estimator
        settle before an experiment that starts in the air
        (``experiments.core_loop.settle_at_rest``)."""
        x = float(dt_s) / self.h
        n = round(x)
        if n < 1 or abs(x - n) > 1e-6 * max(1.0, x):
            raise ValueError(
                f"dt_s = {dt_s} must be a positive whole multiple of the physics step {self.h:g} s"
            )
        self._v = [0.0] * 8
        self._vdot = [0.0] * 8
        kin = self.dyn.kin(self._q)
        for _ in range(n):
            if self.sample_sensors:
                self._sample_sensors(self._t0 + self._k * self.h, self._vdot, kin[0], kin[6])
            self._k += 1

    def _servo_and_forces(self, t: float):
        """Servo tick (if due), joint torques at the start of the step, disturbances."""
        sv = self.servos
        q = self._q
        if self._k >= self._servo_next:
            sv.control(q[7:9])
            self._servo_next = self._k + self._servo_every
        v = self._v
        t1, t2 = sv.joint_torque(q[7:9], v[6:8])
        self._tau_joint = (t1, t2)
        sv.advance_torque(self.h)
        F_d, T_d = self.disturbances.sample(t, self.h)
        self._dist_F = F_d
        self._dist_T = T_d
        return t1, t2, F_d, T_d

    def _substep_semi_implicit(self) -> None:
        h = self.h
        k = self._k
        t = self._t0 + k * h
        q = self._q
        v = self._v
        dyn = self.dyn
        tj1, tj2, F_d, T_d = self._joint_torques_and_disturbances(k, t, q, v)
        # rotors: exact first-order update, mean spin-up rate over the step
        w0 = self._w
        w1 = self.rotors.advance(w0, self._w_cmd, h)
        ih = self._ih
        wd = ((w1[0] - w0[0]) * ih, (w1[1] - w0[1]) * ih, (w1[2] - w0[2]) * ih, (w1[3] - w0[3]) * ih)
        (Frx, Fry, Frz), (Trx, Try, Trz) = self.rotors.wrench(w0, wd, (v[3], v[4], v[5]), self.gyroscopic)
        kin = dyn.kin(q)
        R = kin[0]
        b = dyn.bias_fast(kin, v)
        Fdx, Fdy, Fdz = F_d
        if self.ground is not None:  # landing gear: explicit spring-damper feet with friction
            (gx, gy, gz), (gtx, gty, gtz) = self.ground.wrench(q, v, R)
            Frx += gx
            Fry += gy
            Frz += gz
            Trx += gtx
            Try += gty
            Trz += gtz
        f = (
            Frx + R[0] * Fdx + R[3] * Fdy + R[6] * Fdz - b[0],
            Fry + R[1] * Fdx + R[4] * Fdy + R[7] * Fdz - b[1],
            Frz + R[2] * Fdx + R[5] * Fdy + R[8] * Fdz - b[2],
            Trx + T_d[0] - b[3],
            Try + T_d[1] - b[4],
            Trz + T_d[2] - b[5],
            tj1 - b[6],
            tj2 - b[7],
        )
        fac = dyn.factor(kin)
        a = dyn.solve(kin, fac, f)
        if self.pd_model_arm:
            a = self._pd_model_joints(kin, fac, a, q, v)
        aBx, aBy, aBz = a[0], a[1], a[2]
        # world linear acceleration
        ax = R[0] * aBx + R[1] * aBy + R[2] * aBz
        ay = R[3] * aBx + R[4] * aBy + R[5] * aBz
        az = R[6] * aBx + R[7] * aBy + R[8] * aBz
        vn = [
            v[0] + h * ax,
            v[1] + h * ay,
            v[2] + h * az,
            v[3] + h * a[3],
            v[4] + h * a[4],
            v[5] + h * a[5],
            v[6] + h * a[6],
            v[7] + h * a[7],
        ]
        if self.surfaces:
            self._contact_step(kin, fac, vn)
        else:
            self._contact_n = self._contact_f = (0.0, 0.0, 0.0)
            self._contact_name = ""
        vdot = [
            (vn[0] - v[0]) * ih,
            (vn[1] - v[1]) * ih,
            (vn[2] - v[2]) * ih,
            (vn[3] - v[3]) * ih,
            (vn[4] - v[4]) * ih,
            (vn[5] - v[5]) * ih,
            (vn[6] - v[6]) * ih,
            (vn[7] - v[7]) * ih,
        ]
        if self.sample_sensors:
            self._sample_sensors(t, vdot, R, kin[6])
        _advance_positions(q, vn, h)
        self._v = vn
        self._vdot = vdot
        self._w = w1
        self._k += 1

    def _joint_torques_and_disturbances(self, k: int, t: float, q, v):
        """(tj1, tj2, F_d, T_d) of step k: the servo firmware tick (zero-order hold) and the joint
        torques at the start of the step (zero for the 'pd_model' arm, whose torques follow from
        the rest of the generalized force), and the disturbance force (world) and torque (body)."""
        h = self.h
        sv = self.servos
        if self.pd_model_arm:
            tj1 = tj2 = 0.0  # computed later, once the rest of the generalized force is known
        else:
            if k >= self._servo_next:
                sv.control(q[7:9])
                self._servo_next = k + self._servo_every
            tj1, tj2 = sv.joint_torque(q[7:9], v[6:8])
            self._tau_joint = (tj1, tj2)
            sv.advance_torque(h)
        if self._has_disturbances:
            F_d, T_d = self.disturbances.sample(t, h)
            self._dist_F = F_d
            self._dist_T = T_d
        else:
            F_d = T_d = (0.0, 0.0, 0.0)
        return tj1, tj2, F_d, T_d

    def _pd_model_joints(self, kin, fac, a0, q, v) -> list:
        """servos.model = 'pd_model': the joint torques that make eta_ddot = kp (goal - eta) -
        kd eta_dot exactly this step (the accelerations are linear in them: a = a0 + M^-1 S tau,
        S the joint rows), and the accelerations they give."""
        dyn = self.dyn
        c1 = dyn.solve(kin, fac, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0))
        c2 = dyn.solve(kin, fac, (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0))
        g1, g2 = self.servos.goal_command
        kp, kd = self._pd_kp, self._pd_kd
        r1 = kp * (g1 - q[7]) - kd * v[6] - a0[6]
        r2 = kp * (g2 - q[8]) - kd * v[7] - a0[7]
        a11, a12, a21, a22 = c1[6], c2[6], c1[7], c2[7]  # the joint block of M^-1 (s.p.d.)
        det = a11 * a22 - a12 * a21
        t1 = (a22 * r1 - a12 * r2) / det
        t2 = (a11 * r2 - a21 * r1) / det
        self._tau_joint = (t1, t2)
        return [a0[i] + c1[i] * t1 + c2[i] * t2 for i in range(8)]

    def _contact_step(self, kin, fac, vn) -> None:
        """Implicit contact at the end effector: modifies ``vn`` in place."""
        h = self.h
        q = self._q
        R, _, u2, _, _, se, re, _, _, _ = kin
        pB = (
            R[0] * re[0] + R[1] * re[1] + R[2] * re[2],
            R[3] * re[0] + R[4] * re[1] + R[5] * re[2],
            R[6] * re[0] + R[7] * re[1] + R[8] * re[2],
        )
        pe = (q[0] + pB[0], q[1] + pB[1], q[2] + pB[2])
        ve = _ee_velocity(R, u2, se, re, vn)
        speed = math.sqrt(ve[0] * ve[0] + ve[1] * ve[1] + ve[2] * ve[2])
        cands = active_surfaces(self.surfaces, pe, 2.0 * h * speed + 1e-6)
        if not cands:
            self._contact_v = None
            self._contact_n = self._contact_f = (0.0, 0.0, 0.0)
            self._contact_name = ""
            self._contact_d = 0.0
            return
        # W = h J M^-1 J^T (3x3, world): the velocity change of the end effector per unit world
        # force over the step, of this step's configuration, as the velocity update below is.
        # The solved end velocity is then the end effector's true velocity, so the friction force
        # the solve returns (opposing that velocity) never does positive work.
        W = self._contact_mass_matrix(kin, fac)
        sol = solve_contact(cands, ve, W, h, v_start=self._contact_v)
        if not sol.converged:
            self.contact_solver_failures += 1
        x = self._generalized_accel_of_ee_force(kin, fac, sol.force_world_n)
        vn[0] += h * (R[0] * x[0] + R[1] * x[1] + R[2] * x[2])
        vn[1] += h * (R[3] * x[0] + R[4] * x[1] + R[5] * x[2])
        vn[2] += h * (R[6] * x[0] + R[7] * x[1] + R[8] * x[2])
        vn[3] += h * x[3]
        vn[4] += h * x[4]
        vn[5] += h * x[5]
        vn[6] += h * x[6]
        vn[7] += h * x[7]
        self._contact_v = sol.velocity_world_mps  # warm start of the next solve
        self._record_contact(sol)

    def _generalized_accel_of_ee_force(self, kin, fac, F) -> list:
        """M^-1 J_E^T F: the generalized acceleration (linear part in B) of the world force F
        at the end effector."""
        R, _, u2, _, _, se, re, _, _, _ = kin
        sex, sey, sez = se
        rex, rey, rez = re
        u2x, _, u2z = u2
        Fx = R[0] * F[0] + R[3] * F[1] + R[6] * F[2]
        Fy = R[1] * F[0] + R[4] * F[1] + R[7] * F[2]
        Fz = R[2] * F[0] + R[5] * F[1] + R[8] * F[2]
        nx = sey * Fz - sez * Fy
        ny = sez * Fx - sex * Fz
        nz = sex * Fy - sey * Fx
        return self.dyn.solve(
            kin,
            fac,
            (
                Fx,
                Fy,
                Fz,
                rey * Fz - rez * Fy,
                rez * Fx - rex * Fz,
                rex * Fy - rey * Fx,
                ny,
                u2x * nx + u2z * nz,
            ),
        )

    def _contact_mass_matrix(self, kin, fac) -> list:
        """W = h J M^-1 J^T (9 floats, row major, world): column k is the end effector's velocity
        change over the step under a unit world force along e_k."""
        h = self.h
        R, _, u2, _, _, se, re, _, _, _ = kin
        sex, sey, sez = se
        rex, rey, rez = re
        u2x, _, u2z = u2
        dyn = self.dyn
        W = [0.0] * 9
        for k in range(3):
            Fx, Fy, Fz = R[3 * k], R[3 * k + 1], R[3 * k + 2]  # R^T e_k
            nx = sey * Fz - sez * Fy
            ny = sez * Fx - sex * Fz
            nz = sex * Fy - sey * Fx
            x = dyn.solve(
                kin,
                fac,
                (
                    Fx,
                    Fy,
                    Fz,
                    rey * Fz - rez * Fy,
                    rez * Fx - rex * Fz,
                    rex * Fy - rey * Fx,
                    ny,
                    u2x * nx + u2z * nz,
                ),
            )
            aw = _ee_velocity_B(R, u2, se, re, x)
            W[k] = h * aw[0]
            W[3 + k] = h * aw[1]
            W[6 + k] = h * aw[2]
        return W

    def _record_contact(self, sol) -> None:
        """The contact forces of this step (summed over the surfaces) and the first touching one."""
        nx = ny = nz = fx = fy = fz = 0.0
        name = ""
        dmax = 0.0
        for s, d0, Fn, Ff, fn in sol.per_surface:
            nx += Fn[0]
            ny += Fn[1]
            nz += Fn[2]
            fx += Ff[0]
            fy += Ff[1]
            fz += Ff[2]
            if fn > 0.0 and not name:
                name = s.name
                dmax = d0
        self._contact_n = (nx, ny, nz)
        self._contact_f = (fx, fy, fz)
        self._contact_name = name
        self._contact_d = dmax

    # ------------------------------------------------------------------------------------------
    # RK4 (explicit; accuracy checks)
    # ------------------------------------------------------------------------------------------
    def _accel(self, q, v, w, wd, tj, F_d, T_d) -> list:
        dyn = self.dyn
        kin = dyn.kin(q)
        R = kin[0]
        (Frx, Fry, Frz), (Trx, Try, Trz) = self.rotors.wrench(w, wd, (v[3], v[4], v[5]), self.gyroscopic)
        b = dyn.bias_fast(kin, v)
        Fx, Fy, Fz = F_d
        Fn = Ff = (0.0, 0.0, 0.0)
        if self.surfaces:
            from .world import contact_force

            re = kin[6]
            pe = [q[0] + R[0] * re[0] + R[1] * re[1] + R[2] * re[2]]
            pe += [
                q[1] + R[3] * re[0] + R[4] * re[1] + R[5] * re[2],
                q[2] + R[6] * re[0] + R[7] * re[1] + R[8] * re[2],
            ]
            ve = _ee_velocity(R, kin[2], kin[5], re, v)
            Fn = [0.0, 0.0, 0.0]
            Ff = [0.0, 0.0, 0.0]
            for s in self.surfaces:
                c = contact_force(s, pe, ve)
                for i in range(3):
                    Fn[i] += float(c.normal_force_world_n[i])
                    Ff[i] += float(c.friction_force_world_n[i])
        Fc = (Fn[0] + Ff[0], Fn[1] + Ff[1], Fn[2] + Ff[2])
        gx, gy, gz = Fx + Fc[0], Fy + Fc[1], Fz + Fc[2]
        gB = (
            R[0] * gx + R[3] * gy + R[6] * gz,
            R[1] * gx + R[4] * gy + R[7] * gz,
            R[2] * gx + R[5] * gy + R[8] * gz,
        )
        cB = (
            R[0] * Fc[0] + R[3] * Fc[1] + R[6] * Fc[2],
            R[1] * Fc[0] + R[4] * Fc[1] + R[7] * Fc[2],
            R[2] * Fc[0] + R[5] * Fc[1] + R[8] * Fc[2],
        )
        _, _, u2, _, _, se, re, _, _, _ = kin
        tc = (re[1] * cB[2] - re[2] * cB[1], re[2] * cB[0] - re[0] * cB[2], re[0] * cB[1] - re[1] * cB[0])
        nr = (se[1] * cB[2] - se[2] * cB[1], se[2] * cB[0] - se[0] * cB[2], se[0] * cB[1] - se[1] * cB[0])
        f = (
            Frx + gB[0] - b[0],
            Fry + gB[1] - b[1],
            Frz + gB[2] - b[2],
            Trx + T_d[0] + tc[0] - b[3],
            Try + T_d[1] + tc[1] - b[4],
            Trz + T_d[2] + tc[2] - b[5],
            tj[0] + nr[1] - b[6],
            tj[1] + u2[0] * nr[0] + u2[2] * nr[2] - b[7],
        )
        a = dyn.solve(kin, dyn.factor(kin), f)
        acc = [
            R[0] * a[0] + R[1] * a[1] + R[2] * a[2],
            R[3] * a[0] + R[4] * a[1] + R[5] * a[2],
            R[6] * a[0] + R[7] * a[1] + R[8] * a[2],
        ] + list(a[3:8])
        self._rk_contact = (Fn, Ff)
        return acc

    def _substep_rk4(self) -> None:
        h = self.h
        t = self.t_s
        _, _, F_d, T_d = self._servo_and_forces(t)
        sv = self.servos
        w0 = self._w
        wc = self._w_cmd
        taus = self.rotors.tau

        def rotor(tau_s):
            w = []
            wd = []
            for i in range(4):
                e = math.exp(-tau_s / taus[i])
                w.append(wc[i] + (w0[i] - wc[i]) * e)
                wd.append(-(w0[i] - wc[i]) / taus[i] * e)
            return w, wd

        def joint(q, v):
            t1, t2 = sv.joint_torque(q[7:9], v[6:8])
            return (t1, t2)

        def deriv(q, v, tau_s):
            w, wd = rotor(tau_s)
            acc = self._accel(q, v, w, wd, joint(q, v), F_d, T_d)
            qd = _qdot(q, v)
            return qd, acc

        q0 = self._q
        v0 = self._v
        k1q, k1v = deriv(q0, v0, 0.0)
        contact0 = self._rk_contact if self.surfaces else None
        q2 = [q0[i] + 0.5 * h * k1q[i] for i in range(9)]
        v2 = [v0[i] + 0.5 * h * k1v[i] for i in range(8)]
        k2q, k2v = deriv(q2, v2, 0.5 * h)
        q3 = [q0[i] + 0.5 * h * k2q[i] for i in range(9)]
        v3 = [v0[i] + 0.5 * h * k2v[i] for i in range(8)]
        k3q, k3v = deriv(q3, v3, 0.5 * h)
        q4 = [q0[i] + h * k3q[i] for i in range(9)]
        v4 = [v0[i] + h * k3v[i] for i in range(8)]
        k4q, k4v = deriv(q4, v4, h)
        qn = [q0[i] + h / 6.0 * (k1q[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i]) for i in range(9)]
        vn = [v0[i] + h / 6.0 * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i]) for i in range(8)]
        nq = math.sqrt(qn[3] ** 2 + qn[4] ** 2 + qn[5] ** 2 + qn[6] ** 2)
        for i in range(3, 7):
            qn[i] /= nq
        if contact0 is not None:
            self._contact_n, self._contact_f = tuple(contact0[0]), tuple(contact0[1])
        kin0 = self.dyn.kin(self._q)
        if self.sample_sensors:
            self._sample_sensors(t, k1v, kin0[0], kin0[6])
        self._q = qn
        self._v = vn
        self._vdot = list(k1v)
        self._w = self.rotors.advance(w0, wc, h)
        self._k += 1

    # ------------------------------------------------------------------------------------------
    # sensors
    # ------------------------------------------------------------------------------------------
    def _sample_sensors(self, t: float, vdot, R, re) -> None:
        """Sample the sensors that are due at t with the state at t (before the update); R is
        R_IB (9 floats) and re the end effector in B at t."""
        q = self._q
        v = self._v
        eps = 1e-9
        if t >= self._next_imu - eps:
            self._next_imu += self._imu_period
            self._q_imu.append(
                self.imu.measure_floats(t, R, v[3], v[4], v[5], vdot[0], vdot[1], vdot[2], self._g)
            )
            gb = self.imu._bg
            ab = self.imu._ba
            pe = (
                q[0] + R[0] * re[0] + R[1] * re[1] + R[2] * re[2],
                q[1] + R[3] * re[0] + R[4] * re[1] + R[5] * re[2],
                q[2] + R[6] * re[0] + R[7] * re[1] + R[8] * re[2],
            )
            self._truth.append(
                (t, *q, *v, *vdot, *self._w, *self._tau_joint, *self._contact_n, *self._contact_f)
                + (*pe, *self._dist_F, gb[0], gb[1], gb[2], ab[0], ab[1], ab[2])
                + (self.ground.force_world_n if self.ground is not None else (0.0, 0.0, 0.0))
            )
        if t >= self._next_joint - eps:
            self._next_joint += self._joint_period
            self._q_joint.append(self.joint_encoders.measure(t, q[7:9], self.servos.vel_est))
        if t >= self._next_rotor - eps:
            self._next_rotor += self._rotor_period
            self._q_rotor.append(self.rotor_telemetry.measure(t, self._w))
        # the mocap keeps its own capture grid and latency queue
        if t >= self.mocap.next_event_s:
            got = self.mocap.measure(t, np.array(q[0:3]), np.array(q[3:7]))
            if got:
                self._q_mocap.extend(got)

    def sensors(self, t_s: float | None = None) -> SensorBatch:
        """Samples delivered by ``t_s`` (default: now) and not returned before, plus the ground
        truth recorded since the last call. ``t_s`` must not be in the plant's future."""
        if not self.sample_sensors:
            raise RuntimeError("this Plant was built with sample_sensors=False: it has no sensor samples")
        now = self.t_s
        if t_s is None:
            t_s = now
        elif t_s > now + 1e-9:
            raise ValueError(f"sensors(t_s={t_s}) is in the future of the plant (t = {now})")
        lim = t_s + 1e-12

        def take(dq, key):
            out = []
            while dq and key(dq[0]) <= lim:
                out.append(dq.popleft())
            return out

        imu = take(self._q_imu, lambda s: s.t_s)
        joints = take(self._q_joint, lambda s: s.t_s)
        rotors = take(self._q_rotor, lambda s: s.t_s)
        mocap = take(self._q_mocap, lambda s: s.t_arrival_s)
        rows = take(self._truth, lambda r: r[0])
        truth = TruthLog.from_rows(rows)
        return SensorBatch(imu, mocap, joints, rotors, truth)

    # ------------------------------------------------------------------------------------------
    # ground truth
    # ------------------------------------------------------------------------------------------
    @property
    def state(self) -> PlantState:
        """Ground truth now (built once per plant step and cached)."""
        if self._state_cache is not None and self._state_cache[0] == self._k:
            return self._state_cache[1]
        q = self._q
        kin = self.dyn.kin(q)
        R, RBA, u2, _, _, se, re, _, _, _ = kin
        ax, ay, az = RBA[0], RBA[3], RBA[6]  # E has A's orientation: its x axis in B
        pe = np.array(
            [
                q[0] + R[0] * re[0] + R[1] * re[1] + R[2] * re[2],
                q[1] + R[3] * re[0] + R[4] * re[1] + R[5] * re[2],
                q[2] + R[6] * re[0] + R[7] * re[1] + R[8] * re[2],
            ]
        )
        ve = np.array(_ee_velocity(R, u2, se, re, self._v))
        contact = ContactState(
            active=bool(self._contact_name),
            surface=self._contact_name,
            penetration_m=float(self._contact_d),
            normal_force_world_n=np.array(self._contact_n),
            friction_force_world_n=np.array(self._contact_f),
            p_ee_world_m=pe,
            v_ee_world_mps=ve,
            n_ee_world=np.array(
                [
                    R[0] * ax + R[1] * ay + R[2] * az,
                    R[3] * ax + R[4] * ay + R[5] * az,
                    R[6] * ax + R[7] * ay + R[8] * az,
                ]
            ),
        )
        st = PlantState(
            t_s=self.t_s,
            q=np.array(q),
            v=np.array(self._v),
            v_dot=np.array(self._vdot),
            rotor_speed_rad_s=np.array(self._w),
            rotor_speed_cmd_rad_s=np.array(self._w_cmd),
            joint_torque_nm=np.array(self._tau_joint),
            servo=self.servos.state(),
            contact=contact,
            disturbance_force_world_n=np.array(self._dist_F),
            disturbance_torque_body_nm=np.array(self._dist_T),
            gyro_bias_rad_s=np.array(self.imu._bg),
            accel_bias_mps2=np.array(self.imu._ba),
            ground_force_world_n=np.array(
                self.ground.force_world_n if self.ground is not None else (0.0, 0.0, 0.0)
            ),
            ground_feet_in_contact=self.ground.feet_in_contact if self.ground is not None else 0,
        )
        self._state_cache = (self._k, st)
        return st


# ----------------------------------------------------------------------------------------------
# small float helpers
# ----------------------------------------------------------------------------------------------


def _quat_step(q: list, wx: float, wy: float, wz: float, h: float) -> None:
    """q <- q * exp(h omega / 2) (body rate), renormalised; in place on q[3:7]."""
    th = h * math.sqrt(wx * wx + wy * wy + wz * wz)
    if th < 1e-9:
        c = 1.0 - th * th / 8.0
        k = 0.5 * h
    else:
        c = math.cos(0.5 * th)
        k = math.sin(0.5 * th) / th * h
    dw, dx, dy, dz = c, k * wx, k * wy, k * wz
    aw, ax, ay, az = q[3], q[4], q[5], q[6]
    nw = aw * dw - ax * dx - ay * dy - az * dz
    nx = aw * dx + ax * dw + ay * dz - az * dy
    ny = aw * dy - ax * dz + ay * dw + az * dx
    nz = aw * dz + ax * dy - ay * dx + az * dw
    n = 1.0 / math.sqrt(nw * nw + nx * nx + ny * ny + nz * nz)
    q[3] = nw * n
    q[4] = nx * n
    q[5] = ny * n
    q[6] = nz * n


def _advance_positions(q: list, vn, h: float) -> None:
    """Symplectic Euler position update with the new velocities ``vn`` (v_b in world), the
    quaternion by the exponential map; in place on q."""
    q[0] += h * vn[0]
    q[1] += h * vn[1]
    q[2] += h * vn[2]
    _quat_step(q, vn[3], vn[4], vn[5], h)
    q[7] += h * vn[6]
    q[8] += h * vn[7]


def _qdot(q, v) -> list:
    qw, qx, qy, qz = q[3], q[4], q[5], q[6]
    wx, wy, wz = v[3], v[4], v[5]
    return [
        v[0],
        v[1],
        v[2],
        0.5 * (-qx * wx - qy * wy - qz * wz),
        0.5 * (qw * wx + qy * wz - qz * wy),
        0.5 * (qw * wy - qx * wz + qz * wx),
        0.5 * (qw * wz + qx * wy - qy * wx),
        v[6],
        v[7],
    ]


def _ee_velocity_B(R, u2, se, re, x) -> tuple:
    """World end-effector velocity (or acceleration) for generalized velocity x whose first three
    entries are in **B**: R (x_b + w x re + e2 x se x6 + u2 x se x7)."""
    wx, wy, wz, e1, e2 = x[3], x[4], x[5], x[6], x[7]
    sex, sey, sez = se
    rex, rey, rez = re
    u2x, _, u2z = u2
    # e2 x se = (sez, 0, -sex); u2 x se = (-u2z sey, u2z sex - u2x sez, u2x sey)
    bx = x[0] + (wy * rez - wz * rey) + sez * e1 + (-u2z * sey) * e2
    by = x[1] + (wz * rex - wx * rez) + (u2z * sex - u2x * sez) * e2
    bz = x[2] + (wx * rey - wy * rex) - sex * e1 + (u2x * sey) * e2
    return (
        R[0] * bx + R[1] * by + R[2] * bz,
        R[3] * bx + R[4] * by + R[5] * bz,
        R[6] * bx + R[7] * by + R[8] * bz,
    )


def _ee_velocity(R, u2, se, re, v) -> tuple:
    """World end-effector velocity for v with v_b in world."""
    vb = (v[0], v[1], v[2])
    vB = (
        R[0] * vb[0] + R[3] * vb[1] + R[6] * vb[2],
        R[1] * vb[0] + R[4] * vb[1] + R[7] * vb[2],
        R[2] * vb[0] + R[5] * vb[1] + R[8] * vb[2],
    )
    return _ee_velocity_B(R, u2, se, re, (vB[0], vB[1], vB[2], v[3], v[4], v[5], v[6], v[7]))
