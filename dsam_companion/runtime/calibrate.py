"""``dsam-companion calibrate-mocap LOGDIR [--write FILE]``: the mocap's orientation offset
from a companion log with a steady hover (at least a few seconds; 10 s gives ~0.01 deg in the
SITL), written into a mocap parameter file's ``[calibration]``.

The math is :mod:`dsam_companion.estimation.mocap_calibration` (roll and pitch from the mocap's
attitude against the rotors' thrust direction, and the accelerometer bias). The log's attitude
estimate already has the calibration the log was flown with removed: the offset written is the
one measured composed with that calibration (``--mocap``, default FILE, else the shipped
``default``). Yaw cannot be seen in a hover: it is kept.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

_SECTION_RE = re.compile(r"^\[calibration\][^\[]*", re.MULTILINE)


def calibration_text(rpy_deg) -> str:
    r, p, y = rpy_deg
    return (
        f"[calibration]\nroll_offset_deg = {r:.4f}\npitch_offset_deg = {p:.4f}\nyaw_offset_deg = {y:.4f}\n\n"
    )


def write_calibration(path: Path, rpy_deg) -> None:
    """Set ``[calibration]`` of the mocap file ``path`` (a new file extends the shipped default).
    The file is loaded afterwards; if it does not load, the old text is put back and the
    :class:`ParameterError` raised."""
    from ..config.mocap import load_mocap
    from ..config.search import resolve_param_file

    old = path.read_text() if path.exists() else None
    if old is None:
        base = resolve_param_file("mocap", "default").resolve()
        text = f'extends = "{base}"\n\n' + calibration_text(rpy_deg)
    elif _SECTION_RE.search(old):
        text = _SECTION_RE.sub(lambda _m: calibration_text(rpy_deg), old, count=1)
    else:
        text = old.rstrip("\n") + "\n\n" + calibration_text(rpy_deg)
    path.write_text(text)
    try:
        load_mocap(path)
    except Exception:
        if old is None:
            path.unlink()
        else:
            path.write_text(old)
        raise


def cmd_calibrate_mocap(args) -> int:
    """Estimate, print, and with ``--write`` store the offset; 1 (one line) if the log gives none."""
    from ..config.mocap import load_mocap
    from ..config.vehicle import load_vehicle
    from ..estimation.mocap_calibration import CalibrationError, calibrate_ticks, compose_offset
    from ..io.log import read_structured_log
    from ..io.log.structured import LogError
    from ..io.mavlink import dialect

    log_dir = Path(args.logdir)
    try:
        if not log_dir.is_dir():
            raise CalibrationError("no such directory")
        try:
            tick = read_structured_log(log_dir).get("tick")
        except (LogError, OSError, ValueError) as e:
            raise CalibrationError(f"not a companion log directory ({e})") from None
        if tick is None:
            raise CalibrationError("no companion tick log (structured/tick*.dslog)")
        est = calibrate_ticks(tick, load_vehicle(args.vehicle), dialect.DSAM_COMPANION_STATE_HOVER)
    except CalibrationError as e:
        print(f"dsam-companion calibrate-mocap: {log_dir}: {e}", file=sys.stderr)
        return 1
    flown_with = args.mocap or (
        args.write if args.write is not None and Path(args.write).exists() else "default"
    )
    current = load_mocap(flown_with).calibration.offset_rpy_deg
    total = compose_offset((est.roll_deg, est.pitch_deg, 0.0), current)
    total = (total[0], total[1], current[2])
    b = est.accel_bias_body_mps2
    print(
        f"hover {est.span_s:.1f} s ({est.samples} ticks): offset left in the log roll {est.roll_deg:+.3f} deg, "
        f"pitch {est.pitch_deg:+.3f} deg; accelerometer bias [{b[0]:+.4f}, {b[1]:+.4f}, {b[2]:+.4f}] m/s^2"
    )
    print(
        f"mocap offset (with {flown_with}'s): roll {total[0]:+.3f} deg, pitch {total[1]:+.3f} deg, yaw {total[2]:+.3f} deg"
    )
    if args.write is not None:
        write_calibration(Path(args.write), total)
        print(f"written: {args.write} [calibration]")
    return 0


def add_parser(sub) -> None:
    """The ``calibrate-mocap`` subcommand of ``dsam-companion``."""
    c = sub.add_parser("calibrate-mocap", help="the mocap's orientation offset from a hover log")
    c.add_argument(
        "logdir", metavar="LOGDIR", help="a companion run directory (fly --log-dir) with a steady hover"
    )
    c.add_argument(
        "--write",
        metavar="FILE",
        default=None,
        help="set [calibration] of this mocap parameter file (default: none, only print the result)",
    )
    c.add_argument(
        "--vehicle", default="sim_nominal", help="the vehicle set (its rotor geometry; default %(default)s)"
    )
    c.add_argument(
        "--mocap",
        default=None,
        help="the mocap set the log was flown with (default: FILE if it exists, else default)",
    )
