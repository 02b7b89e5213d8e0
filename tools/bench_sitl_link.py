"""Benchmark of the dsam-sitl process: the flight-controller emulator in-process, a lockstep run
with the fake companion (sitl.fake_companion) over MAVLink/UDP and Zenoh, and real-time pacing.

    .venv/bin/python tools/bench_sitl_link.py [--duration 5] [--skip-realtime] [--skip-lockstep]

Scenarios:
  in_process   plant + FlightController + SitlServer bookkeeping (logs on, no sockets), on the
               floor and hovering: wall time per physics step (median/p95 over 2 ms frames)
  lockstep     dsam-sitl --clock lockstep as a subprocess, the fake companion (altitude hold on
               the mocap height) in this process: simulated seconds per wall second, the SITL's
               wait for each LS_ACK (frame sent -> ack in: companion + both UDP hops) and the
               companion's tick (frame in -> LS_ACK out)
  realtime     dsam-sitl --clock realtime alone: lateness of each physics step behind its
               wall-clock due time, slips, and the SITL's CPU use (of one core)

The machine is shared: run it a few times; the medians are the figures to quote.
"""

from __future__ import annotations

import argparse
import json
import resource
import socket
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from dsam_companion.config.core import ParameterWarning  # noqa: E402
from dsam_companion.config.link import load_link  # noqa: E402
from dsam_companion.config.mocap import load_mocap  # noqa: E402
from dsam_companion.config.search import params_dir  # noqa: E402
from dsam_companion.config.sitl import load_sitl  # noqa: E402
from dsam_companion.config.vehicle import load_vehicle  # noqa: E402


def _vehicle():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle("sim_nominal")


def _pct(a) -> str:
    a = np.asarray(a, dtype=float)
    return f"median {np.median(a):8.3f}  p95 {np.percentile(a, 95):8.3f}  p99 {np.percentile(a, 99):8.3f}  max {a.max():8.3f}"


def in_process(duration_s: float) -> None:
    from dsam_companion.io.log import FlightLog
    from dsam_companion.io.mavlink import MavlinkLink
    from sitl.autopilot import FlightController
    from sitl.plant import Plant
    from sitl.server import ServerOptions, SitlServer

    class NullTransport:
        def read(self):
            return b""

        def write(self, data):
            return True

        def fileno(self):
            return 0

        def close(self):
            pass

    for label, air in (("floor", False), ("hover", True)):
        plant = Plant(_vehicle(), load_sitl("ground"), seed=1)
        if air:
            q = plant.ground_rest_pose()
            q[2] = 1.0
            w = plant.hover_rotor_speeds(q)
            plant.reset(q, omega_rotor0=w)
        else:
            plant.reset(plant.ground_rest_pose(), omega_rotor0=np.zeros(4))
        fc = FlightController(plant)
        if air:
            fc.arm_in_flight(w)
            fc._t_fresh = float("inf")  # no companion here: keep the command timeout from firing
        with tempfile.TemporaryDirectory() as d:
            log = FlightLog(d)
            link = MavlinkLink(
                load_link("sitl_udp"),
                NullTransport(),
                clock_ns=lambda plant=plant: round(plant.t_s * 1e9),
                tlog=log.tlog,
            )
            srv = SitlServer(plant, fc, link, None, log, ServerOptions(clock="lockstep"))
            n = round(duration_s / (2 * plant.h))
            per = np.empty(n)
            for k in range(n):
                t0 = time.perf_counter()
                srv._step()
                srv._step()
                per[k] = (time.perf_counter() - t0) / 2
            log.close()
        us = per * 1e6
        print(
            f"in_process {label:6s} us per physics step: {_pct(us)}   (RTF from median {plant.h / np.median(per):.1f}x)"
        )


def _free_port(kind=socket.SOCK_DGRAM) -> int:
    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _files(tmp: Path) -> tuple[Path, Path, Path]:
    p_fc, p_comp, p_z = _free_port(), _free_port(), _free_port(socket.SOCK_STREAM)
    pd = params_dir()
    a = tmp / "sitl.toml"
    a.write_text(
        f'extends = "{pd / "link/sitl_udp.toml"}"\nname = "b"\ndescription = "b"\n'
        f'[transport]\nudp_local = "127.0.0.1:{p_fc}"\nudp_remote = "127.0.0.1:{p_comp}"\n'
    )
    b = tmp / "comp.toml"
    b.write_text(
        f'extends = "{pd / "link/companion_udp.toml"}"\nname = "b"\ndescription = "b"\n'
        f'[transport]\nudp_local = "127.0.0.1:{p_comp}"\nudp_remote = "127.0.0.1:{p_fc}"\n'
    )
    m = tmp / "mocap.toml"
    ep = f"tcp/127.0.0.1:{p_z}"
    m.write_text(
        f'extends = "{pd / "mocap/default.toml"}"\nname = "b"\ndescription = "b"\n'
        f'[publisher]\nlisten_endpoints = ["{ep}"]\n[subscriber]\nconnect_endpoints = ["{ep}"]\n'
    )
    return a, b, m


def _sitl(tmp: Path, link: Path, mocap: Path, *args: str) -> subprocess.Popen:
    cmd = [sys.executable, "-m", "sitl.cli", "--link", str(link), "--mocap", str(mocap), "--quiet"]
    return subprocess.Popen([*cmd, "--log-dir", str(tmp / "run"), *args], cwd=REPO)


def lockstep(duration_s: float) -> None:
    from sitl.fake_companion import FakeCompanion
    from sitl.plant import Plant

    p = Plant(_vehicle(), load_sitl("ground"))
    w_hover = p.hover_rotor_speeds(p.ground_rest_pose())
    st = {"z": None}

    def policy(t, s, m):
        if t < 0.2:
            return np.zeros(4), None
        if m is not None:
            st["z"] = m.p_world_m[2]
        e = 0.5 - (st["z"] if st["z"] is not None else 0.0)
        return w_hover * np.sqrt(np.clip(1.0 + 0.2 * e, 0.7, 1.3)), [0.0, 0.0]

    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        a, b, m = _files(tmp)
        proc = _sitl(tmp, a, m, "--clock", "lockstep", "--duration", str(duration_s), "--start", "0,0,0.5,0")
        comp = FakeCompanion(load_link(b), load_mocap(m), policy, arm_at_s=None)
        try:
            log = comp.run(duration_s, idle_timeout_s=30)
        finally:
            comp.close()
        proc.wait(60)
        s = json.loads((tmp / "run" / "summary.json").read_text())
    aw = s["ack_wait_ms"]
    print(
        f"lockstep   {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.2f} s: {s['speed']:.2f}x real time, "
        f"{s['frames']} frames, {s['mocap_published']} mocap poses, failsafes {s['fc']['failsafes']}"
    )
    print(
        f"lockstep   SITL wait per frame for LS_ACK (ms): median {aw['median']:.3f}  p95 {aw['p95']:.3f}  p99 {aw['p99']:.3f}  max {aw['max']:.3f}"
    )
    print(
        f"lockstep   fake companion tick, frame in -> LS_ACK out (ms): {_pct(np.array(log.tick_wall_s) * 1e3)}"
    )
    frame_ms = s["wall_time_s"] / max(s["frames"], 1) * 1e3
    print(
        f"lockstep   wall per frame {frame_ms:.3f} ms, of which the SITL's own work {frame_ms - aw['median']:.3f} ms (wall - median ack wait)"
    )


def _realtime_run(duration_s: float, companion: bool = False) -> tuple[dict, float, object]:
    from sitl.fake_companion import FakeCompanion
    from sitl.plant import Plant

    log = None
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        a, b, m = _files(tmp)
        r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
        if companion:  # hovering, armed, the fake companion holding it on mocap height
            p = Plant(_vehicle(), load_sitl("ground"))
            w_hover = p.hover_rotor_speeds(p.ground_rest_pose())
            st = {"z": 0.5}

            def policy(t, s, mo):
                if mo is not None:
                    st["z"] = mo.p_world_m[2]
                return w_hover * np.sqrt(np.clip(1.0 + 0.2 * (0.5 - st["z"]), 0.7, 1.3)), None

            proc = _sitl(
                tmp, a, m, "--duration", str(duration_s), "--start", "0,0,0.5,0", "--wait-for-companion"
            )
            comp = FakeCompanion(load_link(b), load_mocap(m), policy, lockstep_mode=False, arm_at_s=None)
            try:
                log = comp.run(duration_s - 0.01, idle_timeout_s=30)
            finally:
                comp.close()
        else:
            proc = _sitl(tmp, a, m, "--duration", str(duration_s))
        proc.wait(60 + 2 * duration_s)
        r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
        s = json.loads((tmp / "run" / "summary.json").read_text())
    return s, (r1.ru_utime - r0.ru_utime) + (r1.ru_stime - r0.ru_stime), log


def realtime(duration_s: float) -> None:
    _, cpu_start, _ = _realtime_run(0.01)  # start-up and shutdown alone
    for label, comp in (("disarmed", False), ("armed+companion", True)):
        s, cpu, log = _realtime_run(duration_s, comp)
        la = s["lateness_ms"]
        print(
            f"realtime   {label}: {s['sim_time_s']:.1f} s simulated in {s['wall_time_s']:.2f} s ({s['speed']:.3f}x), "
            f"slips {s['slips']}, failsafes {s['fc']['failsafes']}; frame lateness (ms): median {la['median']:.3f}  "
            f"p95 {la['p95']:.3f}  p99 {la['p99']:.3f}  max {la['max']:.3f}"
        )
        run_cpu = cpu - cpu_start
        print(
            f"realtime   {label}: SITL CPU while running {run_cpu:.2f} s in {s['wall_time_s']:.2f} s = "
            f"{100 * run_cpu / s['wall_time_s']:.0f} % of one core (start-up/shutdown {cpu_start:.2f} s CPU subtracted)"
        )
        if log is not None:
            print(
                f"realtime   {label}: rotor commands applied {s['fc']['rotor_cmds_applied']} of {s['frames']} frames, "
                f"stale {s['fc']['rotor_cmds_stale']}; fake companion tick (ms): {_pct(np.array(log.tick_wall_s) * 1e3)}"
            )


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=5.0, help="simulated seconds per scenario")
    ap.add_argument("--skip-lockstep", action="store_true")
    ap.add_argument("--skip-realtime", action="store_true")
    ap.add_argument("--skip-in-process", action="store_true")
    args = ap.parse_args(argv)
    if not args.skip_in_process:
        in_process(args.duration)
    if not args.skip_lockstep:
        lockstep(args.duration)
    if not args.skip_realtime:
        realtime(args.duration)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
