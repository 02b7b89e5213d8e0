"""The live view: a flight served over the Foxglove WebSocket protocol (``foxglove-sdk``, the
optional ``live`` extra) for the Foxglove app: a 3-D scene, frame transforms and plot channels.

    view = LiveView(vehicle, port=8765, reference=table)   # starts the publisher process
    view.offer(LiveSnapshot(...))     # an in-process flight, every tick
    view.offer_tick(t, out, rotor_speed_rad_s, latency_s, causes)   # the companion's tick
    view.close()

How it is kept off the control loop: the control thread writes the numbers its tick already
computed into one fixed record of float64s in shared memory (:class:`TickRecord`, under a
seqlock: a few stores, no lock, no pickling, no system call, never waits); a publisher process
of its own (``python -m dsam_companion.runtime.live_publisher``, a fresh interpreter: it shares
no interpreter lock with the loop) reads the newest record at fixed rates, converts and sends
it, and runs the WebSocket server. It runs SCHED_OTHER, niced, on the CPUs not given to the
control thread. It gets the static parts (geometry, reference path, surfaces) once, as its
first line of input, and answers the port it bound. It ends when the companion closes the
view or dies (its stdin's EOF), and the shared memory is unlinked either way. A slow viewer
loses messages in the server's per-client queue, never a tick.

Channels (every rate is in the channel's advertised metadata ``rate_hz``; a channel is sent only
once a snapshot exists, the newest one again if none came since):

| topic | encoding | rate | what |
| --- | --- | --- | --- |
| ``/tf`` | protobuf ``foxglove.FrameTransforms`` | 30 Hz | world -> base (the estimate in the companion, the truth in ``dsam-sim run``), base -> arm (the arm root, R_BA(eta)), arm -> ee |
| ``/dsam/scene`` | protobuf ``foxglove.SceneUpdate`` | 30 Hz | vehicle (body, tilted rotors), arm, end effector, the contact force arrow at the EE |
| ``/dsam/scene_static`` | protobuf ``foxglove.SceneUpdate`` | 1 Hz | the EE reference path, the contact surfaces |
| ``/dsam/ee_error`` | JSON | 50 Hz | EE position, its reference, the error vector and norm (m) |
| ``/dsam/force`` | JSON | 50 Hz | contact force (N, world; estimate or truth), reference normal force, contact indicator |
| ``/dsam/rotors`` | JSON | 50 Hz | rotor speed commands and measurements with the bounds (rad/s) |
| ``/dsam/joints`` | JSON | 50 Hz | joint angles and commands (rad) |
| ``/dsam/state`` | JSON | 50 Hz | the companion's state and the failsafe causes in force |
| ``/dsam/latency`` | JSON | 50 Hz | the tick latency and the deadline (ms) |

Frames: ``world`` is the project's world frame (Z up); ``base`` the body frame (FLU). Quaternions
are [w, x, y, z] everywhere in this project; Foxglove's are (x, y, z, w): converted here, at the
boundary (:func:`fox_quat`), and nowhere else. Non-finite numbers go out as JSON ``null``.
"""

from __future__ import annotations

import atexit
import json
import math
import os
import secrets
import select
import subprocess
import sys
from dataclasses import dataclass

import numpy as np

from ..model.so3 import quat_mul_np, quat_to_rot_np

LIVE_PORT = 8765
SCENE_RATE_HZ = 30.0
PLOT_RATE_HZ = 50.0
STATIC_RATE_HZ = 1.0
PUBLISHER_NICE = 10  # the publisher process's niceness (added), SCHED_OTHER under any control loop
PUBLISHER_START_S = 60.0  # the publisher's time to listen (a fresh interpreter importing foxglove)
PUBLISHER_STOP_S = 3.0  # its time to end once told
FORCE_ARROW_M_PER_N = 0.05  # the contact force arrow's length per newton
SURFACE_HALF_EXTENT_M = 0.5  # a surface known only from the reference: drawn this big
MISSING_HINT = "pip install 'dsam_companion[live]'"


def live_unavailable(host: str = "127.0.0.1", port: int = LIVE_PORT) -> str | None:
    """None when the live view can run on ``host:port``; else the one line saying why not
    (checked before anything starts: ``--live`` without ``foxglove-sdk``, or on an address that
    cannot be listened on, is refused, not half flown)."""
    try:
        import foxglove  # noqa: F401
    except ImportError:
        return f"--live needs the foxglove-sdk package, which is not installed: {MISSING_HINT}"
    import socket

    try:
        with socket.create_server((host, port)):
            pass
    except (OSError, OverflowError) as exc:
        return f"--live-host/--live-port: cannot listen on {host}:{port}: {exc.strerror or exc}"
    return None


@dataclass(slots=True)
class LiveSnapshot:
    """What the view shows of one tick: references to numbers the tick already computed (never
    copied, never changed after the offer). ``q`` is [p_b (m, world), q_IB [w, x, y, z], eta
    (rad)] (the estimate or the truth); ``f_world_n`` the contact force on the EE shown as the
    arrow (the external-force estimate, or the plant's normal + friction force); ``p_e_world_m``
    the true EE position when known (None: from ``q``, :func:`ee_position`)."""

    t_s: float
    state: str
    q: np.ndarray
    p_e_ref_world_m: np.ndarray
    f_world_n: np.ndarray
    f_n_ref_n: float
    contact_indicator_ref: float
    rotor_cmd_rad_s: np.ndarray | None
    rotor_speed_rad_s: np.ndarray | None
    joint_cmd_rad: np.ndarray | None
    latency_s: float = math.nan
    causes: tuple[str, ...] = ()
    p_e_world_m: np.ndarray | None = None


@dataclass(frozen=True)
class Surface:
    """A planar rectangle to draw: a point, the outward unit normal, an in-plane unit axis u and
    the half sizes along u and n x u (m, world)."""

    point_world_m: np.ndarray
    normal_world: np.ndarray
    u_world: np.ndarray
    half_extent_m: tuple[float, float]


def fox_quat(q_wxyz, messages):
    """Our quaternion [w, x, y, z] as Foxglove's Quaternion (x, y, z, w)."""
    w, x, y, z = (float(c) for c in q_wxyz)
    return messages.Quaternion(x=x, y=y, z=z, w=w)


def arm_quat(eta_rad) -> np.ndarray:
    """q_BA [w, x, y, z] of R_BA(eta) = R_y(eta1) R_x(eta2) (the kinematics' arm rotation)."""
    a, b = 0.5 * float(eta_rad[0]), 0.5 * float(eta_rad[1])
    return quat_mul_np([math.cos(a), 0.0, math.sin(a), 0.0], [math.cos(b), math.sin(b), 0.0, 0.0])


def surfaces_from_reference(table) -> list[Surface]:
    """The contact surface the reference expects (its p_c, e_n where the contact indicator is
    above 0.5), drawn ``SURFACE_HALF_EXTENT_M`` big: the companion knows no more of the world."""
    sel = np.flatnonzero(np.asarray(table.contact_indicator) > 0.5)
    if sel.size == 0:
        return []
    n = np.asarray(table.e_n_world[sel[0]], dtype=float)
    n = n / np.linalg.norm(n)
    u = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    u = u / np.linalg.norm(u)
    h = SURFACE_HALF_EXTENT_M
    return [Surface(np.asarray(table.p_c_world_m[sel[0]], dtype=float), n, u, (h, h))]


def _num(x) -> float | None:
    x = float(x)
    return x if math.isfinite(x) else None


def _vec(a) -> list | None:
    return None if a is None else [_num(v) for v in np.asarray(a, dtype=float).ravel()]


def _xyz(a) -> dict:
    x, y, z = (_num(v) for v in np.asarray(a, dtype=float)[:3])
    return {"x": x, "y": y, "z": z}


def _json_schema(title: str, props: dict) -> dict:
    return {"title": title, "type": "object", "properties": {"t_s": {"type": "number"}, **props}}


_NUM = {"type": ["number", "null"]}
_ARR = {"type": ["array", "null"], "items": _NUM}
_XYZ = {"type": "object", "properties": {"x": _NUM, "y": _NUM, "z": _NUM}}
PLOT_SCHEMAS = {
    "/dsam/ee_error": _json_schema(
        "dsam.EeError",
        {"ee_pos_error_m": _NUM, "ee_error_world_m": _XYZ, "p_e_world_m": _XYZ, "p_e_ref_world_m": _XYZ},
    ),
    "/dsam/force": _json_schema(
        "dsam.Force",
        {"f_world_n": _XYZ, "f_norm_n": _NUM, "f_n_ref_n": _NUM, "contact_indicator_ref": _NUM},
    ),
    "/dsam/rotors": _json_schema(
        "dsam.Rotors",
        {"cmd_rad_s": _ARR, "measured_rad_s": _ARR, "speed_min_rad_s": _NUM, "speed_max_rad_s": _NUM},
    ),
    "/dsam/joints": _json_schema("dsam.Joints", {"eta_rad": _ARR, "joint_cmd_rad": _ARR}),
    "/dsam/state": _json_schema(
        "dsam.State",
        {"state": {"type": "string"}, "failsafe_causes": {"type": "array", "items": {"type": "string"}}},
    ),
    "/dsam/latency": _json_schema("dsam.Latency", {"tick_latency_ms": _NUM, "deadline_ms": _NUM}),
}


class Seqlock:
    """One record of float64s in shared memory under a sequence counter (a seqlock): one writer
    that never waits, readers that retry a torn read. The counter (uint64, the first 8 bytes) is
    odd while the writer is inside a record, and counts two per record; a reader copies the
    record between two reads of an equal even counter, else tries again. Newest wins: a reader
    sees the latest complete record, never a mix of two. (Ordering: this relies on the writer's
    stores and the reader's loads staying in program order, which x86-64 (TSO) guarantees; on
    aarch64 (the Pi) numpy issues no memory barriers, so a torn record there is not excluded.)"""

    HEADER_BYTES = 8

    def __init__(self, buf, n: int):
        self._seq = np.ndarray((1,), dtype=np.uint64, buffer=buf, offset=0)
        self.data = np.ndarray((n,), dtype=np.float64, buffer=buf, offset=self.HEADER_BYTES)

    @classmethod
    def nbytes(cls, n: int) -> int:
        return cls.HEADER_BYTES + 8 * n

    def begin(self) -> None:
        """Enter a record (the counter odd): then write into :attr:`data`, then :meth:`end`."""
        self._seq[0] += 1

    def end(self) -> None:
        self._seq[0] += 1

    def write(self, values) -> None:
        self.begin()
        self.data[:] = values
        self.end()

    def read(self, out: np.ndarray, after: int = 0, tries: int = 1000) -> int | None:
        """Copy the newest complete record into ``out``; its sequence number, or None when there
        is none newer than ``after`` (or the writer kept it busy for ``tries`` attempts)."""
        for _ in range(tries):
            s1 = int(self._seq[0])
            if s1 == after:
                return None
            if s1 & 1:
                continue
            out[:] = self.data
            if int(self._seq[0]) == s1:
                return s1
        return None


def record_fields(n_rotors: int) -> dict[str, slice]:
    """The tick record's layout (float64s): name -> slice. Vectors as the snapshot's fields
    (q = [p_b, q_IB [w, x, y, z], eta]); ``state`` an index into the state names, ``causes`` a
    bit mask over the sorted cause names, ``present`` a bit mask of the optional fields."""
    sizes = [
        ("t_s", 1), ("state", 1), ("causes", 1), ("present", 1), ("q", 9), ("p_e_ref_world_m", 3),
        ("f_world_n", 3), ("f_n_ref_n", 1), ("contact_indicator_ref", 1), ("rotor_cmd_rad_s", n_rotors),
        ("rotor_speed_rad_s", n_rotors), ("joint_cmd_rad", 2), ("latency_s", 1), ("p_e_world_m", 3),
    ]  # fmt: skip
    out, i = {}, 0
    for name, k in sizes:
        out[name], i = slice(i, i + k), i + k
    return out


OPTIONAL = ("rotor_cmd_rad_s", "rotor_speed_rad_s", "joint_cmd_rad", "p_e_world_m")


def state_names() -> list[str]:
    from .statemachine import State

    return [s.value for s in State] + ["SIM"]


def cause_names() -> list[str]:
    from .statemachine import CAUSES

    return sorted(CAUSES)


class TickRecord:
    """The live view's tick record in a ``multiprocessing.shared_memory`` block (a
    :class:`Seqlock` of :func:`record_fields`): the companion writes it every tick, the
    publisher process reads it."""

    def __init__(self, shm, n_rotors: int, states: list[str], causes: list[str], owner: bool):
        self.shm, self.owner = shm, owner
        self.fields = record_fields(n_rotors)
        self.n = max(s.stop for s in self.fields.values())
        self.lock = Seqlock(shm.buf, self.n)
        self.states, self.causes = states, causes
        self._state_code = {s: float(i) for i, s in enumerate(states)}
        self._cause_bit = {c: 1 << i for i, c in enumerate(causes)}
        self._f = [(self.fields[k], k) for k in self.fields]
        self._buf = np.empty(self.n)

    @classmethod
    def create(cls, n_rotors: int) -> TickRecord:
        from multiprocessing import shared_memory

        n = max(s.stop for s in record_fields(n_rotors).values())
        name = f"dsam_live_{os.getpid()}_{secrets.token_hex(4)}"
        shm = shared_memory.SharedMemory(name=name, create=True, size=Seqlock.nbytes(n))
        _untrack(shm)
        shm.buf[:] = bytes(len(shm.buf))
        return cls(shm, n_rotors, state_names(), cause_names(), owner=True)

    @classmethod
    def attach(cls, name: str, n_rotors: int, states: list[str], causes: list[str]) -> TickRecord:
        from multiprocessing import shared_memory

        shm = shared_memory.SharedMemory(name=name)
        _untrack(shm)
        return cls(shm, n_rotors, states, causes, owner=False)

    def write(self, t_s, state, q, p_e_ref, f, f_n_ref, ci_ref, rotor_cmd, rotor_speed, joint_cmd,
              latency_s, causes, p_e=None) -> None:  # fmt: skip
        """One tick into the record (the control thread: a few slice stores, never blocks)."""
        d, F = self.lock.data, self.fields
        present = 0
        self.lock.begin()
        d[0] = t_s
        d[1] = self._state_code.get(state, -1.0)
        mask = 0
        for c in causes:
            mask |= self._cause_bit.get(c, 0)
        d[2] = mask
        d[F["q"]] = q
        d[F["p_e_ref_world_m"]] = p_e_ref
        d[F["f_world_n"]] = f
        d[F["f_n_ref_n"].start] = f_n_ref
        d[F["contact_indicator_ref"].start] = ci_ref
        for bit, (key, v) in enumerate(
            (("rotor_cmd_rad_s", rotor_cmd), ("rotor_speed_rad_s", rotor_speed), ("joint_cmd_rad", joint_cmd),
             ("p_e_world_m", p_e))
        ):  # fmt: skip
            if v is not None:
                d[F[key]] = v
                present |= 1 << bit
        d[3] = present
        d[F["latency_s"].start] = latency_s
        self.lock.end()

    def read_snapshot(self, after: int = 0) -> tuple[int, LiveSnapshot] | None:
        """The newest record as (its sequence number, a :class:`LiveSnapshot` of copies), None
        when there is none newer than ``after``."""
        seq = self.lock.read(self._buf, after)
        if seq is None or seq == 0:
            return None
        b, F = self._buf, self.fields
        present = int(b[3])
        opt = {k: (b[F[k]].copy() if present >> i & 1 else None) for i, k in enumerate(OPTIONAL)}
        code, mask = int(b[1]), int(b[2])
        snap = LiveSnapshot(
            t_s=float(b[0]),
            state=self.states[code] if 0 <= code < len(self.states) else "?",
            q=b[F["q"]].copy(),
            p_e_ref_world_m=b[F["p_e_ref_world_m"]].copy(),
            f_world_n=b[F["f_world_n"]].copy(),
            f_n_ref_n=float(b[F["f_n_ref_n"].start]),
            contact_indicator_ref=float(b[F["contact_indicator_ref"].start]),
            rotor_cmd_rad_s=opt["rotor_cmd_rad_s"],
            rotor_speed_rad_s=opt["rotor_speed_rad_s"],
            joint_cmd_rad=opt["joint_cmd_rad"],
            latency_s=float(b[F["latency_s"].start]),
            causes=tuple(c for i, c in enumerate(self.causes) if mask >> i & 1),
            p_e_world_m=opt["p_e_world_m"],
        )
        return seq, snap

    def close(self, unlink: bool) -> None:
        """Detach; ``unlink``: remove the segment too (a second unlink is harmless)."""
        self.lock = None
        try:
            self.shm.close()
        except BufferError:  # a view still alive: the mapping goes with the process
            pass
        if unlink:
            _unlink(self.shm)


def _unlink(shm) -> None:
    """Remove the segment (not ``shm.unlink()``: that would tell the resource tracker, which
    no longer knows it, see :func:`_untrack`); already gone is fine."""
    import _posixshmem

    try:
        _posixshmem.shm_unlink(shm._name)
    except FileNotFoundError:
        pass


def _untrack(shm) -> None:
    """Not the multiprocessing resource tracker's: the view unlinks its segment itself (the
    companion on close, the publisher when the companion is gone), and an attaching process
    must not unlink it at its own exit."""
    from multiprocessing import resource_tracker

    try:
        resource_tracker.unregister(shm._name, "shared_memory")
    except Exception:  # noqa: BLE001 - not tracked: nothing to undo
        pass


class LiveView:
    """The live view: its tick record in shared memory and its publisher process (see the
    module doc). ``vehicle``: the vehicle's parameters (geometry, rotor bounds), ``reference``
    a ReferenceTable (the EE reference path; its contact surface unless ``surfaces`` are given),
    ``deadline_s`` the tick deadline shown beside the latency, ``cpus`` the CPUs the publisher
    may use (None: as inherited), ``rt_priority`` the control loop's SCHED_FIFO priority (the
    publisher runs SCHED_OTHER, niced ``PUBLISHER_NICE``, whatever it is). Starting returns
    once the publisher listens (``.port``, the bound port); a publisher that cannot start is a
    RuntimeError with its one line, and nothing is left behind. ``publisher``: a
    :class:`PublisherProcess` started ahead on ``host:port`` (None: started now)."""

    def __init__(
        self,
        vehicle,
        *,
        port: int = LIVE_PORT,
        host: str = "127.0.0.1",
        reference=None,
        surfaces: list[Surface] | None = None,
        deadline_s: float = math.nan,
        cpus: set[int] | None = None,
        rt_priority: int = 0,
        name: str = "dsam_companion",
        publisher: PublisherProcess | None = None,
    ):
        self.rt_priority = rt_priority
        if surfaces is None:
            surfaces = [] if reference is None else surfaces_from_reference(reference)
        path = [] if reference is None else np.asarray(reference.p_e_ref_world_m, dtype=float)[::10]
        self._proc = None
        self._record = None
        try:
            publisher = publisher or PublisherProcess(host, port, name, cpus)
            self._proc = publisher.proc
            self._record = TickRecord.create(len(vehicle.rotors.tilt_rad))
            cfg = self._config(vehicle, path, surfaces, deadline_s)
            self._proc.stdin.write((json.dumps(cfg) + "\n").encode())
            self._proc.stdin.flush()
        except BaseException:
            if publisher is not None:
                publisher.kill()
            self.close()
            raise
        self.port = publisher.port
        self.schedule_problems: list[str] = publisher.problems
        atexit.register(self.close)

    def _config(self, vehicle, path, surfaces, deadline_s) -> dict:
        """The publisher's second line of input: everything static, sent once."""
        r, arm, rec = vehicle.rotors, vehicle.arm, self._record
        return {
            "shm": rec.shm.name, "n_rotors": len(r.tilt_rad), "states": rec.states, "causes": rec.causes,
            "deadline_s": float(deadline_s) if math.isfinite(deadline_s) else None,
            "vehicle": {
                "rotor_position_body_m": np.asarray(r.position_body_m, dtype=float).tolist(),
                "rotor_tilt_rad": np.asarray(r.tilt_rad, dtype=float).tolist(),
                "speed_min_rad_s": float(r.speed_min_rad_s), "speed_max_rad_s": float(r.speed_max_rad_s),
                "p_br_body_m": np.asarray(arm.p_br_body_m, dtype=float).tolist(),
                "p_re_arm_m": np.asarray(arm.p_re_arm_m, dtype=float).tolist(),
            },
            "path": np.asarray(path, dtype=float).reshape(-1, 3).tolist(),
            "surfaces": [
                {"point_world_m": np.asarray(s.point_world_m, dtype=float).tolist(),
                 "normal_world": np.asarray(s.normal_world, dtype=float).tolist(),
                 "u_world": np.asarray(s.u_world, dtype=float).tolist(),
                 "half_extent_m": [float(h) for h in s.half_extent_m]}
                for s in surfaces
            ],
        }  # fmt: skip

    @property
    def shm_name(self) -> str:
        return self._record.shm.name

    @property
    def publisher_pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    # -- the control thread's side ------------------------------------------------------------
    def offer(self, s: LiveSnapshot) -> None:
        """The newest tick's snapshot (an in-process flight): written into the record."""
        rec = self._record
        if rec.lock is not None:
            rec.write(s.t_s, s.state, s.q, s.p_e_ref_world_m, s.f_world_n, s.f_n_ref_n,
                      s.contact_indicator_ref, s.rotor_cmd_rad_s, s.rotor_speed_rad_s, s.joint_cmd_rad,
                      s.latency_s, s.causes, s.p_e_world_m)  # fmt: skip

    def offer_tick(self, t_s: float, out, rotor_speed_rad_s, latency_s: float, causes=()) -> None:
        """The companion's tick output ``out`` (a :class:`~.frames.TickOutput`) with the frame's
        measured rotor speeds: its numbers written into the record (the control thread: a few
        stores into shared memory, no lock, no pickling, nothing sent)."""
        rec = self._record
        if rec.lock is not None:
            rec.write(t_s, out.state.value, out.q_est, out.p_e_ref_world_m, out.f_ext_world_n,
                      out.f_n_ref_n, out.contact_indicator_ref, out.rotor_speed_cmd_rad_s,
                      rotor_speed_rad_s, out.joint_cmd_rad, latency_s, causes)  # fmt: skip

    # -- end ----------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the publisher (its stdin closed: it ends itself) and unlink the record
        (idempotent)."""
        proc, self._proc = self._proc, None
        if proc is not None:
            try:
                proc.stdin.close()
            except OSError:
                pass
            try:
                proc.wait(PUBLISHER_STOP_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
            proc.stdout.close()
        if self._record is not None and self._record.lock is not None:
            self._record.close(unlink=True)


class PublisherProcess:
    """``python -m dsam_companion.runtime.live_publisher`` started and listening on
    ``host:port`` (``.port``: the bound port; ``.problems``: what of its scheduling could not be
    applied). A fresh interpreter, in a session of its own (a signal to the companion's process
    group leaves it to clean up), SCHED_OTHER, niced ``PUBLISHER_NICE``, on ``cpus``. Started
    before the companion opens its links, so that no backlog of frames piles up while an
    interpreter starts; :class:`LiveView` (``publisher=``) then only sends it the rest. A
    publisher that cannot listen is a RuntimeError with its one line; ``kill`` drops it."""

    def __init__(self, host: str, port: int, name: str, cpus: set[int] | None = None):
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "dsam_companion.runtime.live_publisher"],
            stdin=subprocess.PIPE, stdout=subprocess.PIPE, start_new_session=True, close_fds=True,
            env={**os.environ, "OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1"},  # no thread before its nice
        )  # fmt: skip
        first = {"host": host, "port": int(port), "name": name, "cpus": sorted(cpus) if cpus else None,
                 "nice": PUBLISHER_NICE, "parent_pid": os.getpid()}  # fmt: skip
        try:
            self.proc.stdin.write((json.dumps(first) + "\n").encode())
            self.proc.stdin.flush()
            ready, _, _ = select.select([self.proc.stdout], [], [], PUBLISHER_START_S)
            line = self.proc.stdout.readline() if ready else b""
            hello = (
                json.loads(line) if line.strip() else {"error": f"no answer within {PUBLISHER_START_S:g} s"}
            )
            if "error" in hello:
                raise RuntimeError(f"--live: the publisher did not start: {hello['error']}")
        except BaseException:
            self.kill()
            raise
        self.port, self.problems = int(hello["port"]), list(hello.get("problems", []))

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()


def ee_position(q, vehicle) -> np.ndarray:
    """p_e (m, world) of q = [p_b, q_IB [w, x, y, z], eta] along the frames the view draws:
    p_b + R_IB (p_br + R_BA(eta) p_re) (the kinematics' formula in numpy: the publisher thread
    never calls the control thread's CasADi functions)."""
    q = np.asarray(q, dtype=float)
    arm = vehicle.arm
    r_be = np.asarray(arm.p_br_body_m) + quat_to_rot_np(arm_quat(q[7:9])) @ np.asarray(arm.p_re_arm_m)
    return q[0:3] + quat_to_rot_np(q[3:7]) @ r_be


def _x_quat(angle_rad: float) -> np.ndarray:
    """[w, x, y, z] of a rotation by ``angle_rad`` about x."""
    h = 0.5 * float(angle_rad)
    return np.array([math.cos(h), math.sin(h), 0.0, 0.0])


def _x_to(d) -> np.ndarray:
    """[w, x, y, z] of the shortest rotation taking +x to the direction ``d`` (an arrow's pose)."""
    d = np.asarray(d, dtype=float) / np.linalg.norm(d)
    c = float(d[0])
    axis = np.cross([1.0, 0.0, 0.0], d)
    s = float(np.linalg.norm(axis))
    if s < 1e-9:
        return np.array([1.0, 0.0, 0.0, 0.0]) if c > 0 else np.array([0.0, 0.0, 0.0, 1.0])
    half = 0.5 * math.atan2(s, c)
    return np.r_[math.cos(half), math.sin(half) * axis / s]
