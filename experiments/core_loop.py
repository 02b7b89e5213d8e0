"""The companion core flying the SITL plant in one process, on the SITL's noisy sensors: the
same ``CompanionCore.tick`` the runtime drives over MAVLink, without the transport. Used by the
runtime tests (state machine, failsafes) and as a fast stand-in for the loopback flight.

Per inner tick: the plant's new samples -> one flight-controller frame (the mean of the
period's IMU samples, as ``sitl/autopilot.py`` sends it; newest rotor telemetry and joint
encoder values) + every mocap pose that has arrived -> core ->
commands held for one inner period. No command (the core's choice outside flight) stops the
rotors, as the flight controller does when disarmed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from dsam_companion.io.mavlink import SensorSample
from dsam_companion.runtime.core import CompanionCore, TickOutput
from dsam_companion.runtime.statemachine import Command, State
from sitl.run import fly

from .record import FlightRecord


@dataclass
class CoreFlight:
    record: FlightRecord
    states: list[tuple[float, State]] = field(default_factory=list)
    events: list = field(default_factory=list)
    outputs: int = 0

    def state_at(self, t_s: float) -> State:
        s = self.states[0][1]
        for t, st in self.states:
            if t > t_s:
                break
            s = st
        return s


def fly_core(
    core: CompanionCore,
    plant,
    duration_s: float,
    *,
    script: list[tuple[float, Command]] = (),
    on_tick: Callable[[float, TickOutput], list[tuple[float, Command]] | None] | None = None,
    dt_s: float = 0.002,
    mocap_filter: Callable[[object], bool] | None = None,
    command_delay_ticks: int = 0,
) -> CoreFlight:
    """Fly for ``duration_s``; ``script`` holds operator commands (time, command);
    ``on_tick(t, out)`` may return more commands to issue at the next tick;
    ``mocap_filter(sample) -> bool`` drops poses (simulated link loss) when it returns False;
    ``command_delay_ticks`` > 0: the plant gets each command that many inner periods late (as a
    real-time link delivers it: the flight controller applies a command at its next step)."""
    if not (isinstance(command_delay_ticks, int) and command_delay_ticks >= 0):
        raise ValueError(f"command_delay_ticks must be an integer >= 0, got {command_delay_ticks!r}")
    in_transit: list[tuple[np.ndarray, np.ndarray]] = []
    pending = sorted(script, key=lambda c: c[0])
    flight = CoreFlight(FlightRecord())
    gyro = np.zeros(3)
    f = np.array([0.0, 0.0, 9.81])
    rotors = np.zeros(4)
    joints = plant.state.q[7:9].copy()
    last = [None, pending]  # the last state seen, the commands still to issue

    def step(_k: int, t: float):
        nonlocal gyro, f, rotors, joints
        batch = plant.sensors(t)
        if batch.imu:  # like the flight controller: the mean of the frame period's IMU samples
            gyro = np.mean([s.gyro_rad_s_body for s in batch.imu], axis=0)
            f = np.mean([s.specific_force_mps2_body for s in batch.imu], axis=0)
        if batch.rotors:
            rotors = batch.rotors[-1].omega_rad_s
        if batch.joints:
            joints = batch.joints[-1].eta_rad
        for m in batch.mocap:
            if mocap_filter is None or mocap_filter(m):
                core.on_mocap(m)
        todo = last[1]
        while todo and todo[0][0] <= t:
            _, cmd = todo.pop(0)
            core.command(t, cmd)
        out = core.tick(SensorSample.at(t, gyro, f, rotors, joints))
        core.after_command()  # as the runtime: after the commands are out
        flight.outputs += 1
        if out.state is not last[0]:
            flight.states.append((t, out.state))
            last[0] = out.state
        flight.events.extend(out.events)
        if on_tick is not None:
            more = on_tick(t, out)
            if more:
                last[1] = sorted([*todo, *more], key=lambda c: c[0])
        st = plant.state
        rotor_cmd = out.rotor_speed_cmd_rad_s if out.rotor_speed_cmd_rad_s is not None else np.zeros(4)
        joint_cmd = out.joint_cmd_rad if out.joint_cmd_rad is not None else st.q[7:9]
        _append(flight.record, core, t, st, out, rotor_cmd, joint_cmd)
        if command_delay_ticks:
            in_transit.append((rotor_cmd, joint_cmd))
            if len(in_transit) <= command_delay_ticks:  # nothing has arrived yet: the FC holds
                return np.zeros(4), st.q[7:9]
            return in_transit.pop(0)
        return rotor_cmd, joint_cmd

    fly(plant, step, int(round(duration_s / dt_s)), dt_s)
    return flight


def _append(record: FlightRecord, core: CompanionCore, t: float, st, out: TickOutput, rotor_cmd, joint_cmd):
    p_e, n_e = _ee(core, st.q)
    record.append(
        t_s=t,
        p_b_world_m=st.q[0:3],
        q_IB_wxyz=st.q[3:7],
        eta_rad=st.q[7:9],
        p_e_world_m=p_e,
        n_e_world=n_e,
        p_e_ref_world_m=out.p_e_ref_world_m,
        n_e_ref_world=out.n_e_ref_world,
        f_n_ref_n=out.f_n_ref_n,
        contact_indicator_ref=out.contact_indicator_ref,
        f_normal_world_n=st.contact.normal_force_world_n,
        f_friction_world_n=st.contact.friction_force_world_n,
        f_disturbance_world_n=st.disturbance_force_world_n,
        rotor_cmd_rad_s=rotor_cmd,
        rotor_speed_rad_s=st.rotor_speed_rad_s,
        joint_cmd_rad=joint_cmd,
        nmpc_ok=float(out.nmpc_ok),
        f_ext_est_world_n=out.f_ext_world_n,
    )


def _ee(core: CompanionCore, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    p, R = core.model.ee_pose(q)
    return p, R[:, 0]
