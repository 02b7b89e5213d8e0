"""One SITL + companion loopback flight flown by an outside ground station while attackers run.

Used by the adversarial tests (short) and by ``tools/fuzz_ports.py`` / ``tools/soak.py`` (long):
both processes start on free ports (``loopback.isolated_params``), the ground station is the
loopback's :class:`~experiments.loopback.Operator` and records every heartbeat and
status text it receives with its arrival time. :meth:`AttackedFlight.fly` flies the nominal
flight (arm, take-off, [hover], trajectory, land) and calls ``on_ready`` once the companion is
READY, before the arm, so that whatever it starts (attackers) runs through the whole flight.
Every wait is bounded; :meth:`AttackedFlight.close` stops both processes whatever happened.
"""

from __future__ import annotations

import math
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.link import load_link
from dsam_companion.config.mocap import load_mocap
from dsam_companion.io.log import read_structured_log
from dsam_companion.runtime.statemachine import State

from .loopback import Operator, _start_pose, isolated_params

NOMINAL = [State.ARMED, State.TAKEOFF, State.HOVER, State.TRAJECTORY, State.HOVER, State.LAND]
BEFORE_ARM = [State.BOOT, State.SENSORS_ALIVE, State.READY]
DEADLINE_S = 0.002  # a tick later than this (frame arrival -> command) is a deadline miss


def collapse(states) -> list:
    """Consecutive repeats removed."""
    out = []
    for s in states:
        if not out or out[-1] is not s:
            out.append(s)
    return out


def is_nominal_sequence(states: list) -> bool:
    """BOOT/SENSORS_ALIVE/READY in order (any of them may be missed), then exactly ARMED,
    TAKEOFF, HOVER, TRAJECTORY, HOVER, LAND, [TOUCHDOWN], DISARMED."""
    seq = collapse(states)
    if State.ARMED not in seq:
        return False
    k = seq.index(State.ARMED)
    before, after = seq[:k], seq[k:]
    order = [BEFORE_ARM.index(s) if s in BEFORE_ARM else -1 for s in before]
    if -1 in order or order != sorted(order):
        return False
    touchdown = getattr(State, "TOUCHDOWN", None)
    tail = [s for s in after[len(NOMINAL) :] if s is not touchdown]
    return after[: len(NOMINAL)] == NOMINAL and tail == [State.DISARMED]


@dataclass
class FlightResult:
    completed: bool = False
    error: str | None = None
    companion_rc: int | None = None
    sitl_rc: int | None = None
    alive_to_the_end: bool = False  # the SITL running to the end, the companion until it landed
    states: list = field(default_factory=list)  # collapsed, from the heartbeats
    heartbeat_times_s: list[float] = field(default_factory=list)
    texts: list[tuple[float, str]] = field(default_factory=list)
    t_ready_s: float = math.nan
    t_arm_s: float = math.nan
    t_end_s: float = math.nan  # DISARMED seen (or the failure)
    companion_tail: str = ""
    sitl_tail: str = ""

    @property
    def flight_s(self) -> float:
        return self.t_end_s - self.t_arm_s

    def heartbeats_in_flight(self) -> int:
        return sum(self.t_arm_s <= t <= self.t_end_s for t in self.heartbeat_times_s)

    def refusals(self, t0: float = -math.inf, t1: float = math.inf) -> list[str]:
        return [s for t, s in self.texts if t0 <= t <= t1 and s.lower().startswith("refused")]

    def accepted(self) -> list[str]:
        return [s for _, s in self.texts if s.lower().startswith("accepted")]


def tick_latency(out: Path) -> dict[str, float]:
    """The companion's tick latency from its log: median, p99 (ms), the fraction > 2 ms."""
    try:
        lat = read_structured_log(Path(out) / "companion")["tick"]["latency_s"]
    except (OSError, KeyError, ValueError) as exc:
        return {"error": str(exc)}  # type: ignore[dict-item]
    lat = lat[np.isfinite(lat)]
    if lat.size == 0:
        return {"ticks": 0, "median_ms": math.nan, "p99_ms": math.nan, "miss_fraction": math.nan}
    return {
        "ticks": int(lat.size),
        "median_ms": float(np.median(lat) * 1e3),
        "p99_ms": float(np.percentile(lat, 99) * 1e3),
        "miss_fraction": float(np.mean(lat > DEADLINE_S)),
    }


def _tail(path: Path, n: int = 2000) -> str:
    try:
        return path.read_text(errors="replace")[-n:]
    except OSError:
        return ""


class AttackedFlight:
    """Start the SITL and the companion on free ports under ``out`` (see the module doc).

    ``clock``: ``lockstep`` or ``realtime``. Ports (attack targets): :attr:`gcs_port` (the
    companion's ground-station endpoint), :attr:`fc_port` (the companion's FC-link socket),
    :attr:`sitl_port` (the SITL's), :attr:`zenoh_endpoints` / :attr:`mocap_key` (the mocap
    publisher the companion subscribes through)."""

    def __init__(
        self,
        out: str | Path,
        campaign: str = "sitl_eight_short",
        clock: str = "lockstep",
        *,
        rt_priority: int = 0,
        max_duration_s: float = 300.0,
        lockstep_timeout_s: float = 10.0,
    ):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.clock = clock
        camp_file, sitl_link, mocap_file, client = isolated_params(self.out, campaign)
        self.campaign = load_campaign(camp_file)
        self.client = client
        self.gcs_port = int(load_link(self.campaign.gcs_link).transport.udp_local.rsplit(":", 1)[1])
        fc = load_link(self.campaign.fc_link).transport
        self.fc_port = int(fc.udp_local.rsplit(":", 1)[1])
        self.sitl_port = int(fc.udp_remote.rsplit(":", 1)[1])
        mocap = load_mocap(mocap_file)
        self.zenoh_endpoints = list(mocap.publisher.listen_endpoints)
        self.mocap_key = mocap.key_expr
        x, y, z, yaw = _start_pose(self.campaign)
        py = sys.executable
        self._sitl_log = (self.out / "sitl.stderr").open("w")
        self._comp_log = (self.out / "companion.stdout").open("w")
        sitl_cmd = [
            py, "-m", "sitl.cli", "--clock", clock, "--vehicle", self.campaign.vehicle,
            f"--start={x},{y},{z},{yaw}", "--log-dir", str(self.out / "sitl"), "--quiet",
            "--link", sitl_link, "--mocap", mocap_file, "--rt-priority", str(rt_priority),
        ] + (["--lockstep-timeout", str(lockstep_timeout_s)] if clock == "lockstep" else [])  # fmt: skip
        comp_cmd = [
            py, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", camp_file,
            "--log-dir", str(self.out / "companion"), "--idle-exit", "20",
            "--max-duration", str(max_duration_s), "--rt-priority", str(rt_priority),
        ] + (["--lockstep"] if clock == "lockstep" else [])  # fmt: skip
        self.sitl = subprocess.Popen(sitl_cmd, stdout=self._sitl_log, stderr=subprocess.STDOUT)
        self.comp = subprocess.Popen(comp_cmd, stdout=self._comp_log, stderr=subprocess.STDOUT)
        self.op = Operator(client)
        self.result = FlightResult()

    def alive(self) -> bool:
        return self.comp.poll() is None and self.sitl.poll() is None

    def pids(self) -> tuple[int, int]:
        return self.comp.pid, self.sitl.pid

    def _need(self, states: set[State], timeout_s: float, what: str) -> None:
        if self.op.wait_for(states, timeout_s, self.alive) is None:
            dead = [n for n, p in (("companion", self.comp), ("SITL", self.sitl)) if p.poll() is not None]
            raise RuntimeError(
                f"{what}: not reached within {timeout_s:.0f} s (state {self.op.state}"
                + (f"; exited: {', '.join(dead)}" if dead else "")
                + ")"
            )

    def fly(
        self,
        on_ready: Callable[[], None] | None = None,
        *,
        hover_s: float = 1.0,
        on_hover: Callable[[], None] | None = None,
        trajectory: bool = True,
    ) -> FlightResult:
        """Fly: READY -> ``on_ready()`` -> arm, take-off, hover ``hover_s`` (``on_hover()`` first,
        if given, once hovering), the trajectory (unless ``trajectory`` is False), land, wait
        for DISARMED. Never raises for a failed flight: ``result.error`` says what failed."""
        r = self.result
        traj_s = self.campaign.trajectory.duration_s
        try:
            self._need({State.READY}, 90.0, "READY")
            r.t_ready_s = time.monotonic()
            if on_ready is not None:
                on_ready()
            r.t_arm_s = time.monotonic()
            self.op.send("arm")
            self._need({State.ARMED}, 15.0, "ARMED")
            self.op.send("takeoff")
            self._need({State.HOVER}, 60.0, "HOVER after take-off")
            if on_hover is not None:
                on_hover()
            end = time.monotonic() + hover_s
            while time.monotonic() < end and self.alive():
                self.op.poll()
                time.sleep(0.01)
            if trajectory:
                self.op.send("start")
                self._need({State.TRAJECTORY}, 15.0, "TRAJECTORY")
                self._need({State.HOVER}, traj_s * 20 + 60, "HOVER after the trajectory")
                time.sleep(0.5)
            self.op.send("land")
            got = self.op.wait_for({State.DISARMED}, 120.0, self.alive)
            if got is None:
                # it may disarm and exit between two heartbeats: a clean exit after LAND is a
                # completed flight (whether its heartbeat said DISARMED is in result.states),
                # whether or not the lockstep SITL has ended on the companion's silence since (a
                # SITL gone first would have left the companion in FC_FAILSAFE, not exiting 0)
                try:
                    rc = self.comp.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    rc = None
                landing = {State.LAND, getattr(State, "TOUCHDOWN", State.LAND)}
                if rc != 0 or self.op.state not in landing:
                    self._need({State.DISARMED}, 0.0, "DISARMED")
            r.alive_to_the_end = self.sitl.poll() is None
            r.completed = True
        except RuntimeError as exc:
            r.error = str(exc)
        finally:
            r.t_end_s = time.monotonic()
        return r

    def close(self) -> FlightResult:
        """Let the companion exit (it does after the disarm), stop the SITL (SIGINT: a clean
        exit, code 0), kill whatever does not stop; collect exit codes and output tails."""
        r = self.result
        try:
            end = time.monotonic() + 20.0
            while time.monotonic() < end and self.comp.poll() is None:
                self.op.poll()
                time.sleep(0.02)
        finally:
            self.op.close()
            for p in (self.comp, self.sitl):
                if p.poll() is None:
                    p.send_signal(signal.SIGINT)
            for p in (self.comp, self.sitl):
                try:
                    p.wait(timeout=20)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait(timeout=10)
            self._sitl_log.close()
            self._comp_log.close()
        r.companion_rc, r.sitl_rc = self.comp.returncode, self.sitl.returncode
        r.states = collapse(s for _, s in self.op.heartbeat_log)
        r.heartbeat_times_s = [t for t, _ in self.op.heartbeat_log]
        r.texts = list(self.op.text_log)
        r.companion_tail = _tail(self.out / "companion.stdout")
        r.sitl_tail = _tail(self.out / "sitl.stderr")
        return r
