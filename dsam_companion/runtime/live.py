"""The live view: a flight served over the Foxglove WebSocket protocol (``foxglove-sdk``, the
optional ``live`` extra) for the Foxglove app: a 3-D scene, frame transforms and plot channels.

    view = LiveView(vehicle, port=8765, reference=table)   # starts the server and publisher
    view.offer(LiveSnapshot(...))     # an in-process flight, every tick: one store, newest wins
    view.offer_tick(t, out, rotor_speed_rad_s, latency_s, causes)   # the companion's tick
    view.close()

How it is kept off the control loop: the control thread only stores a reference to
numbers the tick already computed (a :class:`LiveSnapshot`, or one tuple of the companion's
tick output: one attribute store, no lock, no copy, nothing sent); a publisher thread of its
own (off the control thread's CPU when that is pinned; SCHED_FIFO 1 under a real-time loop,
see :meth:`LiveView._schedule`) wakes at fixed rates, takes the newest snapshot and converts
and sends it (the WebSocket server itself runs in the SDK's native threads). A slow
viewer loses messages in the server's per-client queue, never a tick. What it still costs:
the publisher shares the interpreter lock with the loop (docs/live-view.md has the measured
tick latency with and without it).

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

import json
import math
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..model.so3 import quat_mul_np, quat_to_rot_np, rot_to_quat_np

LIVE_PORT = 8765
SCENE_RATE_HZ = 30.0
PLOT_RATE_HZ = 50.0
STATIC_RATE_HZ = 1.0
PUBLISHER_RT_PRIORITY = 1  # SCHED_FIFO of the publisher thread under a real-time control loop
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


class LiveView:
    """The live view's server and publisher thread (see the module doc). ``vehicle``: the
    vehicle's parameters (geometry, rotor bounds), ``reference`` a ReferenceTable (the EE reference path;
    its contact surface unless ``surfaces`` are given), ``deadline_s`` the tick deadline shown
    beside the latency, ``cpus`` the CPUs the publisher may use (None: any), ``rt_priority`` the
    control loop's SCHED_FIFO priority (0: none; see :meth:`_schedule`)."""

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
    ):
        import foxglove
        from foxglove import messages

        self._fg, self._msg = foxglove, messages
        self.vehicle = vehicle
        self.deadline_s = deadline_s
        self.cpus, self.rt_priority = cpus, rt_priority
        self.schedule_problems: list[str] = []
        self._path = [] if reference is None else np.asarray(reference.p_e_ref_world_m, dtype=float)[::10]
        if surfaces is None:
            surfaces = [] if reference is None else surfaces_from_reference(reference)
        self._surfaces = surfaces
        self._rigid = self._rigid_entities()
        self._static = self._static_update()
        self._ctx = foxglove.Context()
        self._server = foxglove.start_server(name=name, host=host, port=port, context=self._ctx)
        self.port = self._server.port
        self._channels = self._open_channels()
        # the newest snapshot, or a tick's (t, out, rotor speeds, latency, causes): one store, newest wins
        self._slot: LiveSnapshot | tuple | None = None
        self.published: dict[str, int] = {topic: 0 for topic in self._channels}
        self.errors = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="live-view", daemon=True)
        self._thread.start()

    def _open_channels(self) -> dict:
        from foxglove.channels import FrameTransformsChannel, SceneUpdateChannel

        ctx = self._ctx

        def meta(rate_hz: float, what: str) -> dict[str, str]:
            return {"rate_hz": f"{rate_hz:g}", "what": what}

        ch = {
            "/tf": FrameTransformsChannel(
                "/tf", context=ctx, metadata=meta(SCENE_RATE_HZ, "world -> base -> arm -> ee")
            ),
            "/dsam/scene": SceneUpdateChannel(
                "/dsam/scene", context=ctx, metadata=meta(SCENE_RATE_HZ, "vehicle, arm, EE, force")
            ),
            "/dsam/scene_static": SceneUpdateChannel(
                "/dsam/scene_static",
                context=ctx,
                metadata=meta(STATIC_RATE_HZ, "EE reference path, surfaces"),
            ),
        }
        for topic, schema in PLOT_SCHEMAS.items():
            fs = self._fg.Schema(
                name=schema["title"], encoding="jsonschema", data=json.dumps(schema).encode()
            )
            ch[topic] = self._fg.Channel(
                topic, schema=fs, message_encoding="json", context=ctx, metadata=meta(PLOT_RATE_HZ, topic)
            )
        return ch

    # -- the control thread's side ------------------------------------------------------------
    def offer(self, snapshot: LiveSnapshot) -> None:
        """The newest tick's snapshot (the control thread: one attribute store, never blocks)."""
        self._slot = snapshot

    def offer_tick(self, t_s: float, out, rotor_speed_rad_s, latency_s: float, causes=()) -> None:
        """The companion's tick output ``out`` (a :class:`~.frames.TickOutput`, a new one every
        tick) with the frame's measured rotor speeds: stored as it is (one tuple), the publisher
        makes the snapshot of it."""
        self._slot = (t_s, out, rotor_speed_rad_s, latency_s, causes)

    @staticmethod
    def _snapshot(slot) -> LiveSnapshot:
        if isinstance(slot, LiveSnapshot):
            return slot
        t_s, out, rotor_speed_rad_s, latency_s, causes = slot
        return LiveSnapshot(
            t_s,
            out.state.value,
            out.q_est,
            out.p_e_ref_world_m,
            out.f_ext_world_n,
            out.f_n_ref_n,
            out.contact_indicator_ref,
            out.rotor_speed_cmd_rad_s,
            rotor_speed_rad_s,
            out.joint_cmd_rad,
            latency_s,
            causes,
        )

    # -- the publisher thread -----------------------------------------------------------------
    def _run(self) -> None:
        self._schedule()
        groups = [
            [1.0 / PLOT_RATE_HZ, self._publish_plots],
            [1.0 / SCENE_RATE_HZ, self._publish_scene],
            [1.0 / STATIC_RATE_HZ, self._publish_static],
        ]
        t0 = time.monotonic()
        due = [t0] * len(groups)
        while not self._stop.is_set():
            now = time.monotonic()
            slot = self._slot
            snap = None if slot is None else self._snapshot(slot)
            for i, (period, publish) in enumerate(groups):
                if now < due[i]:
                    continue
                # fixed rate: the next one a period after the last due time (never a burst to
                # catch up after a stall: at most one period late)
                due[i] = max(due[i] + period, now)
                if snap is None:
                    continue
                try:
                    publish(snap)
                except Exception:  # noqa: BLE001 - a bad snapshot costs one message, never the view
                    self.errors += 1
            self._stop.wait(max(min(due) - time.monotonic(), 0.0))

    def _schedule(self) -> None:
        """The publisher shares the interpreter lock with the control loop: a publisher that
        other work preempts while it holds the lock would stall the loop until it runs again.
        So it is never given a lower priority than the loop's neighbours: with a real-time
        control loop (``rt_priority`` > 0) it runs SCHED_FIFO at ``PUBLISHER_RT_PRIORITY``
        (below the loop, above everything SCHED_OTHER, ~3 % of a core), else at the process's
        own priority; off the control thread's CPU when that is pinned (``cpus``)."""
        from ..sched import set_thread_policy

        prio = PUBLISHER_RT_PRIORITY if self.rt_priority > 0 else 0
        self.schedule_problems = set_thread_policy(min(prio, max(self.rt_priority - 1, 0)), self.cpus)

    def _log(self, topic: str, msg) -> None:
        self._channels[topic].log(msg)
        self.published[topic] += 1

    def _ee(self, snap: LiveSnapshot) -> np.ndarray:
        if snap.p_e_world_m is not None:
            return np.asarray(snap.p_e_world_m, dtype=float)
        return ee_position(snap.q, self.vehicle)

    def _publish_plots(self, snap: LiveSnapshot) -> None:
        t = _num(snap.t_s)
        p_e = self._ee(snap)
        err = p_e - np.asarray(snap.p_e_ref_world_m, dtype=float)
        f = np.asarray(snap.f_world_n, dtype=float)
        r = self.vehicle.rotors
        msgs = {
            "/dsam/ee_error": {
                "ee_pos_error_m": _num(np.linalg.norm(err)),
                "ee_error_world_m": _xyz(err),
                "p_e_world_m": _xyz(p_e),
                "p_e_ref_world_m": _xyz(snap.p_e_ref_world_m),
            },
            "/dsam/force": {
                "f_world_n": _xyz(f),
                "f_norm_n": _num(np.linalg.norm(f)),
                "f_n_ref_n": _num(snap.f_n_ref_n),
                "contact_indicator_ref": _num(snap.contact_indicator_ref),
            },
            "/dsam/rotors": {
                "cmd_rad_s": _vec(snap.rotor_cmd_rad_s),
                "measured_rad_s": _vec(snap.rotor_speed_rad_s),
                "speed_min_rad_s": float(r.speed_min_rad_s),
                "speed_max_rad_s": float(r.speed_max_rad_s),
            },
            "/dsam/joints": {"eta_rad": _vec(snap.q[7:9]), "joint_cmd_rad": _vec(snap.joint_cmd_rad)},
            "/dsam/state": {"state": snap.state, "failsafe_causes": sorted(snap.causes)},
            "/dsam/latency": {
                "tick_latency_ms": _num(snap.latency_s * 1e3),
                "deadline_ms": _num(self.deadline_s * 1e3),
            },
        }
        for topic, body in msgs.items():
            self._log(topic, {"t_s": t, **body})

    def _publish_scene(self, snap: LiveSnapshot) -> None:
        m = self._msg
        q = np.asarray(snap.q, dtype=float)
        arm = self.vehicle.arm
        tfs = [
            m.FrameTransform(
                parent_frame_id="world",
                child_frame_id="base",
                translation=m.Vector3(x=q[0], y=q[1], z=q[2]),
                rotation=fox_quat(q[3:7], m),
            ),
            m.FrameTransform(
                parent_frame_id="base",
                child_frame_id="arm",
                translation=m.Vector3(**_xyz(arm.p_br_body_m)),
                rotation=fox_quat(arm_quat(q[7:9]), m),
            ),
            m.FrameTransform(
                parent_frame_id="arm",
                child_frame_id="ee",
                translation=m.Vector3(**_xyz(arm.p_re_arm_m)),
                rotation=m.Quaternion(w=1.0),
            ),
        ]
        self._log("/tf", m.FrameTransforms(transforms=tfs))
        ents = [*self._rigid, self._force_entity(snap)]
        self._log("/dsam/scene", m.SceneUpdate(entities=ents))

    def _rigid_entities(self) -> list:
        """The vehicle, the arm and the EE, each in its own frame (moved by ``/tf`` alone: built
        once)."""
        m = self._msg
        ident = m.Quaternion(w=1.0)
        grey, orange, blue = (
            m.Color(r=0.6, g=0.6, b=0.65, a=1.0),
            m.Color(r=1.0, g=0.5, b=0.0, a=1.0),
            m.Color(r=0.2, g=0.4, b=1.0, a=0.8),
        )
        r = self.vehicle.rotors
        rotors = [
            m.CylinderPrimitive(
                pose=m.Pose(position=m.Vector3(**_xyz(p)), orientation=fox_quat(_x_quat(tilt), m)),
                size=m.Vector3(x=0.2, y=0.2, z=0.01),
                top_scale=1.0,
                bottom_scale=1.0,
                color=blue,
            )
            for p, tilt in zip(r.position_body_m, r.tilt_rad, strict=True)
        ]
        body = m.CubePrimitive(
            pose=m.Pose(position=m.Vector3(), orientation=ident),
            size=m.Vector3(x=0.15, y=0.15, z=0.06),
            color=grey,
        )
        p_re = self.vehicle.arm.p_re_arm_m
        arm_line = m.LinePrimitive(
            thickness=0.015,
            points=[m.Point3(), m.Point3(**_xyz(p_re))],
            color=grey,
            pose=m.Pose(orientation=ident),
        )
        ee = m.SpherePrimitive(
            pose=m.Pose(orientation=ident), size=m.Vector3(x=0.03, y=0.03, z=0.03), color=orange
        )
        ents = [
            m.SceneEntity(frame_id="base", id="vehicle", frame_locked=True, cubes=[body], cylinders=rotors),
            m.SceneEntity(frame_id="arm", id="arm", frame_locked=True, lines=[arm_line]),
            m.SceneEntity(frame_id="ee", id="ee", frame_locked=True, spheres=[ee]),
        ]
        return ents

    def _force_entity(self, snap: LiveSnapshot):
        """The contact force arrow at the EE, along the force, ``FORCE_ARROW_M_PER_N`` long per N."""
        m = self._msg
        f = np.asarray(snap.f_world_n, dtype=float)
        f_norm = float(np.linalg.norm(f))
        arrows = []
        if math.isfinite(f_norm) and f_norm > 1e-3:
            length = f_norm * FORCE_ARROW_M_PER_N
            arrows.append(
                m.ArrowPrimitive(
                    pose=m.Pose(
                        position=m.Vector3(**_xyz(self._ee(snap))), orientation=fox_quat(_x_to(f), m)
                    ),
                    shaft_length=0.8 * length,
                    shaft_diameter=0.01,
                    head_length=0.2 * length,
                    head_diameter=0.025,
                    color=m.Color(r=1.0, g=0.1, b=0.1, a=1.0),
                )
            )
        return m.SceneEntity(frame_id="world", id="contact_force", arrows=arrows)

    def _publish_static(self, _snap: LiveSnapshot) -> None:
        self._log("/dsam/scene_static", self._static)

    def _static_update(self):
        """The EE reference path and the surfaces (built once)."""
        m = self._msg
        ents = []
        if len(self._path):
            ents.append(
                m.SceneEntity(
                    frame_id="world",
                    id="ee_reference_path",
                    lines=[
                        m.LinePrimitive(
                            thickness=0.006,
                            points=[m.Point3(**_xyz(p)) for p in self._path],
                            color=m.Color(r=0.1, g=0.8, b=0.2, a=1.0),
                            pose=m.Pose(orientation=m.Quaternion(w=1.0)),
                        )
                    ],
                )
            )
        for i, s in enumerate(self._surfaces):
            v = np.cross(s.normal_world, s.u_world)
            R = np.column_stack((s.u_world, v, s.normal_world))
            ents.append(
                m.SceneEntity(
                    frame_id="world",
                    id=f"surface_{i}",
                    cubes=[
                        m.CubePrimitive(
                            pose=m.Pose(
                                position=m.Vector3(**_xyz(s.point_world_m)),
                                orientation=fox_quat(rot_to_quat_np(R), m),
                            ),
                            size=m.Vector3(x=2 * s.half_extent_m[0], y=2 * s.half_extent_m[1], z=0.005),
                            color=m.Color(r=0.8, g=0.8, b=0.5, a=0.5),
                        )
                    ],
                )
            )
        return m.SceneUpdate(entities=ents)

    # -- end ----------------------------------------------------------------------------------
    def close(self) -> None:
        """Stop the publisher and the server (idempotent)."""
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)
        if self._server is not None:
            try:
                self._server.stop()
            except Exception:  # noqa: BLE001 - closing never fails the run
                pass
            self._server = None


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
