"""The send side of :class:`~dsam_companion.io.mavlink.MavlinkLink`: encoding onto the
transport (one write per :meth:`~_Sender.batched` block) and the ``send_*`` API for the DSAM
messages, heartbeats, STATUSTEXT and commands. Non-finite commands are refused
(:class:`~dsam_companion.io.mavlink.NonFiniteCommandError`) and nothing is sent."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Sequence
from typing import TYPE_CHECKING, Any

from ..dialect.generated import dsam as dialect
from .messages import (
    MAVLink_message,
    NonFiniteCommandError,
    controller_status_msg,
    joint_position_cmd,
    rotor_speed_cmd,
    sensor_msg,
)

if TYPE_CHECKING:
    from ...config.link import LinkParams
    from .codec import MavlinkCodec


class _Sender:
    """Mixin of :class:`~dsam_companion.io.mavlink.MavlinkLink` (which sets these attributes):
    the send path and the ``send_*`` API."""

    params: LinkParams
    codec: MavlinkCodec
    transport: Any
    tlog: Any
    tx_failed: int
    _batch: list[bytes] | None

    def send(self, msg: MAVLink_message) -> bytes:
        """Encode, write to the transport and (if it went out) to the tlog; returns the frame.
        Inside :meth:`batched` the frame is queued and written with the others at its end."""
        buf = self.codec.encode(msg)
        if self._batch is not None:
            self._batch.append(buf)
        else:
            self._write((buf,))
        return buf

    def _write(self, frames: Sequence[bytes]) -> None:
        if not self.transport.write(frames[0] if len(frames) == 1 else b"".join(frames)):
            self.tx_failed += len(frames)  # not in the tlog: they never left
        elif self.tlog is not None:
            for f in frames:
                self.tlog.write_frame(f)

    @contextlib.contextmanager
    def batched(self) -> Iterator[None]:
        """Frames sent inside the block go out together at its end, in order: one datagram on
        UDP (a MAVLink stream may carry several frames per datagram), one write on a serial
        line. One system call per control tick instead of one per command: each send on a busy
        loopback costs a wake-up of the receiver. Frames queued before an exception are still
        sent."""
        if self._batch is not None:  # nested: the outer block writes
            yield
            return
        self._batch = []
        try:
            yield
        finally:
            frames, self._batch = self._batch, None
            if frames:
                self._write(frames)

    def _target(self, target_system: int | None, target_component: int | None) -> tuple[int, int]:
        p = self.params.peer
        return (
            p.system_id if target_system is None else target_system,
            p.component_id if target_component is None else target_component,
        )

    def send_heartbeat(self) -> bytes:
        return self.send(
            dialect.MAVLink_heartbeat_message(
                self._hb_type, self._hb_autopilot, self.base_mode, self.custom_mode, self.system_status, 3
            )
        )

    def set_heartbeat_status(
        self, base_mode: int | None = None, custom_mode: int | None = None, system_status: int | None = None
    ) -> None:
        if base_mode is not None:
            self.base_mode = int(base_mode)
        if custom_mode is not None:
            self.custom_mode = int(custom_mode)
        if system_status is not None:
            self.system_status = int(system_status)

    def send_rotor_speeds(self, rotor_speed_rad_s: Any, sample_time_us: int) -> bytes:
        """DSAM_ROTOR_SPEED_CMD to the peer. Raises :class:`NonFiniteCommandError` (nothing sent)
        on NaN/Inf; speeds are clipped to [0, 6553.4] rad/s."""
        ts, tc = self._target(None, None)
        return self.send(rotor_speed_cmd(ts, tc, sample_time_us, rotor_speed_rad_s))

    def send_joint_positions(self, joint_pos_rad: Any, sample_time_us: int) -> bytes:
        """DSAM_JOINT_POSITION_CMD to the peer. Raises :class:`NonFiniteCommandError` on NaN/Inf."""
        ts, tc = self._target(None, None)
        return self.send(joint_position_cmd(ts, tc, sample_time_us, joint_pos_rad))

    def send_sensor(
        self,
        sample_time_us: int,
        gyro_body_rad_s: Any,
        specific_force_body_mps2: Any,
        rotor_speed_rad_s: Any,
        joint_angle_rad: Any,
        status_flags: int = 0,
    ) -> bytes:
        """DSAM_SENSOR (flight controller / SITL side)."""
        return self.send(
            sensor_msg(
                sample_time_us,
                gyro_body_rad_s,
                specific_force_body_mps2,
                rotor_speed_rad_s,
                joint_angle_rad,
                status_flags,
            )
        )

    def send_controller_status(
        self,
        time_boot_ms: int,
        state: int,
        failsafe_flags: int,
        ee_pos_err_m: float,
        tick_latency_ms: float,
        nmpc_solve_ms: float,
        deadline_misses: int,
    ) -> bytes:
        return self.send(
            controller_status_msg(
                time_boot_ms,
                state,
                failsafe_flags,
                ee_pos_err_m,
                tick_latency_ms,
                nmpc_solve_ms,
                deadline_misses,
            )
        )

    def send_statustext(self, text: str, severity: int = dialect.MAV_SEVERITY_INFO) -> list[bytes]:
        """STATUSTEXT; texts longer than 50 bytes go out in chunks (id / chunk_seq)."""
        raw = text.encode("utf-8", errors="replace")
        if len(raw) <= 50:
            return [self.send(dialect.MAVLink_statustext_message(severity, raw, 0, 0))]
        self._statustext_id = self._statustext_id % 65535 + 1
        chunks = [raw[i : i + 50] for i in range(0, len(raw), 50)][:256]
        return [
            self.send(dialect.MAVLink_statustext_message(severity, c, self._statustext_id, i))
            for i, c in enumerate(chunks)
        ]

    def send_command_long(
        self,
        command: int,
        params: Sequence[float] = (),
        *,
        target_system: int | None = None,
        target_component: int | None = None,
        confirmation: int = 0,
    ) -> bytes:
        if len(params) > 7:
            raise ValueError(f"COMMAND_LONG takes at most 7 parameters, got {len(params)}")
        p = [float(v) for v in params] + [0.0] * (7 - len(params))
        if not all(math.isfinite(v) for v in p):
            raise NonFiniteCommandError(f"COMMAND_LONG parameters must be finite, got {p}")
        ts, tc = self._target(target_system, target_component)
        return self.send(dialect.MAVLink_command_long_message(ts, tc, command, confirmation, *p))

    def send_arm(self, arm: bool, **target: int) -> bytes:
        """MAV_CMD_COMPONENT_ARM_DISARM (param1 = 1 arm, 0 disarm)."""
        return self.send_command_long(dialect.MAV_CMD_COMPONENT_ARM_DISARM, [1.0 if arm else 0.0], **target)

    def send_command_ack(
        self, command: int, result: int, *, target_system: int, target_component: int, progress: int = 0
    ) -> bytes:
        return self.send(
            dialect.MAVLink_command_ack_message(command, result, progress, 0, target_system, target_component)
        )
