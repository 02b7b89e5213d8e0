"""``dsam-companion``: the companion process and its operator commands.

    dsam-companion fly --campaign NAME --log-dir DIR [--lockstep] [--rt-priority N]
    dsam-companion arm | disarm | takeoff | start | land | abort  [--link gcs_client]
    dsam-companion status [--seconds S]
    dsam-companion export LOGDIR --mcap [--out FILE]
    dsam-companion review LOGDIR [--campaign NAME] [--truth SITL_LOGDIR] [--out DIR]
    dsam-companion calibrate-mocap LOGDIR [--write FILE]

``fly`` runs the companion (the systemd service runs exactly this). The operator commands send a
MAVLink COMMAND_LONG to the companion's ground-station endpoint and print its COMMAND_ACK (exit
0 when accepted, 1 when refused or unanswered). ``status`` prints the companion's heartbeats
and status texts. ``export --mcap`` writes a flight's logs as one MCAP file (Foxglove; needs the
``[log]`` extra). ``review`` (the record, metrics and figures of a flight from its logs) comes
from the experiments through the ``dsam_companion.commands`` entry point and needs the ``[sim]``
extra. (The SITL loopback flight, the README's main job, is ``dsam-sim loopback``:
it lives with the experiments, outside the flight package.)
"""

from __future__ import annotations

import argparse
import shutil
import sys
import time
from pathlib import Path

from ..config.args import ArgumentParser, output_dir_arg, positive_seconds_arg
from ..config.core import ParameterError
from . import calibrate

OPERATOR = ("arm", "disarm", "takeoff", "start", "land", "abort")  # gcs.OPERATOR_COMMANDS


def send_operator_command(
    name: str, link_name: str = "gcs_client", timeout_s: float = 2.0
) -> tuple[bool, str]:
    """Send one operator command to the companion; (accepted, text of the answer)."""
    from .gcs import GroundStation

    station = GroundStation(link_name)
    try:
        return station.command(name, timeout_s)
    finally:
        station.close()


def cmd_fly(args) -> int:
    from ..config.campaign import load_campaign
    from .companion import Companion

    why = live_refusal(args)
    if why is not None:  # before anything is created or flown
        print(f"dsam-companion: {why}", file=sys.stderr)
        return 2
    campaign = load_campaign(args.campaign)
    # a start refused after this (a bad vehicle file, a port in use) leaves no directory behind
    first_new = _first_missing(Path(args.log_root if args.log_root is not None else args.log_dir))
    log_dir = args.log_dir
    before = set() if first_new is not None or log_dir is None else set(Path(log_dir).iterdir())
    publisher = spawn_live_publisher(args)  # ahead of the links (see live.PublisherProcess)
    try:
        if args.log_root is not None:  # the service: one run directory per start
            from ..io.log import new_run_dir

            log_dir = new_run_dir(Path(args.log_root))
        comp = Companion(
            campaign,
            log_dir,
            lockstep_mode=args.lockstep,
            rt_priority=args.rt_priority,
            cpu=args.cpu,
            cpu_latency_us=args.cpu_latency_us,
            log_root=args.log_root,
        )
        if args.live:
            comp.live = start_live_view(args, comp, "dsam-companion", publisher)
    except BaseException:
        if publisher is not None:
            publisher.kill()
        if first_new is not None:
            shutil.rmtree(first_new, ignore_errors=True)
        elif args.log_root is not None:
            if log_dir is not None:
                shutil.rmtree(log_dir, ignore_errors=True)
        else:  # an existing --log-dir: what this start wrote into it
            for p in set(Path(log_dir).iterdir()) - before:
                shutil.rmtree(p, ignore_errors=True) if p.is_dir() else p.unlink(missing_ok=True)
        raise
    if args.log_root is not None and campaign.logging.max_total_mb > 0:  # old runs pruned
        from ..io.log import prune_log_root

        for gone in prune_log_root(
            Path(args.log_root), int(campaign.logging.max_total_mb * 1e6), keep=log_dir
        ):
            print(f"dsam-companion: removed old run {gone} (logging.max_total_mb)", file=sys.stderr)
    try:
        code = comp.run(
            max_duration_s=args.max_duration,
            exit_when_disarmed=not args.stay,
            idle_exit_s=args.idle_exit,
        )
    finally:
        if comp.live is not None:
            comp.live.close()
    summary = {
        **comp.timing.summary(deadlines=not args.lockstep),
        "mocap_wait_timeouts": comp.mocap_wait_timeouts,
        "tick_errors": comp.tick_errors,
        "fc_clock_rejected": comp.fc_clock.counters.rejected,
        "fc_clock_resets": comp.fc_clock.counters.resets,
    }
    print(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}" for k, v in summary.items()))
    return code


def _first_missing(path: Path) -> Path | None:
    """The outermost directory of ``path`` that does not exist yet (None: it exists)."""
    path = path.absolute()
    if path.exists():
        return None
    while not path.parent.exists():
        path = path.parent
    return path


def _endpoint(link_name: str) -> str:
    """Where a ground-station link file sends (for messages): its remote address or device."""
    from ..config.link import load_link

    t = load_link(link_name).transport
    if t.kind == "serial":
        return t.serial_device
    return f"udp {t.udp_remote}" if t.udp_remote else f"udp {t.udp_local} (listening)"


def cmd_operator(args) -> int:
    ok, text = send_operator_command(args.cmd, args.link, args.timeout)
    if not ok and text.startswith("no answer"):
        print(
            f"dsam-companion: {args.cmd}: {text} at {_endpoint(args.link)} (link {args.link})",
            file=sys.stderr,
        )
        return 1
    print(("accepted: " if ok else "refused: ") + text)
    return 0 if ok else 1


def cmd_status(args) -> int:
    from ..io.mavlink import dialect
    from .gcs import GroundStation
    from .telemetry import mode_name

    station = GroundStation(args.link)
    try:
        station.link.send_heartbeat()
        end = time.monotonic() + args.seconds
        seen = False
        next_status = 0.0  # DSAM_CONTROLLER_STATUS comes at 10 Hz: one line a second
        while time.monotonic() < end:
            for m in station.poll():
                if m.get_msgId() == dialect.MAVLINK_MSG_ID_HEARTBEAT:
                    seen = True
                    print(
                        f"HEARTBEAT sys {m.get_srcSystem()} comp {m.get_srcComponent()} state "
                        f"{mode_name(m.custom_mode) or m.custom_mode} status {m.system_status}"
                    )
                elif m.get_msgId() == dialect.MAVLINK_MSG_ID_STATUSTEXT:
                    print(f"STATUSTEXT [{m.severity}] {m.text}")
                elif (
                    m.get_msgId() == dialect.MAVLINK_MSG_ID_DSAM_CONTROLLER_STATUS
                    and time.monotonic() >= next_status
                ):
                    next_status = time.monotonic() + 1.0
                    print(
                        f"STATUS t {m.time_boot_ms * 1e-3:.1f} s failsafe 0x{m.failsafe_flags:04x} "
                        f"EE error {m.ee_pos_err_m * 100:.2f} cm latency {m.tick_latency_ms:.2f} ms "
                        f"misses {m.deadline_misses} EKF rejected {m.ekf_rejected_poses} "
                        f"re-anchored {m.ekf_reanchors} NIS {m.ekf_nis_mean:.2f}"
                    )
            time.sleep(0.02)
        if not seen:
            print(
                f"dsam-companion: no heartbeat from the companion at {_endpoint(args.link)} (link {args.link}) "
                f"within {args.seconds:g} s",
                file=sys.stderr,
            )
        return 0 if seen else 1
    finally:
        station.close()


def cmd_export(args) -> int:
    from ..io.log.mcap_export import ExportError, export_mcap

    if not args.mcap:
        print("dsam-companion export: say the format: --mcap (the only one)", file=sys.stderr)
        return 2
    try:
        path, counts = export_mcap(args.log_dir, args.out)
    except (ExportError, ImportError, OSError) as exc:
        print(f"dsam-companion export: {exc}", file=sys.stderr)
        return 2
    print(f"{path}: {sum(counts.values())} messages on {len(counts)} channels")
    return 0


def _add_export(sub) -> None:
    p = sub.add_parser("export", help="a flight's logs (tlog, structured, truth) as one MCAP file")
    p.add_argument("log_dir", metavar="LOGDIR", help="a run directory (fly --log-dir) or a loopback run")
    p.add_argument("--mcap", action="store_true", help="write MCAP (Foxglove and the mcap tools)")
    p.add_argument("--out", default=None, help="the MCAP file (default LOGDIR/flight.mcap)")
    p.set_defaults(run=cmd_export)


COMMANDS_GROUP = "dsam_companion.commands"  # entry points: name = "module:register(subparsers)"


def _add_plugins(sub) -> None:
    """Subcommands other installed packages provide (the experiments' ``review``), found by
    entry point without importing them here; one that cannot load or register says why when
    called (whatever it raises: a broken add-on never stops ``fly``)."""
    from importlib.metadata import entry_points

    for ep in entry_points(group=COMMANDS_GROUP):
        try:
            ep.load()(sub)
        except Exception as exc:  # noqa: BLE001 - see the docstring
            reason = f"dsam-companion {ep.name}: not available in this installation ({exc})"
            p = sub.choices.get(ep.name) or sub.add_parser(ep.name, help="(not available)")
            p.set_defaults(run=lambda _a, r=reason: _refuse(r))


def _refuse(reason: str) -> int:
    print(reason, file=sys.stderr)
    return 2


def build_parser() -> argparse.ArgumentParser:
    parser = ArgumentParser(
        prog="dsam-companion", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = parser.add_subparsers(dest="cmd", required=True)
    p = sub.add_parser("fly", help="run the companion")
    p.add_argument("--campaign", required=True, help="params/campaigns/<name>.toml or a path")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("--log-dir", type=output_dir_arg, help="write this run's logs into this directory")
    where.add_argument(
        "--log-root",
        type=output_dir_arg,
        help="write each run, and each flight (from its arming), into a new ROOT/<UTC time> directory "
        "and delete the oldest beyond the campaign's logging.max_total_mb (the service)",
    )
    p.add_argument("--lockstep", action="store_true", help="the SITL's lockstep protocol (deterministic)")
    p.add_argument(
        "--rt-priority",
        type=int,
        default=0,
        help="SCHED_FIFO priority of the control loop (0: off; default %(default)s)",
    )
    p.add_argument(
        "--cpu",
        type=int,
        default=None,
        help="pin the control thread to this CPU (the NMPC worker thread then runs on the others; "
        "default: not pinned)",
    )
    p.add_argument("--cpu-latency-us", type=microseconds_arg, default=None, help=CPU_LATENCY_HELP)
    p.add_argument(
        "--max-duration", type=float, default=float("inf"), help="wall-clock limit, s (default: none)"
    )
    p.add_argument(
        "--idle-exit",
        type=float,
        default=float("inf"),
        help="exit when the FC is silent this long, s (default: never)",
    )
    p.add_argument("--stay", action="store_true", help="keep running after landing")
    add_live_args(p)
    for name in OPERATOR:
        q = sub.add_parser(name, help=f"operator command: {name}")
        q.add_argument("--link", default="gcs_client", help=LINK_HELP)
        q.add_argument(
            "--timeout",
            type=positive_seconds_arg,
            default=2.0,
            help="wait this long for the ACK, s (default %(default)s)",
        )
    s = sub.add_parser("status", help="print the companion's heartbeats and status texts")
    s.add_argument("--link", default="gcs_client", help=LINK_HELP)
    s.add_argument(
        "--seconds", type=positive_seconds_arg, default=3.0, help="listen this long, s (default %(default)s)"
    )
    _add_export(sub)
    _add_plugins(sub)
    calibrate.add_parser(sub)
    return parser


def add_live_args(p: argparse.ArgumentParser) -> None:
    """``--live``, ``--live-port``, ``--live-host``: the live view (:mod:`.live`)."""
    p.add_argument(
        "--live",
        action="store_true",
        help="serve the flight's live view over the Foxglove WebSocket protocol (the live extra; "
        "docs/live-view.md)",
    )
    p.add_argument(
        "--live-port",
        type=port_arg,
        default=8765,
        help="the live view's port (0: a free one; default %(default)s)",
    )
    p.add_argument(
        "--live-host",
        default="127.0.0.1",
        help="the live view's address (0.0.0.0: every interface; default %(default)s)",
    )


def port_arg(text: str) -> int:
    """argparse type of a TCP port: an integer 0..65535 (0: the system picks a free one)."""
    try:
        v = int(text)
    except ValueError:
        v = -1
    if not 0 <= v <= 65535:
        raise argparse.ArgumentTypeError(f"a TCP port 0..65535 is needed, got {text!r}")
    return v


def live_refusal(args) -> str | None:
    """Why ``--live`` cannot run (one line), None when it can or was not asked for."""
    if not getattr(args, "live", False):
        return None
    from .live import live_unavailable

    return live_unavailable(args.live_host, args.live_port)


def spawn_live_publisher(args, name: str = "dsam-companion"):
    """The live view's publisher process listening (``--live``; before the links open), else None."""
    if not getattr(args, "live", False):
        return None
    from ..sched import other_cpus
    from .live import PublisherProcess

    return PublisherProcess(
        args.live_host, args.live_port, name, other_cpus({args.cpu}) if args.cpu is not None else None
    )


def start_live_view(args, comp, name: str, publisher=None):
    """The companion's live view (``--live``): its estimate, its mission's EE reference path and
    contact surface; the publisher off the control thread's CPU when that is pinned. Prints
    where it listens."""
    from ..sched import other_cpus
    from .live import LiveView

    core = comp.core
    view = LiveView(
        core.vehicle,
        port=args.live_port,
        host=args.live_host,
        reference=core.mission.table,
        deadline_s=comp.campaign.failsafe.deadline_s,
        cpus=other_cpus({args.cpu}) if args.cpu is not None else None,
        rt_priority=args.rt_priority,
        name=name,
        publisher=publisher,
    )
    print(f"{name}: live view on ws://{args.live_host}:{view.port}", file=sys.stderr, flush=True)
    return view


LINK_HELP = "the ground station's link set: a name or a file (default %(default)s)"


def microseconds_arg(text: str) -> int:
    """argparse type of a CPU wake-up latency (``--cpu-latency-us``): an integer >= 0."""
    from ..sched import check_cpu_latency_us

    try:
        return check_cpu_latency_us(int(text))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"an integer number of microseconds >= 0 is needed, got {text!r}"
        ) from None


CPU_LATENCY_HELP = (
    "while flying, no CPU may sleep deeper than this wake-up latency, us (PM QoS, "
    "/dev/cpu_dma_latency; 0: idle CPUs poll; default: no request)"
)


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if hasattr(args, "run"):
            return args.run(args)
        if args.cmd == "fly":
            return cmd_fly(args)
        if args.cmd in OPERATOR:
            return cmd_operator(args)
        if args.cmd == "calibrate-mocap":
            return calibrate.cmd_calibrate_mocap(args)
        return cmd_status(args)
    except ParameterError as exc:
        print(f"dsam-companion: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # a port in use, a device missing: refused, nothing left behind
        print(f"dsam-companion: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(main())
