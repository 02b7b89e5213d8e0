"""The live view's publisher process: attaches to the companion's shared-memory tick record
(:class:`~.live.TickRecord`, a seqlock), runs the Foxglove WebSocket server and converts and
sends the newest tick at fixed rates (the channels of :mod:`.live`).

    python -m dsam_companion.runtime.live_publisher < config.json   # started by LiveView

Why a process of its own: building protobuf scenes and JSON plots in Python takes the
interpreter lock for long stretches; in the control loop's process that lock would stall the
loop. Here the loop's own part is the one record it writes per tick (what the view costs a
flight, measured: docs/live-view.md).

Its input is two JSON lines on stdin: the address, CPUs and niceness (it lowers its priority,
binds the server and answers ``{"port": N, "problems": [...]}`` or ``{"error": "..."}`` as its
first line on stdout, before the companion opens its links), then the static parts, sent once:
the shared-memory name, the record's layout, the vehicle geometry, the reference path, the
surfaces (:meth:`~.live.LiveView._config`). It runs SCHED_OTHER at a lower priority (nice) on
the CPUs it was given, and ends, unlinking the shared memory, when its stdin reaches EOF (the
companion closed the view, or died: the parent-death check), when its parent changes, or on SIGTERM/SIGINT.
"""

from __future__ import annotations

import json
import math
import os
import signal
import sys
import threading
import time
from types import SimpleNamespace

import numpy as np

from ..model.so3 import rot_to_quat_np
from .live import (
    FORCE_ARROW_M_PER_N,
    PLOT_RATE_HZ,
    PLOT_SCHEMAS,
    SCENE_RATE_HZ,
    STATIC_RATE_HZ,
    LiveSnapshot,
    TickRecord,
    _num,
    _vec,
    _x_quat,
    _x_to,
    _xyz,
    arm_quat,
    ee_position,
    fox_quat,
)

PARENT_CHECK_S = 0.2  # how often the parent is looked for (besides stdin's EOF)


def vehicle_from_config(v: dict) -> SimpleNamespace:
    """The geometry the view draws (``vehicle.rotors``, ``vehicle.arm`` as :func:`~.live.ee_position`
    reads them) from the config's ``vehicle`` dict."""
    rotors = SimpleNamespace(
        position_body_m=np.asarray(v["rotor_position_body_m"], dtype=float),
        tilt_rad=np.asarray(v["rotor_tilt_rad"], dtype=float),
        speed_min_rad_s=float(v["speed_min_rad_s"]),
        speed_max_rad_s=float(v["speed_max_rad_s"]),
    )
    arm = SimpleNamespace(
        p_br_body_m=np.asarray(v["p_br_body_m"], dtype=float),
        p_re_arm_m=np.asarray(v["p_re_arm_m"], dtype=float),
    )
    return SimpleNamespace(rotors=rotors, arm=arm)


class Publisher:
    """The server, its channels and the messages of one snapshot (see :mod:`.live`)."""

    def __init__(self, ctx, server, cfg: dict):
        import foxglove
        from foxglove import messages

        self._fg, self._msg = foxglove, messages
        self.vehicle = vehicle_from_config(cfg["vehicle"])
        self.deadline_s = float(cfg["deadline_s"]) if cfg["deadline_s"] is not None else math.nan
        self._path = np.asarray(cfg["path"], dtype=float).reshape(-1, 3)
        self._surfaces = cfg["surfaces"]
        self._rigid = self._rigid_entities()
        self._static = self._static_update()
        self._ctx, self._server = ctx, server
        self._channels = self._open_channels()
        self.errors = 0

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

    def run(self, record: TickRecord, stop: threading.Event) -> None:
        """Publish the newest record at the fixed rates until ``stop`` is set."""
        groups = [
            [1.0 / PLOT_RATE_HZ, self._publish_plots],
            [1.0 / SCENE_RATE_HZ, self._publish_scene],
            [1.0 / STATIC_RATE_HZ, self._publish_static],
        ]
        due = [time.monotonic()] * len(groups)
        snap, seq = None, 0
        while not stop.is_set():
            now = time.monotonic()
            got = record.read_snapshot(seq)
            if got is not None:
                seq, snap = got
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
            stop.wait(max(min(due) - time.monotonic(), 0.0))

    def _log(self, topic: str, msg) -> None:
        self._channels[topic].log(msg)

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
            n, u = np.asarray(s["normal_world"], dtype=float), np.asarray(s["u_world"], dtype=float)
            R = np.column_stack((u, np.cross(n, u), n))
            half = s["half_extent_m"]
            ents.append(
                m.SceneEntity(
                    frame_id="world",
                    id=f"surface_{i}",
                    cubes=[
                        m.CubePrimitive(
                            pose=m.Pose(
                                position=m.Vector3(**_xyz(s["point_world_m"])),
                                orientation=fox_quat(rot_to_quat_np(R), m),
                            ),
                            size=m.Vector3(x=2 * half[0], y=2 * half[1], z=0.005),
                            color=m.Color(r=0.8, g=0.8, b=0.5, a=0.5),
                        )
                    ],
                )
            )
        return m.SceneUpdate(entities=ents)


def lower_priority(cpus, nice: int) -> list[str]:
    """SCHED_OTHER (a real-time parent's policy is inherited by its children: dropped here),
    ``nice`` added, on ``cpus`` (None: as inherited). Applied before any thread starts, so the
    server's native threads inherit it. Returns what could not be applied, one line each."""
    problems = []
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except (AttributeError, OSError) as exc:
        problems.append(f"publisher: not SCHED_OTHER ({exc})")
    try:
        os.nice(nice)
    except OSError as exc:
        problems.append(f"publisher: not niced ({exc})")
    if cpus:
        try:
            os.sched_setaffinity(0, set(cpus))
        except (AttributeError, OSError, ValueError) as exc:
            problems.append(f"publisher: not on CPUs {sorted(cpus)} ({exc})")
    return problems


def _watch_parent(parent_pid: int, stop: threading.Event) -> None:
    """Set ``stop`` at stdin's EOF (the companion closed its end or died) or once the parent
    is gone (the process was reparented)."""

    def eof():
        try:
            while sys.stdin.buffer.read(4096):
                pass
        except (OSError, ValueError):
            pass
        stop.set()

    def poll():
        while not stop.wait(PARENT_CHECK_S):
            if os.getppid() != parent_pid:
                stop.set()

    threading.Thread(target=eof, name="live-eof", daemon=True).start()
    threading.Thread(target=poll, name="live-parent", daemon=True).start()


def _reply(obj: dict) -> None:
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def _serve(first: dict, stop: threading.Event):
    """Phase one: lower the priority, bind the server, answer the port (or the error)."""
    import foxglove

    problems = lower_priority(first.get("cpus"), int(first["nice"]))
    ctx = foxglove.Context()
    try:
        server = foxglove.start_server(
            name=first["name"], host=first["host"], port=int(first["port"]), context=ctx
        )
    except Exception as exc:  # noqa: BLE001 - reported to the companion as its one line
        _reply({"error": str(exc)})
        return None
    _reply({"port": server.port, "problems": problems})
    return ctx, server


def main() -> int:
    """Two lines in: the address (the server binds and answers its port at once), then the
    static parts with the shared memory's name (an empty line: dropped unused)."""
    stop = threading.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        signal.signal(sig, lambda *_: stop.set())
    first = json.loads(sys.stdin.buffer.readline() or b"null")
    if not first:
        return 0
    served = _serve(first, stop)
    if served is None:
        return 1
    ctx, server = served
    try:
        line = sys.stdin.buffer.readline()
        if not line.strip():
            return 0
        cfg = json.loads(line)
        _watch_parent(int(first["parent_pid"]), stop)
        record = TickRecord.attach(cfg["shm"], cfg["n_rotors"], cfg["states"], cfg["causes"])
        try:
            Publisher(ctx, server, cfg).run(record, stop)
        finally:
            record.close(unlink=True)
    finally:
        try:
            server.stop()
        except Exception:  # noqa: BLE001 - closing never fails
            pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
