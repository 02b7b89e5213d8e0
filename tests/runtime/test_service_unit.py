"""The systemd unit in deploy/: the options the issue asks for, and an ExecStart the companion's
own command line accepts (real-time priority within the unit's RTPRIO limit)."""

from __future__ import annotations

import shlex
from pathlib import Path

from dsam_companion.runtime.cli import build_parser

UNIT = Path(__file__).resolve().parents[2] / "deploy" / "dsam-companion@.service"


def _unit() -> dict[str, dict[str, list[str]]]:
    sections: dict[str, dict[str, list[str]]] = {}
    cur = None
    for raw in UNIT.read_text().splitlines():
        line = raw.strip()
        if not line or line.startswith("#"):
            continue
        if line.startswith("[") and line.endswith("]"):
            cur = sections.setdefault(line[1:-1], {})
            continue
        key, _, value = line.partition("=")
        assert cur is not None, f"{UNIT}: {line!r} outside a section"
        cur.setdefault(key.strip(), []).append(value.strip())
    return sections


def test_unit_is_notify_with_watchdog_restart_and_hardening():
    svc = _unit()["Service"]
    assert svc["Type"] == ["notify"] and svc["NotifyAccess"] == ["main"]
    assert svc["WatchdogSec"][0].endswith("s") and float(svc["WatchdogSec"][0][:-1]) > 0
    assert svc["Restart"] == ["on-failure"]
    assert svc["KillSignal"] == ["SIGINT"]  # the companion closes its log on SIGINT
    for key in ("NoNewPrivileges", "ProtectSystem", "ProtectHome", "PrivateTmp", "RestrictNamespaces"):
        assert key in svc, key
    assert svc["CPUSchedulingPolicy"] == ["other"]  # the process stays SCHED_OTHER ...


def test_execstart_parses_and_raises_the_control_thread_within_the_limit():
    svc = _unit()["Service"]
    argv = shlex.split(svc["ExecStart"][0])
    assert Path(argv[0]).name == "dsam-companion"
    args = build_parser().parse_args(argv[1:])
    assert args.cmd == "fly" and not args.lockstep
    assert args.campaign.endswith("%i.toml") and args.log_root.endswith("%i") and args.log_dir is None
    # ... and asks SCHED_FIFO for its control thread alone, within what the unit allows
    assert 0 < args.rt_priority <= int(svc["LimitRTPRIO"][0])
    assert args.cpu == 3  # the control thread on the Pi 5's last core (the worker on the others)
    # idle CPUs poll while it flies (PM QoS), and the unit lets it open the device
    assert args.cpu_latency_us == 0 and "/dev/cpu_dma_latency rw" in svc["DeviceAllow"]


def test_a_negative_cpu_latency_is_refused_by_the_command_line(capsys):
    import pytest

    with pytest.raises(SystemExit) as exc:
        build_parser().parse_args(["fly", "--campaign", "c", "--log-dir", "d", "--cpu-latency-us", "-1"])
    assert exc.value.code == 2 and "microseconds >= 0" in capsys.readouterr().err


def test_unit_gives_the_compile_cache_a_writable_directory():
    """ProtectHome hides ~/.cache: the unit's CacheDirectory is where DSAM_CACHE_DIR points."""
    svc = _unit()["Service"]
    (cache,) = svc["CacheDirectory"]
    env = dict(e.split("=", 1) for e in svc["Environment"])
    assert env["DSAM_CACHE_DIR"] == f"/var/cache/{cache}"
