"""``dsam-sitl``: the SITL as a process — the plant behind a flight-controller emulator on a
MAVLink link, mocap on Zenoh, in real time or in lockstep with the companion.

    dsam-sitl                                   # real time, on the floor, link sitl_udp, mocap default
    dsam-sitl --clock lockstep --duration 30 --log-dir runs/loopback/sitl
    dsam-sitl --sitl default --start 0,0,1,0   # no floor: starts hovering (armed at hover speeds)
    python -m sitl.cli --help                  # the same without the console script

Start state (``--start x,y,z,yaw`` in m, m, m, rad; ``--start-joints eta1,eta2`` in rad):
with a floor (``ground.enabled``) and z at most 1 cm above the resting height, or without
``--start``, the vehicle stands on its gear at (x, y) with heading yaw, disarmed, rotors
stopped. Otherwise it starts in the air at that pose, level, with the plant's hover rotor
speeds and the FC armed (a flying vehicle's FC is armed): its 50 ms command timeout then runs
from the first simulated step, so without a companion the FC's failsafe takes over.

Runs until ``--duration`` simulated seconds, SIGINT or SIGTERM (clean shutdown: logs flushed
and closed, ``summary.json`` written), or a timeout waiting for the companion (exit code 3).
Exit codes: 0 done, 2 bad arguments or parameters, 3 companion timeout.
"""

from __future__ import annotations

import argparse
import json
import math
import shutil
import signal
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from dsam_companion.config.args import ArgumentParser, output_dir_arg, positive_seconds_arg

EXIT_OK = 0
EXIT_USAGE = 2
EXIT_TIMEOUT = 3


def _floats(text: str, n: int, what: str) -> tuple[float, ...]:
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{what} must be {n} comma-separated numbers, got {text!r}"
        ) from None
    if len(vals) != n or not all(math.isfinite(v) for v in vals):
        raise argparse.ArgumentTypeError(f"{what} must be {n} finite comma-separated numbers, got {text!r}")
    return vals


def build_parser() -> argparse.ArgumentParser:
    ap = ArgumentParser(
        prog="dsam-sitl",
        description="SITL of the DSAM: plant + flight-controller emulator (MAVLink, DSAM dialect) "
        "+ mocap over Zenoh, in real time or in lockstep with the companion.",
    )
    _add_setup_arguments(ap)
    _add_timing_arguments(ap)
    _add_external_fc_arguments(ap)
    return ap


def _add_external_fc_arguments(ap: argparse.ArgumentParser) -> None:
    """An outside flight controller instead of the emulator (``sitl/plant_server.py``)."""
    ap.add_argument(
        "--fc",
        choices=("emulator", "external"),
        default="emulator",
        help="emulator: the SITL's flight-controller emulator speaks MAVLink with the companion; "
        "external: only the plant and the mocap, for an outside flight controller (the C "
        "reference's fc_host --plant) on --plant-port (default %(default)s)",
    )
    ap.add_argument(
        "--mocap-arena",
        default=None,
        metavar="BRIDGE_FILE",
        help="send the mocap as a motion-capture system streams it (arena frame, the body's own "
        "axes of the bridge file's [frame]) to its [capture] options.port, for dsam-mocap-bridge "
        "--config BRIDGE_FILE, instead of publishing the companion's poses (with --clock lockstep "
        "add --no-mocap-wait: the subscriber is the bridge's business; default: none, the poses go to the companion)",
    )
    ap.add_argument(
        "--plant-port",
        type=int,
        default=14590,
        help="--fc external: the plant's UDP port on 127.0.0.1 (0: a free one; the port is in "
        'the {"ready": true, "plant_port": P} line on stdout once bound; default %(default)s)',
    )


def _add_setup_arguments(ap: argparse.ArgumentParser) -> None:
    """Parameter sets, seed, clock, duration and start state."""
    ap.add_argument(
        "--vehicle", default="sim_nominal", help="params/vehicle name or file (default %(default)s)"
    )
    ap.add_argument(
        "--sitl", default="ground", help="params/sitl name or file: world, sensors, FC (default %(default)s)"
    )
    ap.add_argument(
        "--link", default="sitl_udp", help="params/link name or file, the FC side (default %(default)s)"
    )
    ap.add_argument(
        "--mocap", default="default", help="params/mocap name or file, Zenoh sessions (default %(default)s)"
    )
    ap.add_argument(
        "--seed", type=int, default=0, help="seed of sensor noise and disturbances (default %(default)s)"
    )
    ap.add_argument(
        "--clock",
        choices=("realtime", "lockstep"),
        default="realtime",
        help="clock mode (default %(default)s)",
    )
    ap.add_argument(
        "--duration",
        type=positive_seconds_arg,
        default=None,
        help="simulated seconds to run (default: until stopped)",
    )
    ap.add_argument(
        "--start",
        type=lambda s: _floats(s, 4, "--start"),
        default=None,
        metavar="X,Y,Z,YAW",
        help="initial base position (m, world) and heading (rad); see the module doc for ground/air "
        "(default: on the floor at the origin, heading 0)",
    )
    ap.add_argument(
        "--start-joints",
        type=lambda s: _floats(s, 2, "--start-joints"),
        default=(0.0, 0.0),
        metavar="ETA1,ETA2",
        help="initial joint angles (rad, default 0,0)",
    )


def _add_timing_arguments(ap: argparse.ArgumentParser) -> None:
    """Log directory, lockstep and connection timeouts, scheduling, verbosity."""
    ap.add_argument(
        "--log-dir", type=output_dir_arg, default=None, help="run directory (default runs/sitl/<UTC time>)"
    )
    ap.add_argument(
        "--lockstep-timeout",
        type=positive_seconds_arg,
        default=30.0,
        help="lockstep: wall seconds to wait for each LS_ACK (default %(default)s)",
    )
    ap.add_argument(
        "--lockstep-resend",
        type=positive_seconds_arg,
        default=0.25,
        help="lockstep: wall seconds after which a frame without its LS_ACK is sent again "
        "(default %(default)s)",
    )
    ap.add_argument(
        "--connect-timeout",
        type=positive_seconds_arg,
        default=60.0,
        help="wall seconds to wait for the companion at start (default %(default)s)",
    )
    ap.add_argument(
        "--wait-for-companion",
        action="store_true",
        help="real time: hold t = 0 until the companion's heartbeat and mocap subscriber are there",
    )
    ap.add_argument(
        "--no-mocap-wait",
        action="store_true",
        help="the start handshake does not wait for a Zenoh mocap subscriber",
    )
    ap.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the emulator's loop (0: off; default %(default)s); it stands in "
        "for the flight controller's own processor, so a benchmark may keep other load off it",
    )
    ap.add_argument(
        "--cpus",
        type=_cpu_set,
        default=None,
        help="comma-separated CPUs the emulator's loop runs on (e.g. '0'; default: any)",
    )
    ap.add_argument(
        "--operator-barrier",
        action="store_true",
        help="lockstep: hold the simulation at the times an operator releases it to ('run T_US' "
        "lines on stdin; 'held T_US' on stdout), so its commands act at simulated times",
    )
    ap.add_argument("--quiet", action="store_true", help="no progress messages on stderr")


def start_state(plant, start, joints):
    """(q0, rotor speeds, in_air) from ``--start`` / ``--start-joints`` (see the module doc)."""
    veh = plant.nominal_vehicle
    e1, e2 = joints
    lo, hi = veh.arm.joint_min_rad, veh.arm.joint_max_rad
    if not (lo[0] <= e1 <= hi[0] and lo[1] <= e2 <= hi[1]):
        raise ValueError(f"--start-joints {e1:g},{e2:g} outside the joint limits {list(lo)} .. {list(hi)}")
    ground = plant.ground
    if start is None:
        if ground is not None:
            return plant.ground_rest_pose(0.0, 0.0, 0.0, joints), np.zeros(4), False
        start = (0.0, 0.0, 1.0, 0.0)
    x, y, z, yaw = start
    if ground is not None:
        rest = ground.rest_height_m(plant.dyn.m, plant.dyn.g)
        if z <= rest + 0.01:
            return plant.ground_rest_pose(x, y, yaw, joints), np.zeros(4), False
    q = np.array([x, y, z, math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw), e1, e2])
    try:
        w = plant.hover_rotor_speeds(q)
    except ValueError as exc:
        raise ValueError(f"no level hover at --start-joints {e1:g},{e2:g}: {exc}") from None
    return q, w, True


def _first_missing(path: Path) -> Path | None:
    """The outermost directory of ``path`` that does not exist yet (None: it exists)."""
    missing = None
    for p in (path.absolute(), *path.absolute().parents):
        if p.exists():
            break
        missing = p
    return missing


def _cpu_set(text: str) -> set[int]:
    try:
        cpus = {int(c) for c in text.split(",")}
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected comma-separated CPU numbers, got {text!r}") from None
    if not cpus or min(cpus) < 0:
        raise argparse.ArgumentTypeError(f"expected CPU numbers >= 0, got {text!r}")
    return cpus


def _load_parameters(args):
    """(vehicle, sitl, link, mocap) parameter sets named on the command line."""
    from dsam_companion.config.core import ParameterWarning
    from dsam_companion.config.link import load_link
    from dsam_companion.config.mocap import load_mocap
    from dsam_companion.config.sitl import load_sitl
    from dsam_companion.config.vehicle import load_vehicle

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = load_vehicle(args.vehicle)
    sitl = load_sitl(args.sitl)
    link_params = load_link(args.link)
    mocap_params = load_mocap(args.mocap)
    return vehicle, sitl, link_params, mocap_params


def _server_options(args):
    from .server import OperatorBarrier, ServerOptions

    barrier = None
    if args.operator_barrier and args.clock == "lockstep":
        barrier = OperatorBarrier(sys.stdin.fileno(), sys.stdout.fileno(), args.lockstep_timeout)
    return ServerOptions(
        barrier=barrier,
        clock=args.clock,
        duration_s=args.duration,
        lockstep_timeout_s=args.lockstep_timeout,
        lockstep_resend_s=args.lockstep_resend,
        connect_timeout_s=args.connect_timeout,
        wait_for_companion=args.wait_for_companion,
        require_mocap_subscriber=not args.no_mocap_wait,
    )


def _open_transports(args, plant, log, link_params, mocap_params):
    """(MAVLink link, mocap publisher); on an error the log and anything opened are closed."""
    from dsam_companion.config.core import ParameterError
    from dsam_companion.io.mavlink import MavlinkLink
    from dsam_companion.io.mocap import MocapPublisher

    from .server import lossless_mocap_publisher

    link = None
    try:
        link = MavlinkLink(link_params, clock_ns=lambda: round(plant.t_s * 1e9), tlog=log.tlog)
        if args.mocap_arena:
            publisher = _arena_publisher(args)
        elif args.clock == "lockstep":
            publisher = lossless_mocap_publisher(mocap_params)
        else:
            publisher = MocapPublisher(mocap_params)
    except (OSError, ParameterError):
        if link is not None:
            link.close()
        log.close()
        raise
    return link, publisher


def _arena_publisher(args):
    """``--mocap-arena``: the arena stream for the bridge (:mod:`sitl.arena_stream`)."""
    from dsam_companion.config.core import ParameterError
    from dsam_companion.config.mocap import load_mocap_bridge

    from .arena_stream import ArenaStreamPublisher

    setup = load_mocap_bridge(args.mocap_arena)  # a bad file: its ParameterError as it is
    try:
        return ArenaStreamPublisher(setup)
    except ValueError as exc:  # not a SITL arena's bridge file
        raise ParameterError(setup.bridge.source, "capture.backend", str(exc).split(": ", 1)[-1]) from None


def _meta(args, argv, vehicle, sitl, link_params, mocap_params, q0, w0, in_air) -> dict:
    """The run's ``meta.json``: parameter sources, start state and clock settings."""
    return {
        "clock": args.clock,
        "seed": args.seed,
        "vehicle": vehicle.source,
        "sitl": sitl.source,
        "link": link_params.source,
        "mocap": mocap_params.source,
        "mocap_key": mocap_params.key_expr,
        "start_q": q0.tolist(),
        "start_rotor_speed_rad_s": w0.tolist(),
        "start_in_air": in_air,
        "physics_rate_hz": sitl.physics.rate_hz,
        "sensor_rate_hz": sitl.flight_controller.sensor_rate_hz,
        "duration_s": args.duration,
        "argv": sys.argv if argv is None else ["dsam-sitl", *argv],
    }


def _serve(server, args, say):
    """Run the server to its end (SIGINT/SIGTERM stop it cleanly) and return its summary."""
    from dsam_companion.sched import pin_process, set_thread_policy, short_gil_switch

    def on_signal(signum, frame) -> None:
        server.request_stop()

    old = {s: signal.signal(s, on_signal) for s in (signal.SIGINT, signal.SIGTERM)}
    short_gil_switch()  # the emulator loop gets the GIL back from the log flusher within 0.2 ms
    for problem in ([] if args.cpus is None else pin_process(args.cpus)) + set_thread_policy(
        args.rt_priority
    ):
        say(problem)
    summary = None
    try:
        summary = server.run()
    finally:
        server.close(summary)
        for s, h in old.items():
            signal.signal(s, h)
    return summary


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)

    def say(text: str) -> None:
        if not args.quiet:
            print(f"dsam-sitl: {text}", file=sys.stderr, flush=True)

    from dsam_companion.config.core import ParameterError

    try:
        vehicle, sitl, link_params, mocap_params = _load_parameters(args)
    except ParameterError as exc:
        print(f"dsam-sitl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE

    from dsam_companion.io.log import FlightLog

    from .autopilot import FlightController
    from .plant import Plant
    from .server import SitlServer

    plant = Plant(vehicle, sitl, seed=args.seed)
    try:
        q0, w0, in_air = start_state(plant, args.start, args.start_joints)
    except ValueError as exc:
        print(f"dsam-sitl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    plant.reset(q0, omega_rotor0=w0)
    if args.fc == "external":
        return _main_external(args, plant, in_air, mocap_params, say)
    fc = FlightController(
        plant, system_id=link_params.identity.system_id, component_id=link_params.identity.component_id
    )
    if in_air:
        fc.arm_in_flight(w0)

    run_dir = (
        Path(args.log_dir)
        if args.log_dir
        else Path("runs") / "sitl" / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    )
    opts = _server_options(args)
    created = _first_missing(run_dir)
    log = FlightLog(run_dir)
    try:
        link, publisher = _open_transports(args, plant, log, link_params, mocap_params)
    except (OSError, ParameterError) as exc:
        if created is not None:  # a refused start leaves nothing behind
            shutil.rmtree(created, ignore_errors=True)
        print(f"dsam-sitl: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    server = SitlServer(plant, fc, link, publisher, log, opts)
    meta = _meta(args, argv, vehicle, sitl, link_params, mocap_params, q0, w0, in_air)
    (run_dir / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")
    t = link_params.transport
    where = (
        f"udp {t.udp_local} -> {t.udp_remote or '<first sender>'}"
        if t.kind == "udp"
        else f"serial {t.serial_device}"
    )
    say(
        f"{args.clock}, link {where}, mocap {mocap_params.key_expr}, "
        f"{'in the air (armed)' if in_air else 'on the ground'} at {np.round(q0[0:3], 3).tolist()}, log {run_dir}"
    )
    summary = _serve(server, args, say)
    if summary.message:
        print(f"dsam-sitl: {summary.message}", file=sys.stderr)
    say(
        f"{summary.exit_reason}: t = {summary.sim_time_s:.3f} s simulated in {summary.wall_time_s:.2f} s "
        f"({summary.speed:.2f}x), {summary.frames} frames, {summary.mocap_published} mocap poses, "
        f"{summary.slips} slips; failsafes {summary.fc.get('failsafes', 0)}"
    )
    return EXIT_TIMEOUT if summary.exit_reason in ("lockstep_timeout", "connect_timeout") else EXIT_OK


def _main_external(args, plant, in_air, mocap_params, say) -> int:
    """``--fc external``: the plant and its mocap behind :mod:`sitl.plant_server`."""
    from dsam_companion.io.log import FlightLog
    from dsam_companion.io.mocap import MocapPublisher

    from .plant_server import PlantServer, open_socket

    if in_air:
        print("dsam-sitl: error: --fc external starts on the ground (the outside FC arms)", file=sys.stderr)
        return EXIT_USAGE
    if args.clock != "realtime":
        print(
            "dsam-sitl: error: --fc external runs at the outside FC's pace (--clock realtime)",
            file=sys.stderr,
        )
        return EXIT_USAGE
    try:
        sock = open_socket(args.plant_port)
    except OSError as exc:
        print(f"dsam-sitl: error: --plant-port {args.plant_port}: {exc}", file=sys.stderr)
        return EXIT_USAGE
    run_dir = (
        Path(args.log_dir)
        if args.log_dir
        else Path("runs") / "sitl" / time.strftime("%Y%m%d-%H%M%S", time.gmtime())
    )
    log = FlightLog(run_dir)
    server = PlantServer(plant, sock, MocapPublisher(mocap_params), log, args.duration)
    port = sock.getsockname()[1]
    say(f"plant for an outside FC on udp 127.0.0.1:{port}, mocap {mocap_params.key_expr}")
    print(json.dumps({"ready": True, "plant_port": port}), flush=True)  # the FC may connect now
    summary = _serve(server, args, say)
    say(
        f"t = {summary['sim_time_s']:.3f} s, {summary['frames']} frames, {summary['mocap_published']} mocap poses"
    )
    return EXIT_OK


if __name__ == "__main__":
    raise SystemExit(main())
