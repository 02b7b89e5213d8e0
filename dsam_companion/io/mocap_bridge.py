"""The mocap bridge: a real motion-capture system -> the project's Zenoh pose schema.

``dsam-mocap-bridge --config NAME_OR_PATH`` reads ``params/mocap/bridge_*.toml`` (see
:class:`~dsam_companion.config.mocap.MocapBridgeParams`), takes frames from a pose source
(:mod:`dsam_companion.io.mocap_sources`: a ``motioncapture`` backend, or the synthetic source)
and, for every frame and every mapped rigid body, publishes one pose in the schema of
:mod:`dsam_companion.io.mocap` on ``vicon/<subject>/pose``, with the ``[publisher]`` session of
the link file the bridge file names.

What is published
-----------------
- Frame number: the source's own where it has one (the synthetic source's count, the SITL's
  arena stream: a lockstep SITL announces its frames by these numbers), else the bridge's own
  count of source frames, from 0 at every start (the ``motioncapture`` binding has none); the
  subscriber treats a jump back as a restart.
- Capture time: the source's estimate (delivery time on ``time.monotonic`` minus
  ``capture_latency_s``, see :mod:`~dsam_companion.io.mocap_sources`), integer microseconds.
  On the host of the companion this is the clock its subscriber stamps arrivals with, so
  arrival - capture is the whole latency (capture latency + bridge + Zenoh).
- Position and attitude converted from the arena's frame A and the rigid body's own axes B' to
  the project's world frame W (z up) and body frame B (FLU), quaternion [w, x, y, z]:
  p_W = p_world_arena + R_WA p_A, q_WB = q_WA * q_AB' * q_B'B (:class:`FrameTransform`).
- A mapped body absent from a frame (lost, occluded), or delivered non-finite or with a
  quaternion norm off by more than ``SOURCE_QUAT_TOLERANCE``, is published with the schema's
  occluded flag (position and quaternion zero): the subscriber counts it and keeps aging the
  last good pose.

The publisher puts with congestion control DROP and ``express`` (as
:class:`~dsam_companion.io.mocap.MocapPublisher` does): the bridge never blocks on the network,
a pose Zenoh cannot send at once is lost, never delayed. The bridge opens one session and one
publisher per subject (``MocapPublisher`` has one key per session).

Counters (:class:`BridgeStats`) and a log line every ``stats_period_s``: frames, rate, poses
published / occluded / invalid per subject, frames the source skipped, put errors, and the
latency the bridge adds (frame delivered -> last put returned), median and max over the window.

Under systemd (``Type=notify``, ``deploy/dsam-mocap-bridge@.service``) the bridge sends
``READY=1`` once its session is open and the source connected, and feeds the watchdog from the
frame loop: a source that stops delivering frames (a mocap host gone) gets the service
restarted, which reconnects.
"""

from __future__ import annotations

import logging
import math
import os
import signal
import socket
import statistics
import sys
import threading
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import numpy as np
import zenoh

from ..config.args import ArgumentParser, positive_seconds_arg
from ..config.core import ParameterError
from ..config.mocap import (
    MOTIONCAPTURE_BACKENDS,
    MocapBridgeFrameParams,
    MocapBridgeSetup,
    load_mocap_bridge,
)
from .mocap import encode_pose, key_expr_for, zenoh_config
from .mocap_sources import (
    ArenaStreamSource,
    BodyPose,
    MotionCaptureSource,
    PoseSource,
    SourceFrame,
    SyntheticSource,
)

log = logging.getLogger("dsam_companion.mocap_bridge")

SOURCE_QUAT_TOLERANCE = 1e-3  # | |q| - 1 | of a source quaternion above this: invalid (float32: ~1e-7)


# --------------------------------------------------------------------------------------------
# Frames
# --------------------------------------------------------------------------------------------
def quat_mul_wxyz(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product a * b, both [w, x, y, z]."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return np.array(
        (
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        )
    )


def quat_to_rot(q: np.ndarray) -> np.ndarray:
    """Rotation matrix of a unit quaternion [w, x, y, z]."""
    w, x, y, z = q
    return np.array(
        (
            (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
            (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
            (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
        )
    )


_H = math.sqrt(0.5)
# q taking a convention's axes to the z-up axes, [w, x, y, z]: y_up is +90 deg about x,
# (x, y, z)_zup = (x, -z, y)_yup.
AXES_TO_Z_UP_WXYZ: dict[str, np.ndarray] = {
    "z_up": np.array((1.0, 0.0, 0.0, 0.0)),
    "y_up": np.array((_H, _H, 0.0, 0.0)),
}


class FrameTransform:
    """Arena frame A / rigid-body axes B' -> world W (z up) / body B (FLU); see
    :class:`~dsam_companion.config.mocap.MocapBridgeFrameParams`."""

    def __init__(self, params: MocapBridgeFrameParams):
        half = 0.5 * math.radians(params.yaw_world_arena_deg)
        q_yaw = np.array((math.cos(half), 0.0, 0.0, math.sin(half)))
        self.q_world_arena_wxyz = quat_mul_wxyz(q_yaw, AXES_TO_Z_UP_WXYZ[params.arena_axes])
        q_b = AXES_TO_Z_UP_WXYZ[params.body_axes]
        self.q_bodymocap_body_wxyz = np.array((q_b[0], -q_b[1], -q_b[2], -q_b[3]))  # conj
        self.R_world_arena = quat_to_rot(self.q_world_arena_wxyz)
        self.p_world_arena_m = np.asarray(params.p_world_arena_m, dtype=float)

    def apply(self, pose: BodyPose) -> tuple[np.ndarray, np.ndarray]:
        """(p_world_m, q_wxyz = q_IB, unit) of one arena pose (its quaternion normalised)."""
        p = self.p_world_arena_m + self.R_world_arena @ pose.p_arena_m
        q = quat_mul_wxyz(
            quat_mul_wxyz(self.q_world_arena_wxyz, pose.q_arena_wxyz), self.q_bodymocap_body_wxyz
        )
        q = q / math.sqrt(float(q @ q))
        return p, (q if q[0] >= 0.0 else -q)  # one hemisphere: w >= 0


# --------------------------------------------------------------------------------------------
# Counters
# --------------------------------------------------------------------------------------------
@dataclass
class BridgeStats:
    """Lifetime counters of one bridge run; ``window_*`` since the last :meth:`roll_window`."""

    frames: int = 0
    skipped: int = 0  # frames the source skipped (reported or inferred from its intervals)
    put_errors: int = 0
    published: dict[str, int] = field(default_factory=dict)  # visible poses per subject
    occluded: dict[str, int] = field(default_factory=dict)  # occluded poses per subject (lost)
    invalid: dict[str, int] = field(default_factory=dict)  # non-finite / non-unit: sent occluded
    window_start_s: float = math.nan
    window_frames: int = 0
    window_latency_s: list[float] = field(default_factory=list)

    def roll_window(self, now_s: float) -> dict[str, float]:
        """The window's rate (Hz) and bridge latency (median, max, s); starts a new window."""
        span = now_s - self.window_start_s
        lat = self.window_latency_s
        out = {
            "rate_hz": self.window_frames / span if span > 0 else math.nan,
            "latency_median_s": statistics.median(lat) if lat else math.nan,
            "latency_max_s": max(lat) if lat else math.nan,
        }
        self.window_start_s, self.window_frames, self.window_latency_s = now_s, 0, []
        return out


def _bump(d: dict[str, int], k: str) -> None:
    d[k] = d.get(k, 0) + 1


# --------------------------------------------------------------------------------------------
# systemd notify (READY, WATCHDOG, STOPPING), minimal: inert outside systemd, never raises
# --------------------------------------------------------------------------------------------
class _SdNotify:
    def __init__(self, environ: Mapping[str, str] | None = None):
        env = os.environ if environ is None else environ
        addr = env.get("NOTIFY_SOCKET") or None
        self._addr = None if addr is None else ("\0" + addr[1:] if addr.startswith("@") else addr)
        usec, pid = env.get("WATCHDOG_USEC"), env.get("WATCHDOG_PID")
        self._half_period_s = (
            int(usec) / 2e6 if usec and usec.isdigit() and pid in (None, str(os.getpid())) else None
        )
        self._last = -math.inf
        self._sock = None
        if self._addr is not None:
            try:
                self._sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM | socket.SOCK_CLOEXEC)
                self._sock.setblocking(False)  # a full notify queue drops a message, never blocks the loop
            except OSError:
                self._sock = None

    def send(self, msg: str) -> None:
        if self._sock is not None:
            try:
                self._sock.sendto(msg.encode(), self._addr)
            except OSError:
                pass

    def watchdog(self, now_s: float) -> None:
        if self._half_period_s is not None and now_s - self._last >= self._half_period_s:
            self._last = now_s
            self.send("WATCHDOG=1")

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None


# --------------------------------------------------------------------------------------------
# The bridge
# --------------------------------------------------------------------------------------------
class MocapBridge:
    """Frames from ``source`` -> one pose per mapped subject per frame on Zenoh.

    Use as a context manager or call :meth:`close` (idempotent; closes the source too).
    """

    def __init__(
        self,
        setup: MocapBridgeSetup,
        source: PoseSource,
        clock: Callable[[], float] = time.monotonic,
    ):
        self.setup = setup
        self.source = source
        self._clock = clock
        self.transform = FrameTransform(setup.bridge.frame)
        self.subjects: dict[str, str] = dict(setup.bridge.subjects)  # rigid body -> subject
        self.stats = BridgeStats(window_start_s=clock())
        self._frame = 0
        self._session = zenoh.open(zenoh_config(setup.link.publisher))
        self._pubs: dict[str, zenoh.Publisher] = {}
        try:
            for body, subject in self.subjects.items():
                self._pubs[body] = self._session.declare_publisher(
                    key_expr_for(subject), congestion_control=zenoh.CongestionControl.DROP, express=True
                )
        except BaseException:
            self._session.close()
            raise

    def has_subscribers(self) -> bool:
        """Whether every subject's key has a matching subscriber."""
        return all(p.matching_status.matching for p in self._pubs.values())

    def step(self) -> SourceFrame | None:
        """Take one frame from the source and publish every mapped subject (None: the source
        had none within its poll interval)."""
        frame = self.source.next_frame()
        if frame is None:  # none within the source's poll interval
            return None
        st = self.stats
        n = self._frame if frame.frame_number is None else frame.frame_number
        self._frame += 1
        st.frames += 1
        st.window_frames += 1
        st.skipped += frame.skipped
        t_cap = frame.t_capture_s
        for body, pub in self._pubs.items():
            subject = self.subjects[body]
            pose = frame.bodies.get(body)
            occluded = pose is None
            p = q = None
            if not occluded:
                n2 = float(pose.q_arena_wxyz @ pose.q_arena_wxyz)
                if (
                    not np.all(np.isfinite(pose.p_arena_m))
                    or not math.isfinite(n2)
                    or abs(math.sqrt(n2) - 1.0) > SOURCE_QUAT_TOLERANCE
                ):
                    _bump(st.invalid, subject)
                    occluded = True
                else:
                    p, q = self.transform.apply(pose)
            try:
                pub.put(encode_pose(t_cap, n, p, q, occluded))
            except (ValueError, zenoh.ZError) as exc:
                st.put_errors += 1
                log.debug("put on %s failed: %s", subject, exc)
                continue
            _bump(st.occluded if occluded else st.published, subject)
        st.window_latency_s.append(self._clock() - frame.t_delivered_s)
        return frame

    def log_stats(self, now_s: float | None = None) -> dict[str, float]:
        """Log one stats line (and start a new window)."""
        st = self.stats
        w = st.roll_window(self._clock() if now_s is None else now_s)
        log.info(
            "frames %d (%.1f Hz), skipped %d, put errors %d, published %s, occluded %s, invalid %s, "
            "bridge latency median %.3f ms max %.3f ms",
            st.frames,
            w["rate_hz"],
            st.skipped,
            st.put_errors,
            st.published,
            st.occluded,
            st.invalid,
            w["latency_median_s"] * 1e3,
            w["latency_max_s"] * 1e3,
        )
        return w

    def run(
        self,
        stop: threading.Event | None = None,
        max_frames: int | None = None,
        duration_s: float | None = None,
        notifier: _SdNotify | None = None,
    ) -> BridgeStats:
        """Publish until ``stop`` is set, ``max_frames`` frames or ``duration_s`` have passed."""
        stop = threading.Event() if stop is None else stop
        t_end = math.inf if duration_s is None else self._clock() + duration_s
        period = self.setup.bridge.stats_period_s
        next_log = self._clock() + period
        while not stop.is_set() and (max_frames is None or self.stats.frames < max_frames):
            frame = self.step()
            now = self._clock()
            if notifier is not None and frame is not None:  # only frames feed the watchdog
                notifier.watchdog(now)
            if now >= next_log:
                self.log_stats(now)
                next_log = now + period
            if now >= t_end:
                break
        return self.stats

    def close(self) -> None:
        if not self._session.is_closed():
            for p in self._pubs.values():
                p.undeclare()
            self._session.close()
        self.source.close()

    def __enter__(self) -> MocapBridge:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def open_source(setup: MocapBridgeSetup) -> PoseSource:
    """The source a bridge file describes."""
    src = setup.bridge.capture
    bodies = list(setup.bridge.subjects)
    if src.backend == "synthetic":
        return SyntheticSource(src.rate_hz, bodies)
    if src.backend == "sitl":
        return ArenaStreamSource(int(src.options["port"]), src.rate_hz, src.capture_latency_s, bodies)
    assert src.backend in MOTIONCAPTURE_BACKENDS
    return MotionCaptureSource(src.backend, src.options, src.rate_hz, src.capture_latency_s, bodies)


# --------------------------------------------------------------------------------------------
# dsam-mocap-bridge
# --------------------------------------------------------------------------------------------
def main(argv: list[str] | None = None) -> int:
    ap = ArgumentParser(
        prog="dsam-mocap-bridge",
        description="Publish a motion-capture system's rigid bodies as the project's Zenoh mocap poses.",
    )
    ap.add_argument("--config", required=True, help="bridge file: params/mocap/<name>.toml name, or a path")
    ap.add_argument(
        "--duration-s", type=positive_seconds_arg, default=None, help="stop after this long, s (default: run)"
    )
    ap.add_argument(
        "--log-level",
        default="INFO",
        choices=("DEBUG", "INFO", "WARNING", "ERROR"),
        help="the bridge's log messages from this level on (default %(default)s)",
    )
    args = ap.parse_args(argv)
    logging.basicConfig(level=args.log_level, format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        setup = load_mocap_bridge(args.config)
    except ParameterError as exc:
        print(f"dsam-mocap-bridge: {exc}", file=sys.stderr)
        return 2
    b = setup.bridge
    log.info(
        "bridge %s: %s source at %g Hz, %s -> %s, publisher %s",
        b.name,
        b.capture.backend,
        b.capture.rate_hz,
        ", ".join(f"{k} -> {key_expr_for(v)}" for k, v in b.subjects.items()),
        setup.link.name,
        setup.link.publisher.listen_endpoints or setup.link.publisher.connect_endpoints,
    )
    stop = threading.Event()

    def _stop(*_a: object) -> None:
        stop.set()

    signal.signal(signal.SIGTERM, _stop)
    signal.signal(signal.SIGINT, _stop)
    notifier = _SdNotify()
    try:
        try:
            source = open_source(setup)
        except RuntimeError as exc:  # motioncapture missing, or its connect failed
            print(f"dsam-mocap-bridge: {b.capture.backend} source: {exc}", file=sys.stderr)
            return 1
        with MocapBridge(setup, source) as bridge:
            notifier.send(f"READY=1\nSTATUS=publishing {len(b.subjects)} subject(s)")
            bridge.run(stop, duration_s=args.duration_s, notifier=notifier)
            notifier.send("STOPPING=1")
            bridge.log_stats()
    finally:
        notifier.close()
    return 0


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
