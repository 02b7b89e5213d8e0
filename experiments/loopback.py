"""The main job: a complete SITL loopback flight.

Two processes on loopback, exactly as on the vehicle: ``dsam-sitl`` (plant + flight-controller
emulator on MAVLink/UDP, mocap on Zenoh in peer mode without a router) and ``dsam-companion
fly``. This launcher is the operator: over the companion's ground-station link it arms, takes
off, starts the trajectory when hovering, lands when the trajectory is done, and waits for the
disarm. Then it stops the SITL and writes into ``out_dir``:

- ``companion/flight.tlog`` and ``sitl/flight.tlog``: every MAVLink frame (``mavlogdump.py
  --dialect dsam``), ``companion/structured/`` and ``sitl/structured/`` (numpy channels);
- ``record.npz``: the flight record (truth from the SITL beside the companion's references);
- ``metrics.json``: the experiment metrics over the trajectory phase (definitions in
  :mod:`experiments.metrics`) plus the tick latency and deadline misses;
- ``figures/*.png``: the thesis-style plots.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from dsam_companion.config.campaign import load_campaign
from dsam_companion.io.log import read_structured_log
from dsam_companion.runtime.gcs import GroundStation
from dsam_companion.runtime.statemachine import State
from dsam_companion.sched import pin_process

# the loopback's operator is the project's ground station
Operator = GroundStation


def _start_pose(campaign) -> tuple[float, float, float, float]:
    from dsam_companion.runtime.companion import build_core

    core = build_core(campaign)
    x = core.mission.ground_state()
    w, qx, qy, qz = x[6:10]
    yaw = math.atan2(2 * (w * qz + qx * qy), 1 - 2 * (qy * qy + qz * qz))
    return float(x[0]), float(x[1]), float(x[2]), yaw


def _free_port(kind: int) -> int:
    import socket

    with socket.socket(socket.AF_INET, kind) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def isolated_params(out: Path, campaign: str) -> tuple[str, str, str, str]:
    """Parameter overlays (``extends``) that move every endpoint of this loopback to free ports,
    so several loopbacks (tests in parallel) never share a socket. Returns the campaign, SITL
    link, mocap and GCS-client files."""
    import socket

    from dsam_companion.config.search import params_dir, resolve_param_file

    d = out / "params"
    d.mkdir(parents=True, exist_ok=True)
    fc_c, fc_s, gcs = (_free_port(socket.SOCK_DGRAM) for _ in range(3))
    zen = _free_port(socket.SOCK_STREAM)
    camp_src = resolve_param_file("campaigns", campaign).resolve()
    links = params_dir().resolve() / "link"
    mocap = params_dir().resolve() / "mocap" / "default.toml"

    def write(name: str, text: str) -> str:
        (d / name).write_text(text)
        return str(d / name)

    comp_link = write(
        "companion_link.toml",
        f'extends = "{links / "companion_udp.toml"}"\n[transport]\n'
        f'udp_local = "127.0.0.1:{fc_c}"\nudp_remote = "127.0.0.1:{fc_s}"\n',
    )
    sitl_link = write(
        "sitl_link.toml",
        f'extends = "{links / "sitl_udp.toml"}"\n[transport]\n'
        f'udp_local = "127.0.0.1:{fc_s}"\nudp_remote = "127.0.0.1:{fc_c}"\n',
    )
    gcs_link = write(
        "gcs_link.toml",
        f'extends = "{links / "companion_gcs.toml"}"\n[transport]\nudp_local = "127.0.0.1:{gcs}"\n',
    )
    client = write(
        "gcs_client.toml",
        f'extends = "{links / "gcs_client.toml"}"\n[transport]\nudp_remote = "127.0.0.1:{gcs}"\n',
    )
    mocap_file = write(
        "mocap.toml",
        f'extends = "{mocap}"\n[publisher]\nlisten_endpoints = ["tcp/127.0.0.1:{zen}"]\n'
        f'[subscriber]\nconnect_endpoints = ["tcp/127.0.0.1:{zen}"]\n',
    )
    camp_file = write(
        "campaign.toml",
        f'extends = "{camp_src}"\nfc_link = "{comp_link}"\ngcs_link = "{gcs_link}"\nmocap = "{mocap_file}"\n',
    )
    return camp_file, sitl_link, mocap_file, client


def run_loopback(
    *,
    out_dir: str,
    campaign: str = "sitl_eight",
    clock: str = "lockstep",
    sitl_params: str = "ground",
    isolated: bool = False,
    rt_priority: int = 0,
    pin: bool = False,
    cpu_latency_us: int | None = None,
    companion: Callable[[str], dict] | None = None,
    evaluate: bool = True,
    live: tuple[str, int] | None = None,
) -> int:
    """Fly the campaign in loopback (see the module doc). ``isolated``: every endpoint on a free
    port (parameter overlays in ``out_dir/params``) instead of the parameter files' ports.
    ``rt_priority`` > 0: the companion's control loop and the SITL's emulator loop run SCHED_FIFO
    at that priority (as the service runs the companion; the SITL stands in for the flight
    controller's own processor). ``pin``: the companion's control thread alone on the highest
    CPU this process may use, the SITL and the companion's NMPC worker on the others (needs two
    or more CPUs; ignored otherwise). ``cpu_latency_us``: the companion's PM QoS request
    (``fly --cpu-latency-us``; it applies to every CPU, the SITL's too).
    ``companion(campaign_file)``: how to start the companion instead (``subprocess.Popen``
    keyword arguments with ``args``; e.g. an installed service's ``ExecStart``), ``evaluate``:
    write the record, metrics and plots (needs the companion's logs in ``out_dir/companion``).
    ``live``: (host, port) of the companion's live view (``fly --live``).
    Returns 0 when the flight was flown to the disarm."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sitl_link, mocap_params, client = "sitl_udp", None, "gcs_client"
    if isolated:
        campaign, sitl_link, mocap_params, client = isolated_params(out, campaign)
    camp = load_campaign(campaign)
    x, y, z, yaw = _start_pose(camp)
    cpus = sorted(os.sched_getaffinity(0))
    pinned = pin and len(cpus) >= 2
    sitl_cmd = [
        sys.executable, "-m", "sitl.cli", "--clock", clock, "--sitl", sitl_params, "--vehicle", camp.vehicle,
        f"--start={x},{y},{z},{yaw}", "--log-dir", str(out / "sitl"), "--quiet",
        "--link", sitl_link, "--mocap", mocap_params or camp.mocap, "--rt-priority", str(rt_priority),
    ] + (["--cpus", ",".join(str(c) for c in cpus[:-1])] if pinned else [])  # fmt: skip
    if companion is None:
        comp_cmd = [
            sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", campaign,
            "--log-dir", str(out / "companion"), "--idle-exit", "20", "--rt-priority", str(rt_priority),
        ] + (["--cpu", str(cpus[-1])] if pinned else []) + (["--lockstep"] if clock == "lockstep" else []) + (
            [] if cpu_latency_us is None else ["--cpu-latency-us", str(cpu_latency_us)]
        ) + ([] if live is None else ["--live", "--live-host", live[0], "--live-port", str(live[1])])  # fmt: skip
        comp_kw = {"args": comp_cmd}
    else:
        comp_kw = companion(campaign)
    print(f"loopback: SITL ({clock}) and companion ({camp.scheme}) on 127.0.0.1; logs in {out}", flush=True)
    sitl = subprocess.Popen(sitl_cmd, env=dict(os.environ))
    comp = subprocess.Popen(**{"env": dict(os.environ), **comp_kw}, stdout=subprocess.PIPE, text=True)
    if pinned:  # this driver (the operator) keeps off the control thread's CPU too, until
        pin_process(cpus[:-1])  # the flight ends (a caller may fly again: the full set back)
    op = Operator(client)
    t0 = time.monotonic()
    try:
        code = fly_mission(
            op, camp, lambda: comp.poll() is None and sitl.poll() is None, lambda: comp.poll() is not None
        )
    finally:
        if pinned:
            pin_process(cpus)
        op.close()
        comp_out = _stop(comp, sitl)
    if not evaluate:
        return code
    try:
        metrics = write_results(out, camp, _parse_timing(comp_out or ""), time.monotonic() - t0)
    except (OSError, KeyError, ValueError) as exc:
        print(f"loopback: could not evaluate the flight: {exc}", file=sys.stderr)
        return code or 1
    print(json.dumps(metrics, indent=2))
    return code


def fly_mission(op: Operator, camp, alive: Callable[[], bool], exited: Callable[[], bool]) -> int:
    """The operator's part: arm when READY, take off, start the trajectory in hover, land when it
    is done, wait for the disarm (or the companion's exit after it). 0 when all of it happened,
    1 (and why, on stderr) otherwise."""
    try:
        for states, timeout, cmd in (
            ({State.READY}, 60.0, "arm"),
            ({State.ARMED}, 10.0, "takeoff"),
            ({State.HOVER}, 60.0, None),
        ):
            if op.wait_for(states, timeout, alive) is None:
                raise RuntimeError(
                    f"the companion did not reach {[s.value for s in states]} (now {op.state})"
                )
            if cmd:
                op.send(cmd)
        time.sleep(1.0)
        op.send("start")
        if op.wait_for({State.TRAJECTORY}, 10.0, alive) is None:
            raise RuntimeError("the trajectory did not start")
        print("loopback: flying the trajectory", flush=True)
        if op.wait_for({State.HOVER}, camp.trajectory.duration_s * 20 + 60, alive) is None:
            raise RuntimeError(f"the trajectory did not complete (state {op.state})")
        time.sleep(0.5)
        op.send("land")
        if op.wait_for({State.DISARMED}, 120.0, alive) is None and not exited():
            raise RuntimeError(f"the vehicle did not land (state {op.state})")
        print("loopback: landed and disarmed", flush=True)
        return 0
    except RuntimeError as exc:
        print(f"loopback: {exc}", file=sys.stderr, flush=True)
        return 1


def _stop(comp: subprocess.Popen, sitl: subprocess.Popen) -> str:
    """Wait for the companion (it exits after the disarm), then stop the SITL; the companion's
    standard output."""
    try:
        comp_out, _ = comp.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        comp.send_signal(signal.SIGINT)
        comp_out, _ = comp.communicate(timeout=10)
    if sitl.poll() is None:
        sitl.send_signal(signal.SIGINT)
        try:
            sitl.wait(timeout=20)
        except subprocess.TimeoutExpired:
            sitl.kill()
    return comp_out or ""


def _parse_timing(text: str) -> dict:
    out = {}
    for line in text.splitlines():
        for tok in line.split():
            if "=" in tok:
                k, v = tok.split("=", 1)
                try:
                    out[k] = float(v)
                except ValueError:
                    pass
    return out


def write_results(out: Path, camp, timing: dict, wall_s: float) -> dict:
    """Align the SITL's truth with the companion's ticks, compute metrics, write record and plots."""
    from dsam_companion.config.vehicle import load_vehicle
    from dsam_companion.model import DSAMModel
    from dsam_companion.runtime.companion import STATE_CODE

    from .metrics import compute_metrics, jsonable
    from .plots import plot_all

    vehicle = load_vehicle(camp.vehicle)
    model = DSAMModel(vehicle)
    truth = read_structured_log(out / "sitl")["truth"]
    tick = read_structured_log(out / "companion")["tick"]
    t = tick["t_fc_s"]
    tt = truth["t_s"]
    q = np.column_stack([np.interp(t, tt, truth["q"][:, i]) for i in range(9)])
    q[:, 3:7] /= np.linalg.norm(q[:, 3:7], axis=1, keepdims=True)
    p_e = np.empty((len(t), 3))
    n_e = np.empty((len(t), 3))
    for k in range(len(t)):
        p, R = model.ee_pose(q[k])
        p_e[k], n_e[k] = p, R[:, 0]

    def interp(name, width):
        return np.column_stack([np.interp(t, tt, truth[name][:, i]) for i in range(width)])

    record = {
        "t_s": t,
        "p_b_world_m": q[:, 0:3],
        "q_IB_wxyz": q[:, 3:7],
        "eta_rad": q[:, 7:9],
        "p_e_world_m": p_e,
        "n_e_world": n_e,
        "p_e_ref_world_m": tick["p_e_ref_world_m"],
        "n_e_ref_world": tick["n_e_ref_world"],
        "f_n_ref_n": tick["f_n_ref_n"],
        "contact_indicator_ref": tick["contact_indicator_ref"],
        "f_normal_world_n": interp("contact_normal_force_world_n", 3),
        "f_friction_world_n": interp("contact_friction_force_world_n", 3),
        "f_disturbance_world_n": interp("disturbance_force_world_n", 3),
        "rotor_cmd_rad_s": tick["rotor_cmd_rad_s"],
        "rotor_speed_rad_s": interp("rotor_speed_rad_s", 4),
        "joint_cmd_rad": tick["joint_cmd_rad"],
        "nmpc_ok": tick["nmpc_ok"],
        "f_ext_est_world_n": tick["f_ext_est_world_n"],
        "state": tick["state"],
    }
    np.savez_compressed(out / "record.npz", **record)
    traj = tick["state"] == float(STATE_CODE[State.TRAJECTORY])
    if not np.any(traj):
        raise ValueError("the flight has no trajectory phase")
    sel = {k: v[traj] for k, v in record.items()}

    m = compute_metrics(
        sel,
        speed_min_rad_s=vehicle.rotors.speed_min_rad_s,
        speed_max_rad_s=vehicle.rotors.speed_max_rad_s,
        wall_time_s=wall_s,
    )
    m = {"campaign": camp.name, "scheme": camp.scheme, **m, **{f"tick_{k}": v for k, v in timing.items()}}
    m["sim_time_s"] = float(t[-1] - t[0])
    m = jsonable(m)
    (out / "metrics.json").write_text(json.dumps(m, indent=2) + "\n")
    plot_all([(camp.scheme, record)], out / "figures", speed_max_rad_s=vehicle.rotors.speed_max_rad_s)
    return m
