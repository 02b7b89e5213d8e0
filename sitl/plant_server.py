"""The SITL's plant for an outside flight controller: ``dsam-sitl --fc external --plant-port P``.

The plant (:class:`~sitl.plant.Plant`) and its mocap publisher (Zenoh, as the SITL publishes),
without the flight-controller emulator: a flight controller of its own (the C reference's host
harness, ``firmware/host/fc_host.c --plant 127.0.0.1:P``) stands between the plant and the
companion and speaks MAVLink with the companion itself. The two exchange raw actuator and
sensor data over a small local UDP protocol, one datagram each way per sensor frame:

    command (FC -> plant, 36 B, little endian)
        "DPC1", seq u32, rotor_cmd_rad_s f32[4], joint_goal_rad f32[2],
        goal_new u8, armed u8, failsafe u8, pad u8
    sample (plant -> FC, 84 B)
        "DPS1", seq u32, imu_time_us u64, gyro_rad_s f32[3] (body FLU),
        specific_force_mps2 f32[3] (body FLU), rotor_speed_rad_s f32[4], joint_angle_rad f32[2],
        rotor_time_us u64, joint_time_us u64, rotor_valid u8, joint_valid u8, pad u16

Each new command (a seq other than the last one) is held for one frame (``steps_per_frame``
physics steps; the joint goal goes to the servos when ``goal_new``), then the frame's samples
go back to the sender with the same seq: the IMU as the mean of the frame's samples (what an
FC's IMU driver integrates, ``flight_controller.imu_output = "mean"``), the newest rotor
telemetry and encoder reading with their sample times. The plant's simulated clock (t = 0 at
the start, in microseconds) is the FC clock, so the mocap capture times the companion receives
are on the clock of the FC's sensor frames, as in the SITL. A repeated seq (the FC re-sent a
command whose sample it did not get) is answered with the same sample without stepping.
Malformed datagrams are counted and dropped. The FC paces the exchange (real time); the
plant steps when asked, so the pair runs in lockstep between themselves.

Logs (``--log-dir``): ``structured/`` with ``truth`` (the plant's ground truth, as the SITL's),
``fc`` (per frame: what the outside FC commanded), ``mocap`` (every published pose);
``summary.json`` at exit.
"""

from __future__ import annotations

import json
import math
import select
import socket
import struct
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .plant import Plant, TruthLog
from .server import MOCAP_FIELDS, TRUTH_UNITS

COMMAND = struct.Struct("<4sI4f2f4B")
SAMPLE = struct.Struct("<4sIQ3f3f4f2fQQBBH")
COMMAND_MAGIC = b"DPC1"
SAMPLE_MAGIC = b"DPS1"
PLANT_FC_FIELDS = [
    ("t_s", "s"),
    ("seq", "", (), "i8"),
    ("armed", "", (), "u1"),
    ("failsafe", "", (), "u1"),
    ("rotor_cmd_rad_s", "rad/s", (4,)),
    ("joint_goal_rad", "rad", (2,)),
]


@dataclass
class PlantCommand:
    seq: int
    rotor_cmd_rad_s: tuple[float, float, float, float]
    joint_goal_rad: tuple[float, float]
    goal_new: bool
    armed: bool
    failsafe: bool


def decode_command(data: bytes) -> PlantCommand | None:
    """A command datagram, or None if it is not one (wrong length or magic, non-finite values)."""
    if len(data) != COMMAND.size:
        return None
    magic, seq, w0, w1, w2, w3, e0, e1, goal_new, armed, failsafe, _ = COMMAND.unpack(data)
    if magic != COMMAND_MAGIC or not all(math.isfinite(x) for x in (w0, w1, w2, w3)):
        return None
    goal_ok = math.isfinite(e0) and math.isfinite(e1)
    return PlantCommand(
        seq, (w0, w1, w2, w3), (e0, e1), bool(goal_new) and goal_ok, bool(armed), bool(failsafe)
    )


def encode_command(cmd: PlantCommand) -> bytes:
    return COMMAND.pack(
        COMMAND_MAGIC, cmd.seq, *cmd.rotor_cmd_rad_s, *cmd.joint_goal_rad,
        int(cmd.goal_new), int(cmd.armed), int(cmd.failsafe), 0,
    )  # fmt: skip


def _us(t_s: float) -> int:
    return max(round(t_s * 1e6), 0)


class PlantServer:
    """The plant behind the UDP protocol above (see the module doc)."""

    def __init__(self, plant: Plant, sock: socket.socket, mocap_publisher=None, flight_log=None,
                 duration_s: float | None = None):  # fmt: skip
        self.plant = plant
        self.sock = sock
        self.mocap = mocap_publisher
        self.log = flight_log
        self.duration_s = duration_s
        sr = plant.params.flight_controller.sensor_rate_hz
        self.steps_per_frame = max(1, round(plant.params.physics.rate_hz / sr))
        self.frame_s = self.steps_per_frame * plant.h
        self._stop = False
        self._last_seq: int | None = None
        self._last_reply = b""
        self._rotor = None
        self._joint = None
        self.frames = self.repeats = self.malformed = self.seq_gaps = 0
        self.mocap_published = self.mocap_errors = 0
        self._truth = self._fc = self._mocap_ch = None
        if flight_log is not None:
            cols = [(n, TRUTH_UNITS.get(n, ""), () if w == 1 else (w,)) for n, w in TruthLog._COLS]
            self._truth = flight_log.channel("truth", cols)
            self._fc = flight_log.channel("fc", PLANT_FC_FIELDS)
            self._mocap_ch = flight_log.channel("mocap", MOCAP_FIELDS)

    def request_stop(self) -> None:
        self._stop = True

    @property
    def _done(self) -> bool:
        d = self.duration_s
        return d is not None and self.plant.t_s >= d - 0.5 * self.plant.h

    def run(self) -> dict:
        """Serve until the duration (simulated), a stop request; returns the summary."""
        t0 = time.monotonic()
        fd = self.sock.fileno()
        while not self._stop and not self._done:
            r, _, _ = select.select([fd], [], [], 0.2)
            if not r:
                continue
            try:
                data, addr = self.sock.recvfrom(512)
            except BlockingIOError:
                continue
            self.handle(data, addr)
        return self.summary(time.monotonic() - t0)

    def handle(self, data: bytes, addr) -> None:
        cmd = decode_command(data)
        if cmd is None:
            self.malformed += 1
            return
        if cmd.seq == self._last_seq:
            self.repeats += 1
            self.sock.sendto(self._last_reply, addr)
            return
        if self._last_seq is not None and cmd.seq != (self._last_seq + 1) % (1 << 32):
            self.seq_gaps += 1
        self._last_seq = cmd.seq
        self._last_reply = self.step_frame(cmd)
        self.sock.sendto(self._last_reply, addr)

    def step_frame(self, cmd: PlantCommand) -> bytes:
        """One frame with the command held; the sample datagram of its end."""
        pl = self.plant
        goal = list(cmd.joint_goal_rad) if cmd.goal_new else None
        for _ in range(self.steps_per_frame):
            pl.step(cmd.rotor_cmd_rad_s, goal)
            goal = None
        batch = pl.sensors()
        self.frames += 1
        if batch.rotors:
            self._rotor = batch.rotors[-1]
        if batch.joints:
            self._joint = batch.joints[-1]
        if batch.imu:
            gyro = np.mean([s.gyro_rad_s_body for s in batch.imu], axis=0)
            acc = np.mean([s.specific_force_mps2_body for s in batch.imu], axis=0)
            t_imu = batch.imu[-1].t_s
        else:  # cannot happen with imu.rate_hz a multiple of the frame rate
            gyro, acc, t_imu = np.zeros(3), np.zeros(3), pl.t_s
        rs, js = self._rotor, self._joint
        reply = SAMPLE.pack(
            SAMPLE_MAGIC, cmd.seq, _us(t_imu), *gyro.tolist(), *acc.tolist(),
            *(rs.omega_rad_s.tolist() if rs is not None else [0.0] * 4),
            *(js.eta_rad.tolist() if js is not None else [0.0, 0.0]),
            _us(rs.t_s) if rs is not None else 0, _us(js.t_s) if js is not None else 0,
            int(rs is not None), int(js is not None), 0,
        )  # fmt: skip
        for s in batch.mocap:
            self._publish_mocap(s)
        if self._truth is not None and len(batch.truth):
            rows = np.empty(len(batch.truth), dtype=self._truth.dtype)
            for name, _ in TruthLog._COLS:
                rows[name] = getattr(batch.truth, name)
            self._truth.write_array(rows)
        if self._fc is not None:
            self._fc.write_values(
                pl.t_s, cmd.seq, int(cmd.armed), int(cmd.failsafe), cmd.rotor_cmd_rad_s, cmd.joint_goal_rad
            )
        return reply

    def _publish_mocap(self, s) -> None:
        if self.mocap is not None:
            try:
                self.mocap.publish_sample(s)
            except ValueError:
                self.mocap_errors += 1
                return
        self.mocap_published += 1
        if self._mocap_ch is not None:
            p = s.p_world_m if not s.occluded else np.zeros(3)
            q = s.q_wxyz if not s.occluded else np.zeros(4)
            self._mocap_ch.write_values(s.t_capture_s, s.t_arrival_s, s.frame_number, int(s.occluded), p, q)

    def summary(self, wall_s: float) -> dict:
        return {
            "fc": "external",
            "sim_time_s": self.plant.t_s,
            "wall_time_s": wall_s,
            "frames": self.frames,
            "repeats": self.repeats,
            "malformed": self.malformed,
            "seq_gaps": self.seq_gaps,
            "mocap_published": self.mocap_published,
            "mocap_errors": self.mocap_errors,
        }

    def close(self, summary: dict | None = None) -> None:
        try:
            if summary is not None and self.log is not None:
                (Path(self.log.run_dir) / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        finally:
            try:
                if self.log is not None:
                    self.log.close()
            finally:
                self.sock.close()
                if self.mocap is not None:
                    self.mocap.close()


def open_socket(port: int) -> socket.socket:
    """The plant's UDP socket on 127.0.0.1:port (0: a free port)."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind(("127.0.0.1", port))
    except OSError:
        s.close()
        raise
    s.setblocking(False)
    return s


__all__ = [
    "COMMAND",
    "SAMPLE",
    "PlantCommand",
    "PlantServer",
    "decode_command",
    "encode_command",
    "open_socket",
]
