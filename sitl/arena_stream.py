"""The SITL's mocap as a motion-capture system streams it: ``dsam-sitl --mocap-arena BRIDGE_FILE``.

Instead of publishing the companion's Zenoh poses itself, the SITL sends each mocap sample
(at its simulated arrival, in real time) as one arena-stream datagram
(:func:`dsam_companion.io.mocap_sources.encode_arena_frame`) to the UDP port of the bridge
file's ``[capture] options.port`` (backend ``sitl``); ``dsam-mocap-bridge --config BRIDGE_FILE``
turns them back into the companion's poses. The poses are expressed as that system would give
them: in the arena frame and with the rigid body's own axes of the bridge file's ``[frame]``
(e.g. Y-up like OptiTrack Motive, the arena yawed and shifted against the world), i.e. the
inverse of the bridge's :class:`~dsam_companion.io.mocap_bridge.FrameTransform`:
p_A = R_WA^T (p_W - p_world_arena), q_AB' = conj(q_WA) * q_WB * q_axes(body). The one rigid
body is the bridge file's first subject. An occluded sample is a frame without the body; a
lost sample is no frame (the bridge counts the gap in the frame numbers as skipped).
"""

from __future__ import annotations

import socket

import numpy as np

from dsam_companion.config.mocap import MocapBridgeSetup
from dsam_companion.io.mocap_bridge import AXES_TO_Z_UP_WXYZ, FrameTransform, quat_mul_wxyz
from dsam_companion.io.mocap_sources import BodyPose, encode_arena_frame


class ArenaStreamPublisher:
    """Stands in for :class:`~dsam_companion.io.mocap.MocapPublisher` in the SITL server
    (``publish_sample``, ``close``)."""

    def __init__(self, setup: MocapBridgeSetup, host: str = "127.0.0.1"):
        b = setup.bridge
        if b.capture.backend != "sitl":
            raise ValueError(
                f"{b.source}: [capture] backend must be 'sitl' for --mocap-arena (got {b.capture.backend!r})"
            )
        self.body = next(iter(b.subjects))
        self._t = FrameTransform(b.frame)
        q = self._t.q_world_arena_wxyz
        self._q_arena_world = np.array((q[0], -q[1], -q[2], -q[3]))
        self._q_axes_body = AXES_TO_Z_UP_WXYZ[b.frame.body_axes]
        self._addr = (host, int(b.capture.options["port"]))
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sent = 0
        self.send_errors = 0
        self.key_expr = f"udp://{host}:{self._addr[1]}"

    def arena_pose(self, p_world_m, q_wxyz) -> BodyPose:
        """World pose -> what the mocap system reports (see the module doc)."""
        p = self._t.R_world_arena.T @ (np.asarray(p_world_m, dtype=float) - self._t.p_world_arena_m)
        q = quat_mul_wxyz(
            quat_mul_wxyz(self._q_arena_world, np.asarray(q_wxyz, dtype=float)), self._q_axes_body
        )
        return BodyPose(p, q / np.linalg.norm(q))

    def publish_sample(self, s) -> None:
        bodies = {} if s.occluded else {self.body: self.arena_pose(s.p_world_m, s.q_wxyz)}
        data = encode_arena_frame(int(s.frame_number), max(round(s.t_capture_s * 1e6), 0), bodies)
        try:
            self._sock.sendto(data, self._addr)
            self.sent += 1
        except OSError:
            self.send_errors += 1

    def close(self) -> None:
        self._sock.close()


__all__ = ["ArenaStreamPublisher"]
