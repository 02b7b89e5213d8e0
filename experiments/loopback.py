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
import select
import signal
import subprocess
import sys
import time
import warnings
from collections.abc import Callable
from pathlib import Path

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.vehicle import shown_warnings_env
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
    load_campaign(campaign)  # a bad name or file is refused before anything is created
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sitl_link, mocap_params, client = "sitl_udp", None, "gcs_client"
    if isolated:
        campaign, sitl_link, mocap_params, client = isolated_params(out, campaign)
    camp = load_campaign(campaign)
    cpus = sorted(os.sched_getaffinity(0))
    pinned = pin and len(cpus) >= 2
    sitl_cmd, comp_cmd = _commands(
        camp, campaign, out, clock, sitl_params, sitl_link, mocap_params, rt_priority,
        cpus if pinned else None, cpu_latency_us, live,
    )  # fmt: skip
    comp_kw = {"args": comp_cmd} if companion is None else companion(campaign)
    print(f"loopback: SITL ({clock}) and companion ({camp.scheme}) on 127.0.0.1; logs in {out}", flush=True)
    lockstep = clock == "lockstep"  # the SITL's operator barrier on its stdin and stdout
    barrier = {"stdin": subprocess.PIPE, "stdout": subprocess.PIPE} if lockstep else {}
    env = {**os.environ, **shown_warnings_env(camp.vehicle)}  # the vehicle's warnings: shown here, once
    sitl = subprocess.Popen(sitl_cmd + ["--operator-barrier"] * lockstep, env=env, **barrier)
    comp = subprocess.Popen(**{"env": env, **comp_kw}, stdout=subprocess.PIPE, text=True)
    if pinned:  # this driver (the operator) keeps off the control thread's CPU too, until
        pin_process(cpus[:-1])  # the flight ends (a caller may fly again: the full set back)
    op, t0 = Operator(client), time.monotonic()
    try:
        code = fly_mission(
            op, camp, lambda: comp.poll() is None and sitl.poll() is None, lambda: comp.poll() is not None,
            SimClock(sitl) if lockstep else None,
        )  # fmt: skip
    finally:
        if pinned:
            pin_process(cpus)
        op.close()
        comp_out = _stop(comp, sitl)  # a held SITL is stopped where it is held: the same end every run
    if not evaluate:
        return code
    try:
        with warnings.catch_warnings():  # the vehicle's warnings were shown at the start
            warnings.simplefilter("ignore", ParameterWarning)
            metrics = write_results(out, camp, _parse_timing(comp_out or ""), time.monotonic() - t0)
    except (OSError, KeyError, ValueError) as exc:
        print(f"loopback: could not evaluate the flight: {exc}", file=sys.stderr)
        return code or 1
    print(json.dumps(metrics, indent=2))
    return code


def _commands(
    camp,
    campaign,
    out,
    clock,
    sitl_params,
    sitl_link,
    mocap_params,
    rt_priority,
    pinned_cpus,
    cpu_latency_us,
    live,
) -> tuple[list[str], list[str]]:
    """The SITL's and the companion's command lines (``pinned_cpus``: the companion's control
    thread on the last, the SITL on the others)."""
    x, y, z, yaw = _start_pose(camp)
    sitl_cmd = [
        sys.executable, "-m", "sitl.cli", "--clock", clock, "--sitl", sitl_params, "--vehicle", camp.vehicle,
        f"--start={x},{y},{z},{yaw}", "--log-dir", str(out / "sitl"), "--quiet",
        "--link", sitl_link, "--mocap", mocap_params or camp.mocap, "--rt-priority", str(rt_priority),
    ] + (["--cpus", ",".join(str(c) for c in pinned_cpus[:-1])] if pinned_cpus else [])  # fmt: skip
    comp_cmd = [
        sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", campaign,
        "--log-dir", str(out / "companion"), "--idle-exit", "20", "--rt-priority", str(rt_priority),
    ] + (["--cpu", str(pinned_cpus[-1])] if pinned_cpus else []) + (["--lockstep"] if clock == "lockstep" else []) + (
        [] if cpu_latency_us is None else ["--cpu-latency-us", str(cpu_latency_us)]
    ) + ([] if live is None else ["--live", "--live-host", live[0], "--live-port", str(live[1])])  # fmt: skip
    return sitl_cmd, comp_cmd


def fly_mission(
    op: Operator, camp, alive: Callable[[], bool], exited: Callable[[], bool], clock: SimClock | None = None
) -> int:
    """The operator's part: arm when READY, take off, start the trajectory 1 s into the hover,
    land 0.5 s after it is done, wait for the disarm (or the companion's exit after it). With
    ``clock`` (lockstep) every wait and pause is in simulated time and every command is given
    while the simulation is held, so it acts at the same tick in every run; without, on the
    wall clock. 0 when all of it happened, 1 (and why, on stderr) otherwise."""
    from .runner import Progress

    # progress over simulated time (the SITL's held time, or the companion's status): take-off,
    # hover and landing take about 15 s besides the trajectory; it ends at 100 % either way
    progress = Progress(camp.trajectory.duration_s + 15.0, "loopback", True)
    pace = _WallPace(op, alive, progress) if clock is None else _SimPace(op, alive, clock, progress)
    try:
        if clock is not None and not clock.start(alive):
            raise RuntimeError("the lockstep SITL did not start with the companion")
        for states, timeout, cmd in (
            ({State.READY}, 60.0, "arm"),
            ({State.ARMED}, 10.0, "takeoff"),
            ({State.HOVER}, 60.0, None),
        ):
            if pace.wait_for(states, timeout) is None:
                raise RuntimeError(
                    f"the companion did not reach {[s.value for s in states]} (now {op.state})"
                )
            if cmd:
                pace.send(cmd)
        pace.sleep(1.0)
        pace.send("start")
        if pace.wait_for({State.TRAJECTORY}, 10.0) is None:
            raise RuntimeError("the trajectory did not start")
        print("loopback: flying the trajectory", flush=True)
        if pace.wait_for({State.HOVER}, camp.trajectory.duration_s * 20 + 60) is None:
            raise RuntimeError(f"the trajectory did not complete (state {op.state})")
        pace.sleep(0.5)
        pace.send("land")
        if pace.wait_for({State.DISARMED}, 120.0) is None and not exited():
            raise RuntimeError(f"the vehicle did not land (state {op.state})")
        print("loopback: landed and disarmed", flush=True)
        return 0
    except RuntimeError as exc:
        print(f"loopback: {exc}", file=sys.stderr, flush=True)
        return 1
    finally:
        progress.close(pace.t_s())


class SimClock:
    """The operator's side of the lockstep SITL's barrier (``dsam-sitl --operator-barrier``,
    :class:`sitl.server.OperatorBarrier`): ``advance(dt)`` lets the simulation run ``dt``
    simulated seconds and returns once it is held again; ``t_s`` is the time it is held at.
    The SITL's stdin and stdout are the barrier's pipes."""

    STEP_S = 0.05  # the operator looks at the companion every 50 ms of simulated time

    def __init__(self, sitl: subprocess.Popen, wall_timeout_s: float = 120.0):
        self._sitl = sitl
        self._timeout_s = wall_timeout_s
        self._buf = b""
        self.t_s = math.nan

    def _held(self, alive: Callable[[], bool]) -> bool:
        """Read up to the SITL's next ``held`` line; False if it ended or ``alive()`` failed."""
        fd = self._sitl.stdout.fileno()
        end = time.monotonic() + self._timeout_s
        while b"\n" not in self._buf:
            if not alive() or time.monotonic() > end:
                return False
            if select.select([fd], [], [], 0.1)[0]:
                chunk = os.read(fd, 4096)
                if not chunk:
                    return False
                self._buf += chunk
        line, self._buf = self._buf.split(b"\n", 1)
        word, _, value = line.decode(errors="replace").partition(" ")
        if word != "held":
            return self._held(alive)
        self.t_s = int(value) * 1e-6
        return True

    def start(self, alive: Callable[[], bool]) -> bool:
        """Wait for the first hold (after the SITL's handshake with the companion, at t = 0)."""
        return self._held(alive)

    def advance(self, alive: Callable[[], bool], dt_s: float = STEP_S) -> bool:
        try:
            self._sitl.stdin.write(f"run {round(self.t_s * 1e6) + round(dt_s * 1e6)}\n".encode())
            self._sitl.stdin.flush()
        except (BrokenPipeError, ValueError):
            return False
        return self._held(alive)


class _WallPace:
    """The operator's waits and commands on the wall clock (real time)."""

    def __init__(self, op: Operator, alive: Callable[[], bool], progress):
        self.op, self.alive, self.progress = op, alive, progress

    def t_s(self) -> float:
        return max(self.op.sim_s, 0.0)

    def wait_for(self, states: set[State], timeout_s: float) -> State | None:
        end = time.monotonic() + timeout_s
        while True:
            left = end - time.monotonic()
            st = self.op.wait_for(states, min(0.5, max(left, 0.0)), self.alive)
            self.progress.update(self.t_s())
            if st is not None or left <= 0 or not self.alive():
                return st

    def sleep(self, s: float) -> None:
        time.sleep(s)

    def send(self, name: str) -> None:
        self.op.send(name)


class _SimPace:
    """The operator's waits and commands in simulated time (lockstep): the companion's state is
    read while the simulation is held, every ``SimClock.STEP_S`` (every wait looks again after
    one more step: no command is given in the instant of the previous one, so each state lasts
    at least one look); a command is sent while it is held and acknowledged before it runs on."""

    def __init__(self, op: Operator, alive: Callable[[], bool], clock: SimClock, progress):
        self.op, self.alive, self.clock, self.progress = op, alive, clock, progress

    def t_s(self) -> float:
        return self.clock.t_s if self.clock.t_s == self.clock.t_s else 0.0  # NaN before the start

    def _advance(self, dt_s: float = SimClock.STEP_S) -> bool:
        ok = self.clock.advance(self.alive, dt_s)
        self.op.poll()  # what the companion said meanwhile (nothing queues up in front of an ACK)
        self.progress.update(self.clock.t_s)
        return ok

    def wait_for(self, states: set[State], timeout_s: float) -> State | None:
        end_s = self.clock.t_s + timeout_s
        while self._advance():  # the operator's next look: it reacts one look after a command
            if self.op.state in states:
                return self.op.state
            if self.clock.t_s >= end_s:
                return None
        return None

    def sleep(self, s: float) -> None:
        end_s = self.clock.t_s + s
        while self.clock.t_s < end_s - 1e-9:
            if not self._advance(min(SimClock.STEP_S, end_s - self.clock.t_s)):
                return

    def send(self, name: str) -> None:
        """The command, acknowledged (accepted or refused) while the simulation is held; asked
        again if no ACK came (an accepted command asked again is refused: it acts once)."""
        for _ in range(3):
            ok, text = self.op.command(name, timeout_s=5.0)
            if ok or not text.startswith("no answer"):
                return
        st = self.op.link.stats
        raise RuntimeError(
            f"{name}: {text} (ground-station link: {st.parser}, shed {st.shed_datagrams}, "
            f"foreign address {st.foreign_address}, foreign source {st.foreign_source})"
        )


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
    if sitl.stdin is not None:  # the operator barrier's pipe
        try:
            sitl.stdin.close()
        except BrokenPipeError:
            pass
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
    """Align the SITL's truth with the companion's ticks, compute metrics, write record and plots
    (:func:`experiments.review.evaluate_flight`, which ``dsam-companion review`` uses too); the
    companion's own timing summary joins the metrics as ``tick_*``."""
    from .review import evaluate_flight

    return evaluate_flight(
        out,
        camp,
        out / "companion",
        out / "sitl",
        extra={f"tick_{k}": v for k, v in timing.items()},
        wall_s=wall_s,
    )
