"""What the companion tells the flight controller and the ground stations about itself
(:class:`Telemetry`): its state in the heartbeat (``custom_mode``: DSAM_COMPANION_STATE; base
mode and system status), its events as STATUSTEXT, and DSAM_CONTROLLER_STATUS at
``telemetry.status_rate_hz`` with the failsafe causes in force as ``failsafe_flags`` (and, to
the ground station, the estimator's rejected and re-anchored poses and its windowed NIS as
named values); and the tables that map them. The ground-station side (:mod:`.gcs`) reads the same tables back.
"""

from __future__ import annotations

import math
from collections import deque

import numpy as np

from ..io.mavlink import controller_status_msg, dialect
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
    # the dialect has no bit of its own for it: an estimator not to be trusted
    "estimator_inconsistent": dialect.DSAM_FAILSAFE_FLAGS_ESTIMATOR_DIVERGED,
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


EVENT_TEXT_BYTES = 200  # the ``events`` log keeps a text's first 200 bytes (a STATUSTEXT's most)


def encode_event_text(text: str) -> np.ndarray:
    """``text`` as the ``events`` log channel stores it: UTF-8 cut at ``EVENT_TEXT_BYTES``
    (never inside a character), zero-padded."""
    raw = text.encode("utf-8")[:EVENT_TEXT_BYTES].decode("utf-8", errors="ignore").encode("utf-8")
    out = np.zeros(EVENT_TEXT_BYTES, dtype=np.uint8)
    out[: len(raw)] = np.frombuffer(raw, dtype=np.uint8)
    return out


class Telemetry:
    """The companion's voice on the FC link ``fc`` and the ground-station link ``gcs`` (None:
    none). ``events`` (a log channel, set by the runtime with each log it opens) records each
    STATUSTEXT's time and severity; ``event_texts`` keeps the newest 1024 texts (all: the tlog).
    In ``lockstep`` (simulated time) there is no wall-clock deadline: no overrun flag and no
    miss count in the status."""

    def __init__(self, fc, gcs, *, status_rate_hz: float, deadline_s: float, lockstep: bool):
        self.fc, self.gcs = fc, gcs
        self.deadline_s, self.lockstep = deadline_s, lockstep
        self.events = None
        self.causes = None  # () -> the names of the failsafe causes in force (CAUSE_FLAGS keys)
        self._state = State.BOOT
        self.event_texts: deque[tuple[float, int, str]] = deque(maxlen=1024)
        self._status_period_s = 1.0 / status_rate_hz if status_rate_hz > 0 else None
        self._next_status_t = -math.inf
        self._dropped_reported = 0

    def _links(self, gcs_only: bool = False) -> list:
        return [link for link in ((self.gcs,) if gcs_only else (self.fc, self.gcs)) if link is not None]

    def heartbeat(self, state: State, *, announce: bool = False) -> None:
        """The heartbeat of ``state`` on both links; ``announce``: sent at once (a state change),
        not only at the next 1 Hz beat."""
        mode = heartbeat_mode(state)
        self._state = state
        for link in self._links():
            link.set_heartbeat_status(*mode)
        if announce:
            for link in self._links():
                link.send_heartbeat()

    def statustext(self, t_fc: float, text: str, severity: int, *, gcs_only: bool = False) -> None:
        """An event to the logs and as STATUSTEXT to both links (``gcs_only``: the operator's
        business, e.g. a refused command, stays off the flight controller's UART)."""
        self.event_texts.append((t_fc, int(severity), text))
        if self.events is not None:
            self.events.write(
                t_fc_s=t_fc,
                severity=float(severity),
                state=STATE_CODE[self._state],
                failsafe_flags=self._cause_flags(),
                text=encode_event_text(text),
            )
        for link in self._links(gcs_only):
            link.send_statustext(text[:200], severity)

    def _cause_flags(self) -> int:
        flags = 0
        if self.causes is not None:
            for cause in self.causes():
                flags |= CAUSE_FLAGS.get(cause, 0)
        return flags

    def status_due(self, t_fc: float) -> bool:
        return self._status_period_s is not None and t_fc >= self._next_status_t

    def status(self, t_fc: float, core, out, latency_s: float, *, flags: int = 0, misses: int = 0) -> None:
        """DSAM_CONTROLLER_STATUS to both links, if due at ``t_fc`` (FC clock). ``out`` is the
        tick's output, None when the failsafes ran on the clock (no frame); ``flags``: the
        runtime's own failsafe flags (link lost, FC clock reset); ``misses``: deadline misses."""
        if not self.status_due(t_fc):
            return
        self._next_status_t = t_fc + self._status_period_s
        for cause in core.active_causes():
            flags |= CAUSE_FLAGS.get(cause, 0)
        if out is not None and out.diagnostics is not None and not out.nmpc_ok:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_NMPC_FAILURE
        if not self.lockstep and latency_s > self.deadline_s:
            flags |= dialect.DSAM_FAILSAFE_FLAGS_DEADLINE_OVERRUN
        if core.dropped_commands > self._dropped_reported:
            self._dropped_reported = core.dropped_commands
            flags |= dialect.DSAM_FAILSAFE_FLAGS_NONFINITE_COMMAND
        ee_err = math.nan
        if out is not None and core.sm.flying and core.ekf.initialized:
            p_e, _ = core.model.ee_pose(out.q_est)
            ee_err = float(np.linalg.norm(np.asarray(p_e) - out.p_e_ref_world_m))
        monitor = core.ekf.monitor
        msg = controller_status_msg(
            int(t_fc * 1e3),
            STATE_CODE[core.sm.state],
            flags,
            ee_err,
            latency_s * 1e3,
            core.last_nmpc_solve_s * 1e3,
            0 if self.lockstep else misses,
            ekf_rejected_poses=monitor.rejected,
            ekf_reanchors=monitor.reanchored,
            ekf_nis_mean=monitor.nis_mean,
        )
        for link in self._links():
            link.send(msg)
