"""The companion's flight state machine and failsafes, transport-free.

    BOOT -> SENSORS_ALIVE -> READY (estimator converged) -ARM-> ARMED -TAKEOFF-> TAKEOFF -> HOVER
    HOVER -START-> TRAJECTORY -> (done) HOVER -LAND-> LAND -> (landed) DISARMED

Arming happens only on an explicit command, and only from READY. Failsafes (each an event with
a severity, reported over STATUSTEXT by the runtime):

- mocap older than ``mocap_timeout_s`` in flight -> HOLD (hover where the estimate is, on the
  IMU alone); mocap back within ``hold_timeout_s`` -> HOVER, else -> LAND;
- estimator diverged -> LAND; operator ABORT -> LAND;
- base farther than ``max_tracking_error_m`` from the mission reference in flight (the vehicle
  does not follow: a failed take-off, an actuator fault, a flight controller that took over)
  -> LAND;
- IMU stream older than ``imu_timeout_s`` in flight -> FC_FAILSAFE: the companion stops sending
  commands so that the flight controller's own command timeout takes over (without the IMU the
  companion cannot estimate or control anything);
- NMPC failure and non-finite commands are handled inside the tick (fallback command, never sent
  NaN) and only reported here.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field


class State(enum.Enum):
    BOOT = "boot"
    SENSORS_ALIVE = "sensors_alive"
    READY = "ready"
    ARMED = "armed"
    TAKEOFF = "takeoff"
    HOVER = "hover"
    TRAJECTORY = "trajectory"
    HOLD = "hold"
    LAND = "land"
    DISARMED = "disarmed"
    FC_FAILSAFE = "fc_failsafe"


FLYING = {State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD, State.LAND}


class Command(enum.Enum):
    ARM = "arm"
    DISARM = "disarm"
    TAKEOFF = "takeoff"
    START = "start"
    LAND = "land"
    ABORT = "abort"


class Severity(enum.IntEnum):
    # MAVLink MAV_SEVERITY values
    EMERGENCY = 0
    CRITICAL = 2
    ERROR = 3
    WARNING = 4
    NOTICE = 5
    INFO = 6


@dataclass(frozen=True)
class Event:
    t_s: float
    severity: Severity
    text: str


@dataclass(slots=True)
class Health:
    """Ages of the latest samples (s; inf when never received) and estimator flags."""

    imu_age_s: float
    mocap_age_s: float
    joints_age_s: float
    estimator_converged: bool
    estimator_diverged: bool = False
    tracking_error_m: float = 0.0  # |estimated base position - mission reference| in flight


@dataclass(frozen=True)
class FailsafeTimeouts:
    mocap_timeout_s: float = 0.5
    hold_timeout_s: float = 2.0
    imu_timeout_s: float = 0.05
    joints_timeout_s: float = 0.2
    max_tracking_error_m: float = 0.5


@dataclass
class StateMachine:
    timeouts: FailsafeTimeouts = field(default_factory=FailsafeTimeouts)
    state: State = State.BOOT
    events: list[Event] = field(default_factory=list)
    entered_s: float = 0.0
    _hold_since_s: float | None = None

    # -- helpers ------------------------------------------------------------------------------
    def _go(self, t_s: float, new: State, severity: Severity, why: str) -> None:
        if new is self.state:
            return
        self.events.append(Event(t_s, severity, f"{self.state.value} -> {new.value}: {why}"))
        self.state = new
        self.entered_s = t_s
        if new is not State.HOLD:
            self._hold_since_s = None

    def _sensors_alive(self, h: Health) -> bool:
        to = self.timeouts
        return (
            h.imu_age_s <= to.imu_timeout_s
            and h.mocap_age_s <= to.mocap_timeout_s
            and h.joints_age_s <= to.joints_timeout_s
        )

    @property
    def flying(self) -> bool:
        return self.state in FLYING

    @property
    def sends_commands(self) -> bool:
        """Whether the runtime should send rotor commands in this state."""
        return self.state in FLYING or self.state is State.ARMED

    # -- operator -----------------------------------------------------------------------------
    def command(self, t_s: float, cmd: Command) -> tuple[bool, str]:
        s = self.state
        if cmd is Command.ARM:
            if s is State.READY:
                self._go(t_s, State.ARMED, Severity.NOTICE, "armed by operator")
                return True, "armed"
            return False, f"cannot arm in state {s.value} (needs {State.READY.value})"
        if cmd is Command.DISARM:
            if s in (State.ARMED, State.DISARMED, State.READY, State.SENSORS_ALIVE, State.BOOT):
                self._go(t_s, State.DISARMED, Severity.NOTICE, "disarmed by operator")
                return True, "disarmed"
            return False, f"refusing to disarm in flight (state {s.value}); use land or abort"
        if cmd is Command.TAKEOFF:
            if s is State.ARMED:
                self._go(t_s, State.TAKEOFF, Severity.INFO, "take-off")
                return True, "taking off"
            return False, f"cannot take off in state {s.value}"
        if cmd is Command.START:
            if s is State.HOVER:
                self._go(t_s, State.TRAJECTORY, Severity.INFO, "trajectory started")
                return True, "trajectory started"
            return False, f"cannot start the trajectory in state {s.value} (needs hover)"
        if cmd is Command.LAND:
            if s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD):
                self._go(t_s, State.LAND, Severity.INFO, "landing by operator")
                return True, "landing"
            return False, f"cannot land in state {s.value}"
        if cmd is Command.ABORT:
            if s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD):
                self._go(t_s, State.LAND, Severity.WARNING, "operator abort: landing")
                return True, "aborting: landing"
            if s is State.ARMED:
                self._go(t_s, State.DISARMED, Severity.WARNING, "operator abort: disarmed")
                return True, "aborted: disarmed"
            return False, f"nothing to abort in state {s.value}"
        raise ValueError(f"unknown command {cmd!r}")

    # -- periodic -----------------------------------------------------------------------------
    def update(
        self,
        t_s: float,
        h: Health,
        *,
        takeoff_done: bool = False,
        trajectory_done: bool = False,
        landed: bool = False,
    ) -> State:
        s = self.state
        to = self.timeouts
        if s in FLYING and h.imu_age_s > to.imu_timeout_s:
            self._go(
                t_s,
                State.FC_FAILSAFE,
                Severity.CRITICAL,
                f"IMU lost for {h.imu_age_s:.3f} s: commands stopped, flight controller failsafe",
            )
            return self.state
        if s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD) and h.estimator_diverged:
            self._go(t_s, State.LAND, Severity.CRITICAL, "estimator diverged: landing")
            return self.state
        if (
            s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD)
            and h.tracking_error_m > to.max_tracking_error_m
        ):
            self._go(
                t_s,
                State.LAND,
                Severity.CRITICAL,
                f"vehicle {h.tracking_error_m:.2f} m from its reference (limit {to.max_tracking_error_m:g} m): landing",
            )
            return self.state
        if s is State.BOOT and self._sensors_alive(h):
            self._go(t_s, State.SENSORS_ALIVE, Severity.INFO, "IMU, mocap and joints alive")
        elif s is State.SENSORS_ALIVE:
            if not self._sensors_alive(h):
                self._go(t_s, State.BOOT, Severity.WARNING, "a sensor went quiet before arming")
            elif h.estimator_converged:
                self._go(t_s, State.READY, Severity.INFO, "estimator converged: ready to arm")
        elif s is State.READY and not (self._sensors_alive(h) and h.estimator_converged):
            self._go(t_s, State.SENSORS_ALIVE, Severity.WARNING, "sensors or estimator no longer ready")
        elif s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY) and h.mocap_age_s > to.mocap_timeout_s:
            self._go(
                t_s, State.HOLD, Severity.WARNING, f"mocap lost for {h.mocap_age_s:.2f} s: holding on IMU"
            )
            self._hold_since_s = t_s
        elif s is State.HOLD:
            if h.mocap_age_s <= to.mocap_timeout_s:
                self._go(t_s, State.HOVER, Severity.NOTICE, "mocap back: hovering")
            elif self._hold_since_s is not None and t_s - self._hold_since_s > to.hold_timeout_s:
                self._go(
                    t_s,
                    State.LAND,
                    Severity.CRITICAL,
                    f"mocap still lost after {to.hold_timeout_s:g} s hold: landing",
                )
        elif s is State.TAKEOFF and takeoff_done:
            self._go(t_s, State.HOVER, Severity.INFO, "take-off complete: hovering")
        elif s is State.TRAJECTORY and trajectory_done:
            self._go(t_s, State.HOVER, Severity.INFO, "trajectory complete: hovering")
        elif s is State.LAND and landed:
            self._go(t_s, State.DISARMED, Severity.NOTICE, "landed: disarmed")
        return self.state

    def report(self, t_s: float, severity: Severity, text: str) -> None:
        """Record an event that does not change the state (NMPC fallback, dropped command...)."""
        self.events.append(Event(t_s, severity, text))
