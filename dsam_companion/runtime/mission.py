"""The mission reference the companion flies: take-off to the trajectory's start, hover, the
trajectory, (after a contact task) a back-off from the surface, hover, hold, land. One callable ``mission(t_s) -> NmpcReference`` that the scheme queries;
the runtime switches its phase when the state machine changes state.

Take-off, hold and landing references are built analytically (no inverse kinematics, no model
calls beyond the hover speeds), so switching phase costs microseconds inside the control loop:
the base moves vertically along a minimum-jerk profile at the held attitude and joint angles.

Back-off: a trajectory whose last sample still asks for contact (i_c > 0, a writing task) is not
left by holding that in-surface pose with no contact model. The hover that follows first moves
the base ``backoff_m`` out of the surface along its normal e_n (minimum jerk over
``backoff_s``) while the reference contact force and indicator ramp down to 0 along the same
profile, then holds the backed-off pose.
"""

from __future__ import annotations

import enum

import numpy as np

from ..model import DSAMModel
from ..reference import ReferenceTable, min_jerk
from ..reference.window import NmpcReference, StageTable

NO_SURFACE_P = np.array([0.0, 0.0, -1.0e3])
UP = np.array([0.0, 0.0, 1.0])


class Phase(enum.Enum):
    IDLE = "idle"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    TRAJECTORY = "trajectory"
    HOLD = "hold"
    LAND = "land"


class Mission:
    def __init__(
        self,
        model: DSAMModel,
        trajectory: ReferenceTable,
        horizon_steps: int,
        step_s: float,
        *,
        ground_z_m: float,
        climb_speed_mps: float = 0.4,
        land_speed_mps: float = 0.4,
        backoff_m: float = 0.05,
        backoff_s: float = 2.0,
    ):
        self.model = model
        self.table = trajectory
        self._stages = StageTable(trajectory)  # the NMPC windows of the trajectory phase
        self.n = horizon_steps + 1
        self.step_s = step_s
        self.start_x = trajectory.x_ref[0].copy()
        self.climb_speed_mps = climb_speed_mps
        self.land_speed_mps = land_speed_mps
        self.ground_z_m = float(ground_z_m)
        if self.start_x[2] <= self.ground_z_m:
            raise ValueError(
                f"the trajectory starts with the base at z = {self.start_x[2]:.3f} m, not above the ground "
                f"(base on the ground at z = {self.ground_z_m:.3f} m)"
            )
        self.phase = Phase.IDLE
        self.t_phase_s = 0.0
        self._x_hold = self.ground_state()
        self._z_from = self._x_hold[2]
        self._z_to = self._x_hold[2]
        self._move_s = 1.0
        self._hover_u: dict[tuple[float, float], np.ndarray] = {}
        self._ee_offset_key: tuple | None = None
        self._ee_offset_value: tuple[np.ndarray, np.ndarray] | None = None
        self.phase_was_trajectory = False
        if not (np.isfinite(backoff_m) and backoff_m >= 0.0 and np.isfinite(backoff_s) and backoff_s > 0.0):
            raise ValueError(f"backoff_m must be >= 0 m and backoff_s > 0 s, got {backoff_m}, {backoff_s}")
        self.backoff_m, self.backoff_s = float(backoff_m), float(backoff_s)
        self.backing_off = False  # the hover's back-off segment (module doc) is under way

    # -- states ---------------------------------------------------------------------------------
    def ground_state(self) -> np.ndarray:
        """The trajectory's start pose, on the ground below it, at rest."""
        x = self.start_x.copy()
        x[2] = self.ground_z_m
        x[3:6] = 0.0
        x[10:13] = 0.0
        x[15:17] = 0.0
        return x

    def _rest(self, x: np.ndarray) -> np.ndarray:
        y = np.asarray(x, dtype=float).copy()
        y[3:6] = 0.0
        y[10:13] = 0.0
        y[15:17] = 0.0
        return y

    # -- phase switches (called by the runtime) -------------------------------------------------
    def takeoff(self, t_s: float, x_now: np.ndarray) -> None:
        """Climb from ``x_now`` to the trajectory's start, starting at ``t_s`` (held until then)."""
        height = max(self.start_x[2] - float(x_now[2]), 0.0)
        duration = max(1.0, 1.875 * height / self.climb_speed_mps)  # min-jerk peak speed = 1.875 h/T
        self._vertical(Phase.TAKEOFF, t_s, x_now, self.start_x[2], duration, keep_attitude=False)

    def hover(self, t_s: float, x_now: np.ndarray | None = None) -> None:
        """Hover at the trajectory's start (after take-off or a completed trajectory: where the
        trajectory ended), or at ``x_now`` when given (after a hold)."""
        self.phase = Phase.HOVER
        self.t_phase_s = t_s
        self.backing_off = False
        if x_now is not None:
            self._x_hold = self._rest(x_now)
        elif self.phase_was_trajectory:
            self._x_hold = self._rest(self.table.x_ref[-1])
            self.backing_off = self.backoff_m > 0.0 and float(self.table.contact_indicator[-1]) > 0.0
        else:
            self._x_hold = self._rest(self.start_x)

    def _backoff_profile(self, ts) -> tuple[np.ndarray, np.ndarray]:
        """(s, ds/dt) of the back-off's minimum-jerk profile at the phase times ``ts``."""
        T = self.backoff_s
        u = np.clip(np.asarray(ts, dtype=float) / T, 0.0, 1.0)
        s = u * u * u * (10.0 + u * (-15.0 + 6.0 * u))
        sd = np.where((u > 0) & (u < 1), 30 * u**2 * (1 - u) ** 2 / T, 0.0)
        return s, sd

    def start_trajectory(self, t_s: float) -> None:
        self.phase = Phase.TRAJECTORY
        self.t_phase_s = t_s
        self.phase_was_trajectory = True

    def hold(self, t_s: float, x_now: np.ndarray) -> None:
        self.phase = Phase.HOLD
        self.t_phase_s = t_s
        self._x_hold = self._rest(x_now)

    def land(self, t_s: float, x_now: np.ndarray) -> None:
        height = max(float(x_now[2]) - self.ground_z_m, 0.0)
        duration = max(1.0, 1.875 * height / self.land_speed_mps)  # min-jerk peak speed = 1.875 h/T
        self._vertical(Phase.LAND, t_s, x_now, self.ground_z_m, duration, keep_attitude=True)

    def _vertical(
        self, phase: Phase, t_s: float, x_now, z_to: float, duration_s: float, keep_attitude: bool
    ) -> None:
        self.phase = phase
        self.t_phase_s = t_s
        base = self._rest(x_now) if keep_attitude else self._rest(self.start_x)
        self._x_hold = base
        self._z_from = float(x_now[2])
        self._z_to = float(z_to)
        self._move_s = float(duration_s)

    # -- progress -------------------------------------------------------------------------------
    def backoff_done(self, t_s: float) -> bool:
        """The back-off segment is over (or there is none)."""
        return not self.backing_off or t_s - self.t_phase_s >= self.backoff_s

    def trajectory_done(self, t_s: float) -> bool:
        return self.phase is Phase.TRAJECTORY and t_s - self.t_phase_s >= self.table.duration_s

    def vertical_done(self, t_s: float) -> bool:
        return self.phase in (Phase.TAKEOFF, Phase.LAND) and t_s - self.t_phase_s >= self._move_s

    # -- the reference --------------------------------------------------------------------------
    def __call__(self, t_s: float) -> NmpcReference:
        if self.phase is Phase.TRAJECTORY:
            return self._from_table(t_s - self.t_phase_s)
        ts = (t_s - self.t_phase_s) + self.step_s * np.arange(self.n)
        x = np.repeat(self._x_hold[None, :], self.n, axis=0)
        if self.phase is Phase.HOVER and self.backing_off:
            return self._backoff_window(ts, x)
        if self.phase in (Phase.TAKEOFF, Phase.LAND):
            T = self._move_s
            u = np.clip(ts / T, 0.0, 1.0)  # before t_phase (spin-up): held at the start
            s = np.array([min_jerk(ui) for ui in u])
            sd = np.where((u > 0) & (u < 1), 30 * u**2 * (1 - u) ** 2 / T, 0.0)
            dz = self._z_to - self._z_from
            x[:, 2] = self._z_from + dz * s
            x[:, 5] = dz * sd
        return self._stationary_like(x)

    def _hover_input(self, eta: np.ndarray) -> np.ndarray:
        key = (round(float(eta[0]), 3), round(float(eta[1]), 3))
        if key not in self._hover_u:
            self._hover_u[key] = np.r_[self.model.hover_rotor_speeds(np.array(key)), key]
        return self._hover_u[key]

    def _stationary_like(self, x: np.ndarray) -> NmpcReference:
        u = self._hover_input(x[0, 13:15])
        # attitude and joints are constant along these windows: the EE translates with the base
        offset, n0 = self._ee_offset(x[0])
        p_e = x[:, 0:3] + offset
        n_e = np.repeat(n0[None, :], self.n, axis=0)
        return NmpcReference(
            x_ref=x,
            u_ref=np.repeat(u[None, :], self.n, axis=0),
            p_E_ref=p_e,
            n_E_ref=n_e,
            F_ref=np.zeros((self.n, 3)),
            p_c=np.repeat(NO_SURFACE_P[None, :], self.n, axis=0),
            e_n=np.repeat(UP[None, :], self.n, axis=0),
        )

    def _backoff_window(self, ts: np.ndarray, x: np.ndarray) -> NmpcReference:
        """The back-off (module doc): the held pose moved out along e_n, the force ramped down."""
        e_n = self.table.e_n_world[-1]
        s, sd = self._backoff_profile(ts)
        x[:, 0:3] += self.backoff_m * s[:, None] * e_n
        x[:, 3:6] = self.backoff_m * sd[:, None] * e_n
        ref = self._stationary_like(x)
        ref.F_ref = (1.0 - s)[:, None] * self.table.f_ref_world_n[-1]
        ref.p_c = np.repeat(self.table.p_c_world_m[-1][None, :], self.n, axis=0)
        ref.e_n = np.repeat(e_n[None, :], self.n, axis=0)
        return ref

    def _from_table(self, t_local_s: float) -> NmpcReference:
        return self._stages.window(t_local_s, self.n, self.step_s)

    def base_reference_now(self, t_s: float) -> np.ndarray:
        """The reference base position at t (world, m): cheap, for failsafes and logs."""
        if self.phase is Phase.TRAJECTORY:
            return self.table.base_position_at(t_s - self.t_phase_s)
        p = self._x_hold[0:3].copy()
        if self.phase is Phase.HOVER and self.backing_off:
            s, _ = self._backoff_profile(t_s - self.t_phase_s)
            p += self.backoff_m * float(s) * self.table.e_n_world[-1]
        if self.phase in (Phase.TAKEOFF, Phase.LAND):
            p[2] = self._z_from + (self._z_to - self._z_from) * min_jerk(
                (t_s - self.t_phase_s) / self._move_s
            )
        return p

    def ee_reference_now(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        """The reference end-effector position and direction at t (for logs and metrics),
        without building a horizon window."""
        if self.phase is Phase.TRAJECTORY:
            task = self.table.task_at(t_s - self.t_phase_s)
            return task.p_e_ref_world_m, task.n_e_ref_world
        offset, n_e = self._ee_offset(self._x_hold)
        return self.base_reference_now(t_s) + offset, n_e

    def contact_reference_now(self, t_s: float) -> tuple[float, float]:
        """(reference normal force magnitude N, contact indicator 0..1) at t: the trajectory's
        task during the trajectory phase, ramping down during a back-off, no contact outside."""
        if self.phase is Phase.TRAJECTORY:
            task = self.table.task_at(t_s - self.t_phase_s)
            return float(task.f_n_ref_n), float(task.contact_indicator)
        if self.phase is Phase.HOVER and self.backing_off:
            s, _ = self._backoff_profile(t_s - self.t_phase_s)
            down = 1.0 - float(s)
            return down * float(self.table.f_n_ref_n[-1]), down * float(self.table.contact_indicator[-1])
        return 0.0, 0.0

    def _ee_offset(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(p_E - p_b (world, m), the EE direction n_E) of a state (17,): they depend on its
        attitude and joint angles only (cached for the last ones: hover and the vertical phases
        hold both)."""
        key = tuple(x[6:10].tolist() + x[13:15].tolist())
        if self._ee_offset_key != key:
            p0, R0 = self.model.ee_pose(np.r_[x[0:3], x[6:10], x[13:15]])
            self._ee_offset_value = (p0 - x[0:3], R0[:, 0].copy())
            self._ee_offset_key = key
        return self._ee_offset_value
