"""The companion's structured log channels (``structured/`` of a run directory, read with
:func:`dsam_companion.io.log.read_structured_log`): ``tick``, one record per tick (every tick
armed and in flight, ``logging.idle_tick_rate_hz`` on the ground), and ``events``, one record
per STATUSTEXT the companion sent: its FC time, severity, the companion's state when it was
sent (a tick's texts go out after its last state change: "ready -> armed" of a tick that also
took off is logged in TAKEOFF; the text names both states), the failsafe
causes in force (``DSAM_FAILSAFE_FLAGS`` bits, as in DSAM_CONTROLLER_STATUS) and the text
(UTF-8, at most ``EVENT_TEXT_BYTES``; a state change reads "from -> to: why"). Read them back
with :func:`read_events`.
"""

from __future__ import annotations

import math

import numpy as np

from ..io.log import Field, FlightLog
from .telemetry import EVENT_TEXT_BYTES, STATE_CODE

TICK_FIELDS = [
    Field("t_fc_s", "s"),
    Field("state", "enum DSAM_COMPANION_STATE"),
    Field("latency_s", "s, frame arrived -> rotor command written"),
    Field("queued_s", "s, frame arrived -> the loop read it (busy before)"),
    Field("core_tick_s", "s, core.tick: estimator, state machine, mission, scheme"),
    Field("after_command_s", "s, after the command: the deferred NMPC solve"),
    Field("p_b_est_world_m", "m", (3,)),
    Field("q_IB_est_wxyz", "", (4,)),
    Field("eta_est_rad", "rad", (2,)),
    Field("v_b_est_world_mps", "m/s", (3,)),
    Field("p_e_ref_world_m", "m", (3,)),
    Field("n_e_ref_world", "", (3,)),
    Field("f_n_ref_n", "N, reference normal force on the surface"),
    Field("contact_indicator_ref", "0..1, the reference expects contact"),
    Field("rotor_cmd_rad_s", "rad/s", (4,)),
    Field("joint_cmd_rad", "rad", (2,)),
    Field("nmpc_ok", "bool"),
    Field("nmpc_solved", "bool, an NMPC tick (its solve runs after the command)"),
    Field("f_ext_est_world_n", "N", (3,)),
    Field("thrust_cmd_n", "N, body-z thrust asked of the allocation (NaN: none)"),
    Field("torque_cmd_body_nm", "N m, body torque asked of the allocation", (3,)),
    Field("specific_force_body_mps2", "m/s^2, as received", (3,)),
    Field("rotor_speed_rad_s", "rad/s, telemetry as received", (4,)),
]
EVENT_FIELDS = [
    Field("t_fc_s", "s"),
    Field("severity", "MAV_SEVERITY"),
    Field("state", "enum DSAM_COMPANION_STATE, when the text was sent", (), "i2"),
    Field("failsafe_flags", "DSAM_FAILSAFE_FLAGS of the causes in force", (), "u4"),
    Field("text", "UTF-8, zero-padded", (EVENT_TEXT_BYTES,), "u1"),
]


def read_events(run_dir) -> list[dict]:
    """The ``events`` of a run directory as dicts: ``t_fc_s``, ``severity``, ``state`` (its
    name, e.g. "HOVER"), ``failsafe_flags`` and ``text``."""
    from ..io.log import read_structured_log
    from .telemetry import mode_name

    rows = read_structured_log(run_dir).get("events")
    if rows is None:
        return []
    return [
        {
            "t_fc_s": float(r["t_fc_s"]),
            "severity": int(r["severity"]),
            "state": mode_name(int(r["state"])),
            "failsafe_flags": int(r["failsafe_flags"]),
            "text": bytes(r["text"]).rstrip(b"\x00").decode("utf-8", errors="replace"),
        }
        for r in rows
    ]


def open_channels(log: FlightLog):
    """The (tick, events) channels of a run's log."""
    return log.channel("tick", TICK_FIELDS), log.channel("events", EVENT_FIELDS)


def _num(x) -> float:
    return math.nan if x is None else float(x)


def _vec3(x) -> np.ndarray:
    return np.full(3, math.nan) if x is None else np.asarray(x, dtype=float)


def write_tick(
    channel, t: float, out, s, *, latency_s: float, queued_s: float, core_tick_s: float, after_s: float
) -> None:
    """One ``tick`` record: the core's output ``out`` for the sensor frame ``s`` (as decoded)
    at FC time ``t``, with the tick's timing."""
    channel.write(
        t_fc_s=t,
        state=float(STATE_CODE[out.state]),
        latency_s=latency_s,
        queued_s=queued_s,
        core_tick_s=core_tick_s,
        after_command_s=after_s,
        p_b_est_world_m=out.q_est[0:3],
        q_IB_est_wxyz=out.q_est[3:7],
        eta_est_rad=out.q_est[7:9],
        v_b_est_world_mps=out.v_est[0:3],
        p_e_ref_world_m=out.p_e_ref_world_m,
        n_e_ref_world=out.n_e_ref_world,
        f_n_ref_n=out.f_n_ref_n,
        contact_indicator_ref=out.contact_indicator_ref,
        rotor_cmd_rad_s=out.rotor_speed_cmd_rad_s if out.rotor_speed_cmd_rad_s is not None else np.zeros(4),
        joint_cmd_rad=out.joint_cmd_rad if out.joint_cmd_rad is not None else np.zeros(2),
        nmpc_ok=float(out.nmpc_ok),
        nmpc_solved=float(out.nmpc_solved),
        f_ext_est_world_n=out.f_ext_world_n,
        thrust_cmd_n=_num(getattr(out.diagnostics, "thrust_cmd_n", None)),
        torque_cmd_body_nm=_vec3(getattr(out.diagnostics, "torque_cmd_body_nm", None)),
        specific_force_body_mps2=s.specific_force_body_mps2,
        rotor_speed_rad_s=s.rotor_speed_rad_s,
    )
