"""The companion's flight state machine and failsafes, transport-free.

    BOOT -> SENSORS_ALIVE -> READY (estimator converged) -ARM-> ARMED -TAKEOFF-> TAKEOFF -> HOVER
    HOVER -START-> TRAJECTORY -> (done) HOVER -LAND-> LAND -> (down) TOUCHDOWN -> DISARMED

Arming happens only on an explicit command, and only from READY. Landing ends in TOUCHDOWN
when the estimate is within ``mission.landed_height_m`` of the ground, its vertical speed is
below 0.1 m/s, its tilt below ``mission.landed_max_tilt_deg`` and the landing reference has
reached the ground; the rotors then ramp down to idle over ``mission.spindown_s`` and the
machine disarms (the flight controller accepts a disarm at idle thrust).

The core evaluates the machine at every frame (``tick``, 500 Hz) and, between frames, on the
runtime's clock (``CompanionCore.watch``, every few ms): the time-driven failsafes fire whether
or not a frame comes. Failsafes (each an event with a severity, reported over STATUSTEXT by the
runtime), with their reaction time after the cause (tick = one frame period, 2 ms; watch = the
runtime's watch period):

- crash: estimated tilt of the body z axis beyond ``crash_tilt_deg`` in flight or at
  touchdown -> CRASHED (EMERGENCY) in the tick whose estimate shows it; that tick's rotor
  commands are 0 and ``stop_motors`` asks the runtime to force the FC's disarm. Terminal: only
  an operator DISARM leaves it (to DISARMED); it is never reported as landed;
- IMU stream (the FC link) older than ``imu_timeout_s`` while armed -> FC_FAILSAFE (CRITICAL):
  the companion stops sending commands so that the flight controller's own command timeout
  takes over; within ``imu_timeout_s`` + one watch period. It ends when frames say the FC
  disarmed -> DISARMED ("flight controller landed and disarmed"), or on an operator DISARM. An
  FC reboot or unusable link reported by the runtime (``fc_link_fault``) does the same at once
  while armed; on the ground it restarts from BOOT;
- mocap older than ``mocap_timeout_s`` (aged from the arrival of the newest pose the estimator
  took) in flight -> HOLD (hover where the estimate is, on the IMU alone), within
  ``mocap_timeout_s`` + one tick or watch period; mocap back within ``hold_timeout_s`` -> HOVER,
  else -> LAND (CRITICAL) ``hold_timeout_s`` after the hold began (+ one tick or watch);
- estimator diverged -> LAND (CRITICAL), at the first tick that reports it; operator ABORT ->
  LAND at the command;
- estimator inconsistent (its innovation monitor's level, :mod:`dsam_companion.estimation.ekf_health`:
  windowed NIS, rejected and re-anchored poses): WARN -> an event (WARNING) with the counts and
  the ``estimator_inconsistent`` flag, in any state; not READY to arm while it lasts; HOLD (it
  lasted ``health.warn_to_hold_s``) in flight -> HOLD (hover where the estimate is), back to
  HOVER once consistent; LAND (``health.hold_to_land_s`` more) -> LAND (CRITICAL). Each at the
  first tick that reports the level;
- base farther than ``max_tracking_error_m`` from the mission reference in flight (the vehicle
  does not follow: a failed take-off, an actuator fault, a flight controller that took over)
  -> LAND (CRITICAL), at the first tick that shows it;
- more than ``max_deadline_miss_fraction`` of the ticks of the last ``deadline_window_s`` late
  (real time: ``CompanionCore.record_deadline``) in flight -> LAND (CRITICAL, once), at the
  record that crosses the limit, never before the records span the window;
- NMPC failure and non-finite commands are handled inside the tick (the shifted plan, then a
  hover that holds where the failure began; a non-finite command is never sent) and reported
  (fallbacks: the first at once, then one summary a second); NMPC plans failing in a row for
  more than ``nmpc_failure_land_s`` in flight -> LAND (CRITICAL) at the first tick or watch
  after that time.

``active_causes`` names the failsafes in force (for DSAM_CONTROLLER_STATUS.failsafe_flags).
"""

from __future__ import annotations

import collections
import enum
import itertools
from dataclasses import dataclass, field

from ..estimation.ekf_health import HealthLevel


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
    TOUCHDOWN = "touchdown"
    CRASHED = "crashed"


# airborne: the control scheme flies the vehicle
FLYING = frozenset({State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD, State.LAND})
# the states in which a failsafe may still land the vehicle (LAND itself is landing already)
_LANDABLE = frozenset({State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD})
# the companion commands the rotors (idle on the ground, the scheme in flight, the spin-down at
# touchdown, zero when crashed)
COMMANDING = FLYING | {State.ARMED, State.TOUCHDOWN, State.CRASHED}
# the vehicle is (or may still be) armed: the flight controller has been told to arm and has
# not been seen to disarm
ARMED_STATES = COMMANDING | {State.FC_FAILSAFE}
# the flight-controller link must be alive: a lost IMU stream here is an FC failsafe
_LINK_NEEDED = FLYING | {State.ARMED, State.TOUCHDOWN}

CAUSES = frozenset(
    {
        "mocap_lost",
        "estimator_diverged",
        "tracking_error",
        "crash",
        "deadline_sustained",
        "fc_link",
        "nmpc_failure",
        "estimator_inconsistent",
    }
)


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
    tilt_deg: float = 0.0  # estimated angle between the body z axis and world z
    deadline_miss_fraction: float = 0.0  # of the ticks over the last deadline_window_s
    fc_armed: bool | None = None  # the flight controller's own armed flag (None: not known)
    nmpc_failing_s: float = 0.0  # since the first of the NMPC plans that failed in a row (0: ok)
    estimator_level: HealthLevel = HealthLevel.OK  # the estimator's innovation monitor
    estimator_text: str = ""  # its reason and counts (set when the level is above OK)


@dataclass(frozen=True)
class FailsafeTimeouts:
    """The state machine's limits (the campaign's ``FailsafeParams`` has the same fields and
    more; either can be given to :class:`StateMachine`)."""

    mocap_timeout_s: float = 0.5
    hold_timeout_s: float = 2.0
    imu_timeout_s: float = 0.05
    joints_timeout_s: float = 0.2
    max_tracking_error_m: float = 0.5
    crash_tilt_deg: float = 60.0
    max_deadline_miss_fraction: float = 0.3
    nmpc_failure_land_s: float = 0.5


EVENTS_KEPT = 256  # StateMachine.events keeps the newest ones; events_total counts them all


@dataclass
class StateMachine:
    timeouts: FailsafeTimeouts = field(default_factory=FailsafeTimeouts)
    state: State = State.BOOT
    events: collections.deque = field(default_factory=lambda: collections.deque(maxlen=EVENTS_KEPT))
    events_total: int = 0  # every event ever recorded (events holds the newest EVENTS_KEPT)
    entered_s: float = 0.0
    cause: str | None = None  # the failsafe that put the machine in its state (one of CAUSES)
    _hold_since_s: float | None = None
    _estimator_level: HealthLevel = HealthLevel.OK  # the level last reported

    # -- helpers ------------------------------------------------------------------------------
    def _event(self, ev: Event) -> None:
        self.events.append(ev)
        self.events_total += 1

    def events_since(self, seen: int) -> list[Event]:
        """The events recorded after the first ``seen`` (of ``events_total``), as far as they
        are still kept."""
        n = min(self.events_total - seen, len(self.events))
        if n <= 0:
            return []
        return list(itertools.islice(self.events, len(self.events) - n, None))

    def _go(self, t_s: float, new: State, severity: Severity, why: str, cause: str | None = None) -> None:
        if new is self.state:
            return
        self._event(Event(t_s, severity, f"{self.state.value} -> {new.value}: {why}"))
        self.state = new
        self.entered_s = t_s
        self.cause = cause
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
        """Airborne under the control scheme (take-off to landing)."""
        return self.state in FLYING

    @property
    def sends_commands(self) -> bool:
        """Whether the runtime should send rotor commands in this state (idle when armed on the
        ground, the scheme in flight, the spin-down at touchdown, zero when crashed)."""
        return self.state in COMMANDING

    @property
    def armed(self) -> bool:
        """The vehicle is, or may still be, armed (FC_FAILSAFE: until the FC says it disarmed)."""
        return self.state in ARMED_STATES

    def active_causes(self, h: Health | None) -> set[str]:
        """The failsafe causes in force now (names from :data:`CAUSES`): the one that put the
        machine in its state, and every condition that holds in the latest health."""
        out = {self.cause} if self.cause is not None else set()
        s = self.state
        if s is State.CRASHED:
            out.add("crash")
        if s is State.FC_FAILSAFE:
            out.add("fc_link")
        if h is None:
            return out
        to = self.timeouts
        if s in _LINK_NEEDED and h.imu_age_s > to.imu_timeout_s:
            out.add("fc_link")
        if s in FLYING:
            if h.mocap_age_s > to.mocap_timeout_s:
                out.add("mocap_lost")
            if h.tracking_error_m > to.max_tracking_error_m:
                out.add("tracking_error")
            if h.deadline_miss_fraction > to.max_deadline_miss_fraction:
                out.add("deadline_sustained")
            if h.nmpc_failing_s > 0.0:
                out.add("nmpc_failure")
        if h.estimator_diverged and s in ARMED_STATES:
            out.add("estimator_diverged")
        if h.estimator_level > HealthLevel.OK and s is not State.CRASHED:  # a crash says it all
            out.add("estimator_inconsistent")
        return out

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
            if s in (State.CRASHED, State.FC_FAILSAFE):
                self._go(t_s, State.DISARMED, Severity.WARNING, f"disarmed by operator after {s.value}")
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
            if s in _LANDABLE:
                self._go(t_s, State.LAND, Severity.INFO, "landing by operator")
                return True, "landing"
            return False, f"cannot land in state {s.value}"
        if cmd is Command.ABORT:
            if s in _LANDABLE:
                self._go(t_s, State.LAND, Severity.WARNING, "operator abort: landing")
                return True, "aborting: landing"
            if s is State.ARMED:
                self._go(t_s, State.DISARMED, Severity.WARNING, "operator abort: disarmed")
                return True, "aborted: disarmed"
            return False, f"nothing to abort in state {s.value}"
        raise ValueError(f"unknown command {cmd!r}")

    # -- faults reported by the core ----------------------------------------------------------
    def fc_link_fault(self, t_s: float, why: str) -> bool:
        """The flight controller rebooted or its link is unusable. Armed: FC_FAILSAFE (the FC's
        own failsafe flies); on the ground: BOOT (start again from the next frames). CRASHED
        and FC_FAILSAFE stay. True when the machine went to BOOT."""
        s = self.state
        if s in (State.CRASHED, State.FC_FAILSAFE):
            self._event(Event(t_s, Severity.CRITICAL, f"flight-controller link fault in {s.value}: {why}"))
            return False
        if s in _LINK_NEEDED:
            self._go(
                t_s,
                State.FC_FAILSAFE,
                Severity.CRITICAL,
                f"flight-controller link fault ({why}): commands stopped, flight controller failsafe",
                "fc_link",
            )
            return False
        self._event(
            Event(
                t_s,
                Severity.WARNING,
                f"{s.value} -> {State.BOOT.value}: flight-controller link fault ({why}): restarting",
            )
        )
        self.state = State.BOOT
        self.entered_s = t_s
        self.cause = None
        self._hold_since_s = None
        return True

    # -- periodic -----------------------------------------------------------------------------
    def update(
        self,
        t_s: float,
        h: Health,
        *,
        takeoff_done: bool = False,
        trajectory_done: bool = False,
        landed: bool = False,
        spun_down: bool = False,
    ) -> State:
        """Advance on the health at ``t_s``. ``landed``: in LAND, the vehicle is down (height,
        vertical speed and tilt) and the landing reference has reached the ground -> TOUCHDOWN;
        ``spun_down``: in TOUCHDOWN, the rotors are at idle -> DISARMED."""
        s = self.state
        to = self.timeouts
        if self._crashed_or_link_lost(t_s, h):
            return self.state
        if s is State.FC_FAILSAFE:
            if h.fc_armed is False and h.imu_age_s <= to.imu_timeout_s:
                self._go(t_s, State.DISARMED, Severity.NOTICE, "flight controller landed and disarmed")
            return self.state
        self._estimator_report(t_s, h)
        if s in _LANDABLE:
            why = self._land_cause(h)
            if why is not None:
                self._go(t_s, State.LAND, Severity.CRITICAL, why[1], why[0])
                return self.state
        if s is State.BOOT and self._sensors_alive(h):
            self._go(t_s, State.SENSORS_ALIVE, Severity.INFO, "IMU, mocap and joints alive")
        elif s is State.SENSORS_ALIVE:
            if not self._sensors_alive(h):
                self._go(t_s, State.BOOT, Severity.WARNING, "a sensor went quiet before arming")
            elif h.estimator_converged and h.estimator_level is HealthLevel.OK:
                self._go(t_s, State.READY, Severity.INFO, "estimator converged: ready to arm")
        elif s is State.READY and not (
            self._sensors_alive(h) and h.estimator_converged and h.estimator_level is HealthLevel.OK
        ):
            self._go(t_s, State.SENSORS_ALIVE, Severity.WARNING, "sensors or estimator no longer ready")
        elif s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY) and h.estimator_level >= HealthLevel.HOLD:
            self._go(t_s, State.HOLD, Severity.WARNING, f"{h.estimator_text}: holding", "estimator_inconsistent")
            self._hold_since_s = t_s
        elif s in (State.TAKEOFF, State.HOVER, State.TRAJECTORY) and h.mocap_age_s > to.mocap_timeout_s:
            self._go(
                t_s,
                State.HOLD,
                Severity.WARNING,
                f"mocap lost for {h.mocap_age_s:.2f} s: holding on IMU",
                "mocap_lost",
            )
            self._hold_since_s = t_s
        elif s is State.HOLD and self.cause == "estimator_inconsistent":
            if h.estimator_level is HealthLevel.OK and h.mocap_age_s <= to.mocap_timeout_s:
                self._go(t_s, State.HOVER, Severity.NOTICE, "estimator consistent again: hovering")
        elif s is State.HOLD:
            if h.mocap_age_s <= to.mocap_timeout_s:
                self._go(t_s, State.HOVER, Severity.NOTICE, "mocap back: hovering")
            elif self._hold_since_s is not None and t_s - self._hold_since_s > to.hold_timeout_s:
                self._go(
                    t_s,
                    State.LAND,
                    Severity.CRITICAL,
                    f"mocap still lost after {to.hold_timeout_s:g} s hold: landing",
                    "mocap_lost",
                )
        elif s is State.TAKEOFF and takeoff_done:
            self._go(t_s, State.HOVER, Severity.INFO, "take-off complete: hovering")
        elif s is State.TRAJECTORY and trajectory_done:
            self._go(t_s, State.HOVER, Severity.INFO, "trajectory complete: hovering")
        elif s is State.LAND and landed:
            self._go(t_s, State.TOUCHDOWN, Severity.NOTICE, "touchdown: rotors spinning down", self.cause)
        elif s is State.TOUCHDOWN and spun_down:
            self._go(t_s, State.DISARMED, Severity.NOTICE, "landed: rotors at idle, disarmed")
        return self.state

    def _crashed_or_link_lost(self, t_s: float, h: Health) -> bool:
        """The failsafes before all others: a crash (tilt) in flight or at touchdown, then the
        IMU stream lost while the link is needed. True when one fired."""
        s = self.state
        to = self.timeouts
        if (s in FLYING or s is State.TOUCHDOWN) and h.tilt_deg > to.crash_tilt_deg:
            self._go(
                t_s,
                State.CRASHED,
                Severity.EMERGENCY,
                f"tilt {h.tilt_deg:.0f} deg beyond {to.crash_tilt_deg:g} deg: crash, motors stopped",
                "crash",
            )
            return True
        if s in _LINK_NEEDED and h.imu_age_s > to.imu_timeout_s:
            self._go(
                t_s,
                State.FC_FAILSAFE,
                Severity.CRITICAL,
                f"IMU lost for {h.imu_age_s:.3f} s: commands stopped, flight controller failsafe",
                "fc_link",
            )
            return True
        return False

    def _land_cause(self, h: Health) -> tuple[str, str] | None:
        """The first failsafe in ``h`` that lands a flying vehicle, as (cause, text), or None."""
        to = self.timeouts
        if h.estimator_diverged:
            return "estimator_diverged", "estimator diverged: landing"
        if h.estimator_level >= HealthLevel.LAND:
            return "estimator_inconsistent", f"{h.estimator_text}: landing"
        if h.tracking_error_m > to.max_tracking_error_m:
            return "tracking_error", (
                f"vehicle {h.tracking_error_m:.2f} m from its reference (limit {to.max_tracking_error_m:g} m): landing"
            )
        if h.deadline_miss_fraction > to.max_deadline_miss_fraction:
            return "deadline_sustained", (
                f"{100 * h.deadline_miss_fraction:.0f} % of the ticks missed their deadline "
                f"(limit {100 * to.max_deadline_miss_fraction:g} %): landing"
            )
        if h.nmpc_failing_s > to.nmpc_failure_land_s:
            return "nmpc_failure", (
                f"NMPC failing for {h.nmpc_failing_s:.2f} s (limit {to.nmpc_failure_land_s:g} s): landing on the fallback"
            )
        return None

    def _estimator_report(self, t_s: float, h: Health) -> None:
        """An event when the estimator's level leaves OK (WARNING, with its reason and counts)
        and when it is back (NOTICE); HOLD and LAND are the state changes' own events."""
        level, seen = h.estimator_level, self._estimator_level
        if level is seen:
            return
        self._estimator_level = level
        if seen is HealthLevel.OK:
            self._event(Event(t_s, Severity.WARNING, f"estimator warning: {h.estimator_text}"))
        elif level is HealthLevel.OK:
            self._event(Event(t_s, Severity.NOTICE, "estimator consistent again"))

    def report(self, t_s: float, severity: Severity, text: str) -> None:
        """Record an event that does not change the state (NMPC fallback, dropped command...)."""
        self._event(Event(t_s, severity, text))
