"""Motion-capture poses over Zenoh: the wire schema, a publisher and a latest-wins subscriber.

Key expression
--------------
``vicon/<subject>/pose`` (one subject per key; ``<subject>`` from the parameter file).

Wire schema, version 1 (80 bytes, little-endian, ``struct`` format ``<2sBBIQQ3d4d``)
------------------------------------------------------------------------------------
=======  =====  ==========  ================================================================
offset   size   type        field
=======  =====  ==========  ================================================================
0        2      char[2]     magic ``b"MP"``
2        1      uint8       schema version (``SCHEMA_VERSION`` = 1)
3        1      uint8       flags: bit 0 = occluded; bits 1..7 reserved, sent as 0, ignored
4        4      uint32      reserved, sent as 0, ignored
8        8      uint64      frame number (monotonic per publisher run)
16       8      uint64      capture time, integer microseconds (see *clock* below)
24       24     float64[3]  position of the body origin in the world frame, m (x, y, z; z up)
48       32     float64[4]  attitude quaternion q_IB (body -> world), order **w, x, y, z**
=======  =====  ==========  ================================================================

Quaternion order at this boundary is w, x, y, z (Hamilton), the project's own order: no
reordering happens anywhere. (Vicon's DataStream SDK gives x, y, z, w; a bridge from it must
reorder before calling :meth:`MocapPublisher.publish`.)

Clock of the capture time: the publisher's capture clock, microseconds. In the SITL it is the
simulation clock (the same time base as the flight-controller emulator's IMU sample times); on
the vehicle it is the mocap host's clock at the camera exposure. The receiver passes it through
unchanged; putting it into the estimator's time base is the runtime's job. Arrival times are
taken by the subscriber on its own clock (``time.monotonic`` unless another is injected).

If the occluded flag is set, position and quaternion carry no information (publishers write
zeros) and receivers must ignore them. A payload is *malformed* — counted and dropped, never
raised — if its size, magic or version is wrong, or (when not occluded) a field is not finite
or the quaternion norm is off by more than ``stream.quat_norm_tolerance``; within the tolerance
the quaternion is renormalised.

Delivery for the control loop: each payload is validated and every new pose queued for
:meth:`MocapReceiver.take_new` (the newest ``NEW_POSES_KEPT``); :meth:`MocapReceiver.latest`
returns the newest with its arrival time. A pose continues the stream only if its frame number
is newer than the newest seen, its capture time is later than the newest's, and its capture time
has not run ahead of the arrival clock by more than ``stream.max_capture_lead_s`` since the
newest (capture and arrival clocks tick at the same rate). A frame number not newer is dropped
as out of order; a later frame number with a capture time that does not fit is dropped as
inconsistent (a duplicated frame, a pose stamped in the future): so no single payload, however
numbered or stamped, can make the genuine stream look old. The stream re-anchors on poses that
do not continue it only when they are far enough behind to mean the publisher restarted
(``stream.restart_gap_frames``), or when no pose continued the stream for
``stream.stale_timeout_s``, and only once ``RESTART_CONFIRM_POSES`` (3) of them in a row form a
stream of their own (frame numbers and capture times rising, as a stream's do) with no pose of
the old stream in between: a garbage pose numbered 0, or any number of them interleaved with
the genuine stream, never re-anchors it. The poses are not authenticated: a publisher that
imitates the stream exactly is not told apart here (run Zenoh with TLS and access control where
the network is not trusted).

A lockstep companion waits for the frame the SITL announced: :meth:`MocapReceiver.seen_frame`
is true once a well-formed payload with that frame number has arrived, whatever its verdict, or
the stream has moved past it, so that no hostile payload can make it wait for a frame that
never comes.

:class:`MocapSubscriber` runs no Python on Zenoh's threads: Zenoh queues the samples in a
ring channel (``SUBSCRIBER_QUEUE`` poses; when full, the oldest is dropped: latest-wins, and
Zenoh's own threads never block) and the reading thread (the control loop, at every tick)
takes them on every read (:meth:`MocapSubscriber.latest`, ``newest_frame_number``,
``is_stale``). A Python callback would take the GIL on a Zenoh thread
at every pose; descheduled while holding it (its CPU busy with the SITL, or the hypervisor's
steal), it stalls the control thread on the other CPU. The arrival time is therefore the time
the reader took the pose: within one control period (2 ms) of its arrival.
"""

from __future__ import annotations

import json
import math
import struct
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import zenoh

from ..config.mocap import MocapParams, ZenohSessionParams

SCHEMA_VERSION = 1
MAGIC = b"MP"
_FMT = struct.Struct("<2sBBIQQ3d4d")
PAYLOAD_SIZE = _FMT.size  # 80
FLAG_OCCLUDED = 0x01
_NAN3 = (math.nan,) * 3
_NAN4 = (math.nan,) * 4
SUBSCRIBER_QUEUE = 64  # poses Zenoh holds for the reader: 0.5 s of a 120 Hz stream
NEW_POSES_KEPT = 64  # poses take_new() can return: the reader takes them every 2 ms
RESTART_CONFIRM_POSES = 3  # poses of a new stream in a row before the receiver re-anchors on it
ARRIVALS_KEPT = 256  # frame numbers of the newest well-formed payloads, for seen_frame()


def key_expr_for(subject: str) -> str:
    """``vicon/<subject>/pose``."""
    return f"vicon/{subject}/pose"


@dataclass(frozen=True)
class MocapPose:
    """One decoded pose. ``t_capture_s`` on the publisher's capture clock; ``q_wxyz`` is q_IB.
    For an occluded frame ``p_world_m`` and ``q_wxyz`` are NaN."""

    t_capture_s: float
    frame_number: int
    occluded: bool
    p_world_m: np.ndarray
    q_wxyz: np.ndarray


@dataclass(frozen=True)
class MocapReading:
    """A received pose with its arrival time on the subscriber's clock. Field names match the
    SITL's ``MocapSample`` so either can be handed to the estimator."""

    t_capture_s: float
    t_arrival_s: float
    frame_number: int
    occluded: bool
    p_world_m: np.ndarray
    q_wxyz: np.ndarray


class MalformedPayload(ValueError):
    """Raised only by :func:`decode_pose`; the receiver catches it, counts it and drops the payload."""

    def __init__(self, reason: str, detail: str):
        self.reason = reason
        super().__init__(f"{reason}: {detail}")


def encode_pose(
    t_capture_s: float,
    frame_number: int,
    p_world_m: np.ndarray | None,
    q_wxyz: np.ndarray | None,
    occluded: bool = False,
) -> bytes:
    """Encode one pose (schema version 1). Raises ``ValueError`` for inputs the schema cannot
    carry: negative or non-finite time, frame number outside uint64, non-finite position, a
    quaternion that is not unit to 1e-6. For an occluded frame ``p_world_m``/``q_wxyz`` may be None."""
    if not math.isfinite(t_capture_s) or t_capture_s < 0.0:
        raise ValueError(f"t_capture_s must be finite and >= 0, got {t_capture_s!r}")
    t_us = round(t_capture_s * 1e6)
    if t_us >= 1 << 64:
        raise ValueError(f"t_capture_s {t_capture_s!r} does not fit in uint64 microseconds")
    frame_number = int(frame_number)
    if not 0 <= frame_number < 1 << 64:
        raise ValueError(f"frame_number must fit in uint64, got {frame_number}")
    if occluded:
        p = (0.0, 0.0, 0.0)
        q = (0.0, 0.0, 0.0, 0.0)
    else:
        if p_world_m is None or q_wxyz is None:
            raise ValueError("a visible (not occluded) pose needs p_world_m and q_wxyz")
        p = tuple(float(v) for v in np.asarray(p_world_m, dtype=float).reshape(-1))
        q = tuple(float(v) for v in np.asarray(q_wxyz, dtype=float).reshape(-1))
        if len(p) != 3 or len(q) != 4:
            raise ValueError(f"p_world_m must have 3 and q_wxyz 4 elements, got {len(p)} and {len(q)}")
        if not all(math.isfinite(v) for v in p + q):
            raise ValueError("position and quaternion must be finite")
        n = math.sqrt(sum(v * v for v in q))
        if abs(n - 1.0) > 1e-6:
            raise ValueError(f"q_wxyz must be a unit quaternion (w, x, y, z), |q| = {n!r}")
    flags = FLAG_OCCLUDED if occluded else 0
    return _FMT.pack(MAGIC, SCHEMA_VERSION, flags, 0, frame_number, t_us, *p, *q)


def decode_pose(payload: bytes, quat_norm_tolerance: float = 1e-3) -> MocapPose:
    """Decode and validate one payload. Raises :class:`MalformedPayload` (with ``.reason`` one of
    ``size``, ``magic``, ``version``, ``non_finite``, ``quaternion``)."""
    if len(payload) != PAYLOAD_SIZE:
        raise MalformedPayload("size", f"{len(payload)} bytes, expected {PAYLOAD_SIZE}")
    magic, version, flags, _res, frame, t_us, px, py, pz, qw, qx, qy, qz = _FMT.unpack(payload)
    if magic != MAGIC:
        raise MalformedPayload("magic", f"{magic!r}, expected {MAGIC!r}")
    if version != SCHEMA_VERSION:
        raise MalformedPayload("version", f"schema version {version}, this receiver speaks {SCHEMA_VERSION}")
    occluded = bool(flags & FLAG_OCCLUDED)
    if occluded:
        return MocapPose(t_us * 1e-6, frame, True, np.array(_NAN3), np.array(_NAN4))
    vals = (px, py, pz, qw, qx, qy, qz)
    if not all(math.isfinite(v) for v in vals):
        raise MalformedPayload("non_finite", "position or quaternion is NaN/Inf")
    n = math.sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
    if abs(n - 1.0) > quat_norm_tolerance:
        raise MalformedPayload("quaternion", f"|q| = {n:.6g}, tolerance {quat_norm_tolerance:g}")
    return MocapPose(
        t_us * 1e-6, frame, False, np.array((px, py, pz)), np.array((qw / n, qx / n, qy / n, qz / n))
    )


def zenoh_config(session: ZenohSessionParams) -> zenoh.Config:
    """The explicit Zenoh configuration of one session (mode, endpoints, scouting, retry)."""
    cfg = zenoh.Config()
    cfg.insert_json5("mode", json.dumps(session.mode))
    cfg.insert_json5("connect/endpoints", json.dumps(list(session.connect_endpoints)))
    if session.mode != "client":
        cfg.insert_json5("listen/endpoints", json.dumps(list(session.listen_endpoints)))
    cfg.insert_json5("scouting/multicast/enabled", json.dumps(session.multicast_scouting))
    if not session.multicast_scouting:
        # Nothing to discover: do not wait the default 500 ms scouting delay at open.
        cfg.insert_json5("scouting/delay", "0")
    period = session.connect_retry_period_ms
    cfg.insert_json5(
        "connect/retry",
        json.dumps({"period_init_ms": period, "period_max_ms": period, "period_increase_factor": 1.0}),
    )
    return cfg


@dataclass
class MocapCounters:
    received: int = 0
    accepted: int = 0
    occluded: int = 0
    out_of_order: int = 0
    inconsistent: int = 0  # a later frame number whose capture time does not fit the stream
    restarts: int = 0
    restart_candidates: int = 0  # poses that did not continue the stream, held for a re-anchor
    malformed: dict[str, int] = field(default_factory=dict)

    @property
    def malformed_total(self) -> int:
        return sum(self.malformed.values())


class MocapReceiver:
    """Transport-free receiving side: validation, latest-wins storage, ordering, staleness.

    :meth:`handle_payload` takes one payload (thread-safe; never raises for any
    payload). :meth:`latest` and :meth:`is_stale` are for the control loop.
    """

    def __init__(self, params: MocapParams, clock: Callable[[], float] = time.monotonic):
        self._stream = params.stream
        self._clock = clock
        self._lock = threading.Lock()
        self._latest: MocapReading | None = None
        self._new: deque[MocapReading] = deque(maxlen=NEW_POSES_KEPT)
        self._newest_frame: int | None = None
        self._newest_capture_s = -math.inf
        self._newest_arrival_s = -math.inf  # of the newest frame (occluded ones included)
        self._last_valid_arrival_s: float | None = None
        # a candidate new stream (a restart not yet confirmed): its last pose's frame number,
        # capture and arrival time, and its length
        self._cand: tuple[int, float, float] | None = None
        self._cand_n = 0
        self._arrived: deque[int] = deque(maxlen=ARRIVALS_KEPT)
        self.counters = MocapCounters()

    def handle_payload(self, payload: bytes, t_arrival_s: float | None = None) -> bool:
        """Validate and store one payload; True if it became the latest pose."""
        try:
            t_arr = self._clock() if t_arrival_s is None else float(t_arrival_s)
            data = bytes(payload)
        except Exception:  # an unreadable payload object or a broken clock: count, never raise
            with self._lock:
                self.counters.received += 1
                self._count_malformed("unreadable")
            return False
        with self._lock:
            self.counters.received += 1
            try:
                pose = decode_pose(data, self._stream.quat_norm_tolerance)
            except MalformedPayload as exc:
                self._count_malformed(exc.reason)
                return False
            self._arrived.append(pose.frame_number)
            newest = self._newest_frame
            if newest is not None:
                behind = newest - pose.frame_number
                if behind < 0 and self._continues(
                    pose, (newest, self._newest_capture_s, self._newest_arrival_s), t_arr
                ):
                    self._cand, self._cand_n = None, 0  # continues the stream
                elif behind >= self._stream.restart_gap_frames or self._is_stale_locked(t_arr):
                    if not self._restart_confirmed(pose, t_arr):
                        return False
                    self.counters.restarts += 1
                elif behind >= 0:
                    self.counters.out_of_order += 1
                    return False
                else:
                    self.counters.inconsistent += 1
                    return False
            self._newest_frame = pose.frame_number
            self._newest_capture_s = pose.t_capture_s
            self._newest_arrival_s = t_arr
            if pose.occluded:
                self.counters.occluded += 1
                return False
            self._latest = r = MocapReading(
                pose.t_capture_s, t_arr, pose.frame_number, False, pose.p_world_m, pose.q_wxyz
            )
            self._new.append(r)
            self._last_valid_arrival_s = t_arr
            self.counters.accepted += 1
            return True

    def _continues(self, pose: MocapPose, last: tuple[int, float, float], t_arr: float) -> bool:
        """Whether ``pose`` (arrived at ``t_arr``) can follow the pose ``last`` = (frame number,
        capture time, arrival time) in one stream: a later frame number and a later capture
        time, ahead by no more than the arrival time since plus ``stream.max_capture_lead_s``."""
        frame, t_capture, t_arrival = last
        return (
            pose.frame_number > frame
            and pose.t_capture_s > t_capture
            and pose.t_capture_s - t_capture <= t_arr - t_arrival + self._stream.max_capture_lead_s
        )

    def _restart_confirmed(self, pose: MocapPose, t_arr: float) -> bool:
        """A pose that may begin a new stream: held (counted in ``restart_candidates``) until
        ``RESTART_CONFIRM_POSES`` of them in a row continue one another; True at the one that
        confirms the restart."""
        self.counters.restart_candidates += 1
        if self._cand is not None and self._continues(pose, self._cand, t_arr):
            self._cand_n += 1
        else:
            self._cand_n = 1
        self._cand = (pose.frame_number, pose.t_capture_s, t_arr)
        if self._cand_n < RESTART_CONFIRM_POSES:
            return False
        self._cand, self._cand_n = None, 0
        return True

    def _count_malformed(self, reason: str) -> None:
        self.counters.malformed[reason] = self.counters.malformed.get(reason, 0) + 1

    @property
    def newest_frame_number(self) -> int:
        """The newest frame number received, occluded frames included (-1 before the first);
        what a lockstep companion waits on."""
        with self._lock:
            return -1 if self._newest_frame is None else self._newest_frame

    def seen_frame(self, frame_number: int) -> bool:
        """Whether the frame ``frame_number`` has come: a well-formed payload with that number
        arrived (among the newest ``ARRIVALS_KEPT``, whatever its verdict), or the stream's
        newest frame is at or past it (a frame lost on the way). What a lockstep companion waits
        on: a hostile payload can end the wait early (by guessing the number) but never hold it."""
        with self._lock:
            if self._newest_frame is not None and self._newest_frame >= frame_number:
                return True
            return frame_number in self._arrived

    def latest(self) -> MocapReading | None:
        """The newest valid (visible) pose with its arrival time, or None before the first."""
        return self._latest

    def take_new(self) -> list[MocapReading]:
        """The visible poses accepted since the last call, oldest first (at most
        ``NEW_POSES_KEPT``: a reader that falls behind gets the newest)."""
        with self._lock:
            out = list(self._new)
            self._new.clear()
        return out

    def is_stale(self, now_s: float | None = None) -> bool:
        """True before the first valid pose and when the newest one arrived more than
        ``stream.stale_timeout_s`` before ``now_s`` (subscriber clock; default: now)."""
        now = self._clock() if now_s is None else now_s
        with self._lock:
            return self._is_stale_locked(now)

    def _is_stale_locked(self, now_s: float) -> bool:
        last = self._last_valid_arrival_s
        return last is None or now_s - last > self._stream.stale_timeout_s


class MocapSubscriber(MocapReceiver):
    """Subscribes to ``vicon/<subject>/pose`` with the ``[subscriber]`` session of ``params``;
    the poses queued by Zenoh are taken on every read (see the module doc).

    Use as a context manager or call :meth:`close`; closing is idempotent.
    """

    def __init__(self, params: MocapParams, clock: Callable[[], float] = time.monotonic):
        super().__init__(params, clock)
        self.key_expr = params.key_expr
        self._session = zenoh.open(zenoh_config(params.subscriber))
        try:
            self._sub = self._session.declare_subscriber(
                self.key_expr, zenoh.handlers.RingChannel(SUBSCRIBER_QUEUE)
            )
        except BaseException:
            self._session.close()
            raise

    def poll(self) -> int:
        """Take every queued sample (validated, counted, latest-wins); how many there were."""
        n = 0
        if self._session.is_closed():
            return n
        try_recv = self._sub.try_recv
        while (sample := try_recv()) is not None:
            n += 1
            try:
                payload = sample.payload.to_bytes()
            except Exception:
                payload = b""
            self.handle_payload(payload)
        return n

    @property
    def newest_frame_number(self) -> int:
        self.poll()
        return super().newest_frame_number

    def seen_frame(self, frame_number: int) -> bool:
        self.poll()
        return super().seen_frame(frame_number)

    def latest(self) -> MocapReading | None:
        self.poll()
        return super().latest()

    def take_new(self) -> list[MocapReading]:
        self.poll()
        return super().take_new()

    def is_stale(self, now_s: float | None = None) -> bool:
        self.poll()
        return super().is_stale(now_s)

    def close(self) -> None:
        if not self._session.is_closed():
            self._sub.undeclare()
            self._session.close()

    def __enter__(self) -> MocapSubscriber:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class MocapPublisher:
    """Publishes poses on ``vicon/<subject>/pose`` with the ``[publisher]`` session of ``params``.

    The same class serves the SITL and a Vicon bridge. Use as a context manager or call
    :meth:`close`; closing is idempotent.
    """

    def __init__(self, params: MocapParams):
        self.key_expr = params.key_expr
        self._session = zenoh.open(zenoh_config(params.publisher))
        try:
            self._pub = self._session.declare_publisher(
                self.key_expr, congestion_control=zenoh.CongestionControl.DROP, express=True
            )
        except BaseException:
            self._session.close()
            raise
        self.published = 0

    def publish(
        self,
        t_capture_s: float,
        frame_number: int,
        p_world_m: np.ndarray | None,
        q_wxyz: np.ndarray | None,
        occluded: bool = False,
    ) -> None:
        """Encode (see :func:`encode_pose`, which raises ``ValueError`` on bad input) and put."""
        self._pub.put(encode_pose(t_capture_s, frame_number, p_world_m, q_wxyz, occluded))
        self.published += 1

    def publish_sample(self, sample: object) -> None:
        """Publish any object with ``t_capture_s, frame_number, occluded, p_world_m, q_wxyz``
        (the SITL's ``MocapSample``, a :class:`MocapReading`, a :class:`MocapPose`)."""
        self.publish(
            sample.t_capture_s,  # type: ignore[attr-defined]
            sample.frame_number,  # type: ignore[attr-defined]
            sample.p_world_m,  # type: ignore[attr-defined]
            sample.q_wxyz,  # type: ignore[attr-defined]
            bool(sample.occluded),  # type: ignore[attr-defined]
        )

    def put_raw(self, payload: bytes) -> None:
        """Put bytes as they are, unchecked (a bridge forwarding encoded payloads; fault injection)."""
        self._pub.put(bytes(payload))

    def has_subscribers(self) -> bool:
        """Whether a subscriber matching the key is currently connected."""
        return bool(self._pub.matching_status.matching)  # the status object itself is always truthy

    def wait_for_subscriber(self, timeout_s: float) -> bool:
        """Wait up to ``timeout_s`` for a matching subscriber; True if one appeared."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if self.has_subscribers():
                return True
            time.sleep(0.005)
        return self.has_subscribers()

    def close(self) -> None:
        if not self._session.is_closed():
            self._pub.undeclare()
            self._session.close()

    def __enter__(self) -> MocapPublisher:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
