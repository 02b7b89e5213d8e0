"""What the companion tells the flight controller and the ground stations about itself: its
state in the heartbeat (``custom_mode``: DSAM_COMPANION_STATE; base mode and system status),
the failsafe causes as DSAM_CONTROLLER_STATUS.failsafe_flags, and the tables that map them.
The ground-station side (:mod:`.gcs`) reads the same tables back.
"""

from __future__ import annotations

from ..io.mavlink import dialect
from .statemachine import State

STATE_CODE = {
    State.BOOT: dialect.DSAM_COMPANION_STATE_BOOT,
    State.SENSORS_ALIVE: dialect.DSAM_COMPANION_STATE_SENSORS_ALIVE,
    State.READY: dialect.DSAM_COMPANION_STATE_ESTIMATOR_CONVERGED,
    State.ARMED: dialect.DSAM_COMPANION_STATE_ARMED,
    State.TAKEOFF: dialect.DSAM_COMPANION_STATE_TAKEOFF,
    State.HOVER: dialect.DSAM_COMPANION_STATE_HOVER,
    State.TRAJECTORY: dialect.DSAM_COMPANION_STATE_TRAJECTORY,
    State.HOLD: dialect.DSAM_COMPANION_STATE_FAILSAFE,
    State.LAND: dialect.DSAM_COMPANION_STATE_LAND,
    State.DISARMED: dialect.DSAM_COMPANION_STATE_DISARMED,
    State.FC_FAILSAFE: dialect.DSAM_COMPANION_STATE_FAILSAFE,
    State.TOUCHDOWN: dialect.DSAM_COMPANION_STATE_TOUCHDOWN,
    State.CRASHED: dialect.DSAM_COMPANION_STATE_CRASHED,
}
# HOLD and FC_FAILSAFE share DSAM_COMPANION_STATE_FAILSAFE: read back as FC_FAILSAFE
CODE_STATE = {v: k for k, v in STATE_CODE.items() if k is not State.HOLD}

# DSAM_CONTROLLER_STATUS.failsafe_flags of the core's active causes (CompanionCore.active_causes)
CAUSE_FLAGS = {
    "mocap_lost": dialect.DSAM_FAILSAFE_FLAGS_MOCAP_LOST,
    "estimator_diverged": dialect.DSAM_FAILSAFE_FLAGS_ESTIMATOR_DIVERGED,
    "tracking_error": dialect.DSAM_FAILSAFE_FLAGS_TRACKING_ERROR,
    "crash": dialect.DSAM_FAILSAFE_FLAGS_CRASH,
    "deadline_sustained": dialect.DSAM_FAILSAFE_FLAGS_DEADLINE_SUSTAINED,
    "fc_link": dialect.DSAM_FAILSAFE_FLAGS_LINK_LOST,
    "nmpc_failure": dialect.DSAM_FAILSAFE_FLAGS_NMPC_FAILURE,
}

_AIRBORNE = frozenset({State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOLD, State.LAND, State.TOUCHDOWN})


def heartbeat_mode(state: State) -> tuple[int, int, int]:
    """The heartbeat's (base_mode, custom_mode, system_status) in ``state``: SAFETY_ARMED while
    armed; STANDBY from the start (the process is up and ticks every frame: the SITL's lockstep
    handshake waits for a heartbeat that is no longer MAV_STATE_BOOT), ACTIVE armed, CRITICAL in
    HOLD and FC_FAILSAFE, EMERGENCY when crashed."""
    armed = state in _AIRBORNE or state is State.ARMED
    base = dialect.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED | (dialect.MAV_MODE_FLAG_SAFETY_ARMED if armed else 0)
    if state is State.CRASHED:
        status = dialect.MAV_STATE_EMERGENCY
    elif state in (State.HOLD, State.FC_FAILSAFE):
        status = dialect.MAV_STATE_CRITICAL
    elif armed:
        status = dialect.MAV_STATE_ACTIVE
    else:
        status = dialect.MAV_STATE_STANDBY
    return base, STATE_CODE[state], status


def mode_name(custom_mode: int) -> str | None:
    """The dialect's name of a DSAM_COMPANION_STATE value without its prefix ("HOVER",
    "FAILSAFE"...), None for a value the dialect does not know."""
    entry = dialect.enums["DSAM_COMPANION_STATE"].get(int(custom_mode))
    if entry is None or entry.name.endswith("_ENUM_END"):
        return None
    return entry.name.removeprefix("DSAM_COMPANION_STATE_")
