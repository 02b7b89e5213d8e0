"""Pose sources of the mocap bridge (:mod:`dsam_companion.io.mocap_bridge`).

A source delivers one :class:`SourceFrame` per call of :meth:`PoseSource.next_frame` (blocking
until the next frame): the rigid bodies visible in it, in the *arena's* frame and with the rigid
bodies' *own* local axes, as the mocap software defines them. The bridge converts to the
project's frames (see :class:`~dsam_companion.config.mocap.MocapBridgeFrameParams`).

Quaternions are [w, x, y, z] (Hamilton) here as everywhere in the project.

:class:`MotionCaptureSource` reads a real system through the ``motioncapture`` package
(``pip install 'dsam_companion[mocap]'``). What that package gives, and what it does not:

- ``RigidBody.rotation`` is an Eigen quaternion exposed with *named* fields ``w, x, y, z``; we
  read them by name, so no order is assumed. (Its VICON backend reorders the DataStream SDK's
  x, y, z, w itself.)
- The ``mock`` backend's ``rigid_bodies`` option is ``name(x,y,z,qw,qx,qy,qz);...``: the
  quaternion is written **w first**. ``cf1(0,0,0.5,0,0,0,1)`` is therefore w = 0, z = 1, a 180 deg
  yaw, not the identity (which is ``cf1(0,0,0.5,1,0,0,0)``); the mock is not odd, the string is
  w-first. The mock delivers a frame after sleeping ``int(1000 / frequency)`` ms (so 100 Hz gives
  ~10.1 ms periods, 300 Hz gives 3 ms) and never reports a body as lost.
- Positions are metres (the backends convert, e.g. VICON's mm), float32.
- A lost (occluded, untracked) body is simply *absent* from ``rigidBodies`` (VICON: occluded
  segments are skipped; OptiTrack: not tracking-valid; Qualisys: NaN). The bridge publishes every
  mapped subject in every frame, as occluded when absent.
- The Python binding has no frame number and no capture time stamp (the C++ library's
  ``timeStamp()``/``latency()`` are not bound). The capture time is estimated as the time the
  frame was delivered (``time.monotonic``, the clock the companion's subscriber stamps arrivals
  with on the same host) minus ``capture_latency_s`` from the bridge file (the system's exposure
  to delivery latency: its vendor figure, or measured once, e.g. with an LED in view).
  Frames the system skipped are inferred from delivery intervals over 1.5 nominal periods.

:class:`ArenaStreamSource` receives the SITL's mocap as a motion-capture system streams it
(``dsam-sitl --mocap-arena BRIDGE_FILE``): raw poses in the arena frame with the rigid bodies'
own axes, one UDP datagram per frame (:func:`encode_arena_frame`), for a loopback that flies
through the bridge's whole path (arena axes, subject mapping, capture-time estimate).

:class:`SyntheticSource` produces poses for named bodies on a fixed-rate grid (tests,
benchmarks, a loopback without hardware), each a known function of the frame number
(:func:`synthetic_body_pose`), optionally with bodies lost on a schedule.
"""

from __future__ import annotations

import math
import select
import socket
import struct
import time
from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class BodyPose:
    """One visible rigid body: position in the arena frame, m; attitude q_AB' (the body's own
    mocap axes -> arena), [w, x, y, z]."""

    p_arena_m: np.ndarray
    q_arena_wxyz: np.ndarray


@dataclass(frozen=True)
class SourceFrame:
    """One mocap frame. Times on the bridge's clock (``time.monotonic`` unless injected), s."""

    t_delivered_s: float  # when the source handed the frame to the bridge
    t_capture_s: float  # estimated capture (exposure) time
    frame_number: int | None  # the source's own frame number, if it has one
    skipped: int  # frames the source skipped just before this one (reported or inferred)
    bodies: Mapping[str, BodyPose]  # the visible bodies; a body absent here is lost


class PoseSource(Protocol):
    rate_hz: float

    def next_frame(self) -> SourceFrame | None:
        """Block until the next frame and return it (None: none within the source's poll
        interval; the bridge looks at its stop flag and asks again)."""
        ...

    def close(self) -> None: ...


class MocapDependencyError(RuntimeError):
    """The ``motioncapture`` package is not installed."""


def motioncapture_options(options: Mapping[str, object]) -> dict[str, str]:
    """The bridge file's ``[source].options`` as motioncapture's ``Dict[str, str]`` (booleans as
    ``true``/``false``, what its ``getBool`` reads)."""
    out = {}
    for k, v in options.items():
        out[k] = ("true" if v else "false") if isinstance(v, bool) else str(v)
    return out


class MotionCaptureSource:
    """A ``motioncapture`` backend. Connecting may block until the system answers (VICON)."""

    def __init__(
        self,
        backend: str,
        options: Mapping[str, object],
        rate_hz: float,
        capture_latency_s: float,
        bodies: Iterable[str] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ):
        try:
            import motioncapture
        except ImportError as exc:  # pragma: no cover - the test extra installs it
            raise MocapDependencyError(
                "the motioncapture package is missing: pip install 'dsam_companion[mocap]'"
            ) from exc
        self.backend = backend
        self.rate_hz = float(rate_hz)
        self.capture_latency_s = float(capture_latency_s)
        self._bodies = None if bodies is None else frozenset(bodies)
        self._clock = clock
        self._mc = motioncapture.connect(backend, motioncapture_options(options))
        self._last_delivered_s: float | None = None

    def next_frame(self) -> SourceFrame:
        self._mc.waitForNextFrame()  # releases the GIL while it waits
        t = self._clock()
        bodies = {}
        for name, rb in self._mc.rigidBodies.items():
            if self._bodies is not None and name not in self._bodies:
                continue
            r = rb.rotation  # Eigen quaternion, named fields: no order to assume
            bodies[name] = BodyPose(
                np.asarray(rb.position, dtype=float).reshape(3), np.array((r.w, r.x, r.y, r.z), dtype=float)
            )
        skipped = 0
        if self._last_delivered_s is not None:
            periods = (t - self._last_delivered_s) * self.rate_hz
            if periods > 1.5:
                skipped = round(periods) - 1
        self._last_delivered_s = t
        return SourceFrame(t, t - self.capture_latency_s, None, skipped, bodies)

    def close(self) -> None:
        self._mc = None


def synthetic_body_pose(index: int, frame_number: int, rate_hz: float) -> BodyPose:
    """The synthetic source's pose of body ``index`` at ``frame_number``: a 1 m circle at
    1 + 0.1 * index m height, 0.5 rad/s, the body yawed along it (arena frame, z up)."""
    t = frame_number / rate_hz
    a = 0.5 * t + 0.3 * index
    p = np.array((math.cos(a), math.sin(a), 1.0 + 0.1 * index))
    yaw = a + 0.5 * math.pi
    q = np.array((math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)))
    return BodyPose(p, q)


class SyntheticSource:
    """Poses for ``bodies`` at ``rate_hz`` on a fixed grid from the first call (frames 0, 1, 2,
    ...). A late call is answered at once (frames are never skipped, the grid is kept). The
    capture time is the delivery time (no capture latency by construction), so on the wire the
    capture time stamps the moment the bridge got the frame. ``lost(name, frame_number)``:
    True leaves that body out of that frame."""

    def __init__(
        self,
        rate_hz: float,
        bodies: Iterable[str],
        lost: Callable[[str, int], bool] | None = None,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ):
        if not rate_hz > 0.0:
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        self.rate_hz = float(rate_hz)
        self._names = list(bodies)
        self._lost = lost
        self._clock = clock
        self._sleep = sleep
        self._t0: float | None = None
        self._n = 0

    def next_frame(self) -> SourceFrame:
        n = self._n
        if self._t0 is None:
            self._t0 = self._clock()
        due = self._t0 + n / self.rate_hz
        while (wait := due - self._clock()) > 0.0:
            self._sleep(wait)
        t = self._clock()
        bodies = {
            name: synthetic_body_pose(i, n, self.rate_hz)
            for i, name in enumerate(self._names)
            if self._lost is None or not self._lost(name, n)
        }
        self._n = n + 1
        return SourceFrame(t, t, n, 0, bodies)

    def close(self) -> None:
        pass


# --------------------------------------------------------------------------------------------
# The SITL's arena stream
# --------------------------------------------------------------------------------------------
ARENA_MAGIC = b"DAR1"
_ARENA_HEAD = struct.Struct("<4sQQB")  # magic, frame number, capture time (us, sender's clock), bodies
_ARENA_BODY = struct.Struct("<3f4f")  # p_arena_m (3), q_arena_wxyz (4), after the name
ARENA_MAX_DATAGRAM = 1400


def encode_arena_frame(frame_number: int, t_capture_us: int, bodies: Mapping[str, BodyPose]) -> bytes:
    """One arena-stream datagram (little endian): ``"DAR1"``, frame number u64, capture time u64
    (microseconds on the sender's clock: informational, the bridge estimates capture times on its
    own clock as for any system), body count u8, then per visible body its name (u8 length, UTF-8)
    and p_arena_m f32[3], q_arena_wxyz f32[4] (the body's own axes -> arena). A lost body is left
    out, as motion-capture systems do."""
    parts = [_ARENA_HEAD.pack(ARENA_MAGIC, frame_number, t_capture_us, len(bodies))]
    for name, pose in bodies.items():
        raw = name.encode("utf-8")
        if not 0 < len(raw) < 256:
            raise ValueError(f"body name {name!r} must be 1..255 bytes of UTF-8")
        parts.append(bytes((len(raw),)) + raw + _ARENA_BODY.pack(*pose.p_arena_m, *pose.q_arena_wxyz))
    data = b"".join(parts)
    if len(data) > ARENA_MAX_DATAGRAM:
        raise ValueError(f"{len(bodies)} bodies do not fit one {ARENA_MAX_DATAGRAM}-byte datagram")
    return data


def decode_arena_frame(data: bytes) -> tuple[int, int, dict[str, BodyPose]] | None:
    """(frame number, capture time us, bodies) of a datagram, or None if it is not one."""
    try:
        magic, n, t_us, count = _ARENA_HEAD.unpack_from(data, 0)
        if magic != ARENA_MAGIC:
            return None
        o = _ARENA_HEAD.size
        bodies = {}
        for _ in range(count):
            k = data[o]
            name = data[o + 1 : o + 1 + k].decode("utf-8")
            o += 1 + k
            v = _ARENA_BODY.unpack_from(data, o)
            o += _ARENA_BODY.size
            bodies[name] = BodyPose(np.array(v[0:3], dtype=float), np.array(v[3:7], dtype=float))
    except (struct.error, IndexError, UnicodeDecodeError):
        return None
    return (n, t_us, bodies) if o == len(data) else None


class ArenaStreamSource:
    """The SITL's arena stream on UDP ``host:port`` (see :func:`encode_arena_frame`).

    Capture time: delivery (``clock``) minus ``capture_latency_s``, as for a ``motioncapture``
    backend; frames the stream skipped are counted from its frame numbers; undecodable
    datagrams are counted in ``malformed`` and dropped. Without a datagram for ``poll_s``,
    :meth:`next_frame` returns None."""

    def __init__(
        self,
        port: int,
        rate_hz: float,
        capture_latency_s: float,
        bodies: Iterable[str] | None = None,
        host: str = "127.0.0.1",
        clock: Callable[[], float] = time.monotonic,
        poll_s: float = 0.5,
    ):
        self.rate_hz = float(rate_hz)
        self.capture_latency_s = float(capture_latency_s)
        self._bodies = None if bodies is None else frozenset(bodies)
        self._clock = clock
        self._poll_s = float(poll_s)
        self._sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            self._sock.bind((host, int(port)))
        except OSError:
            self._sock.close()
            raise
        self._sock.setblocking(False)
        self._last_number: int | None = None
        self.malformed = 0

    def next_frame(self) -> SourceFrame | None:
        deadline = self._clock() + self._poll_s
        while True:
            wait = deadline - self._clock()
            if wait <= 0.0 or not select.select([self._sock], [], [], wait)[0]:
                return None
            try:
                data = self._sock.recv(ARENA_MAX_DATAGRAM + 1)
            except BlockingIOError:
                continue
            t = self._clock()
            got = decode_arena_frame(data)
            if got is None:
                self.malformed += 1
                continue
            n, _t_us, bodies = got
            if self._bodies is not None:
                bodies = {k: v for k, v in bodies.items() if k in self._bodies}
            skipped = 0
            if self._last_number is not None and n > self._last_number + 1:
                skipped = n - self._last_number - 1
            self._last_number = n
            return SourceFrame(t, t - self.capture_latency_s, n, skipped, bodies)

    def close(self) -> None:
        self._sock.close()
