"""Every failsafe's reaction time, measured from outside.

Real-time loopback flights, the SITL (``dsam-sitl --clock realtime``) and the companion
(``dsam-companion fly``, no lockstep) as two processes on free ports, and a ground station of our
own that records when each STATUSTEXT, heartbeat and DSAM_CONTROLLER_STATUS arrived (the
kernel's receive time of the datagram, on the unix clock). Causes:

- SITL faults (``[faults]`` and ``[[disturbances.force_pulses]]`` of the SITL's parameter file)
  happen at simulated times; a simulated time is mapped to the unix clock through the SITL's own
  tlog (each DSAM_SENSOR it sent: unix stamp beside ``sample_time_us``). The crash and the
  tracking error have their cause in the plant's truth (``read_structured_log(sitl)["truth"]``):
  the first truth sample with the body tilted beyond ``crash_tilt_deg``, the first with the base
  farther than ``max_tracking_error_m`` from where it hovered;
- companion faults (the campaign's ``[fault_injection]``) happen at a time after the operator's
  take-off command: the unix time this ground station sent it plus the offset;
- the operator abort and the SITL's SIGKILL: the unix time this process did it.

Reaction: the receive time of the first STATUSTEXT that announces it, minus the cause. The bound
is the time ``dsam_companion/runtime/statemachine.py`` states (see its module doc) plus what
lies between the cause and the companion that the statement does not count (the mocap's
latency, the sensor frame period, the take-off command's own loop iteration) and
:data:`OUTSIDE_S`, the outside measurement's own allowance (loopback UDP to the ground
station, the simulated-to-unix mapping).

    python tools/failsafe_times.py [--out DIR] [--flights 1,2,3] [--json FILE]

prints the table ``cause | reaction seen outside | stated bound | measured | ok`` (exit 1 when a
row is not ok or a flight failed). ``tests/runtime/test_failsafes_outside.py`` flies the same
flights and asserts the same bounds.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:  # run as a script from anywhere
    sys.path.insert(0, str(ROOT))

from dsam_companion.config.campaign import load_campaign  # noqa: E402
from dsam_companion.config.sitl import load_sitl, write_fault_overlay  # noqa: E402
from dsam_companion.io.log import iter_tlog, read_structured_log  # noqa: E402
from dsam_companion.io.mavlink import dialect  # noqa: E402
from dsam_companion.runtime.gcs import GroundStation  # noqa: E402
from dsam_companion.runtime.statemachine import State  # noqa: E402
from experiments.loopback import _start_pose, isolated_params  # noqa: E402

CAMPAIGN = "sitl_eight_short"
TICK_S = 0.002  # one DSAM_SENSOR frame period (500 Hz)
WATCH_S = 0.005  # the companion's loop waits at most this long for a datagram (Companion.run's
# select timeout): the failsafes on the clock and the ground-station commands are looked at
# at least this often
NMPC_PERIOD_S = 5 * TICK_S  # an NMPC step every 5th tick
OUTSIDE_S = 0.010  # the outside measurement's allowance: loopback UDP to this ground station,
# its poll, and the simulated -> unix mapping through the SITL's tlog (one frame period)
TAKEOFF_SIM_S = 9.0  # the take-off command goes at this simulated time: the SITL's fault times
# and the companion's (after the take-off) are then on one time line. READY comes at ~2.3 s on
# a quiet machine, ~4 s with both cores busy and at ~7 s in a loaded CI run: the margin is for that
# The tracking-error flight lowers failsafe.max_tracking_error_m from the campaigns' 0.5 m: no
# outside force pushes the vehicle hovering at 0.5 m that far without tipping it past the crash
# tilt first or putting it on the floor (measured: a 25 N, 0.12 s horizontal pulse tilted it
# 78 deg in 0.18 s while it had moved 0.35 m; a 14 N upward pulse, more than the weight, left
# the rotors nothing to steer with, 61 deg after 0.2 s; an 8 N, 0.6 s rectangular one tilted it
# past 60 deg 0.2 s in, 0.15 m off): the failsafe and its reaction are the same at any limit. The
# flight's 6 N smooth 1 s pulse moves it ~0.18 m at under 40 deg
TRACKING_LIMIT_M = 0.10
RT_PRIORITY = 10  # SCHED_FIFO where the user may (as test_link_loss.py); ignored otherwise


class Station(GroundStation):
    """The ground station (:class:`~dsam_companion.runtime.gcs.GroundStation`: receive times,
    chunked texts reassembled, the companion's FC clock from DSAM_CONTROLLER_STATUS) with the
    lookups the measurements need."""

    def first_transition(self, to: str, after: float = -math.inf, frm: str | None = None):
        for t, a, b, text in self.transitions():
            if b == to and t >= after and (frm is None or a == frm):
                return t, text
        return None

    def first_text(self, needle: str, after: float = -math.inf):
        for r in self.log:
            if r.kind == "text" and needle in r.value[1] and r.t_unix >= after:
                return r.t_unix, r.value[1]
        return None

    def first_flag(self, flag: int, after: float = -math.inf) -> float | None:
        for r in self.log:
            if r.kind == "status" and r.value[2] & flag and r.t_unix >= after:
                return r.t_unix
        return None


def sim_to_unix(sitl_dir: Path) -> tuple[np.ndarray, np.ndarray]:
    """(simulated s, unix s) of every DSAM_SENSOR the SITL sent, from its own tlog."""
    mav = dialect.MAVLink(None)
    sim, unix = [], []
    for t_us, frame in iter_tlog(Path(sitl_dir) / "flight.tlog"):
        if len(frame) < 10 or frame[0] != 0xFD or (frame[7] | frame[8] << 8 | frame[9] << 16) != 28402:
            continue
        try:
            m = mav.decode(bytearray(frame))
        except Exception:  # noqa: BLE001 - a torn frame
            continue
        sim.append(m.sample_time_us * 1e-6)
        unix.append(t_us * 1e-6)
    sim_a, unix_a = np.asarray(sim), np.asarray(unix)
    keep = np.concatenate(([True], np.diff(sim_a) > 0))  # the clock only goes forward
    return sim_a[keep], unix_a[keep]


@dataclass
class Row:
    cause: str
    reaction: str
    bound_s: float
    bound_why: str
    measured_s: float | None  # None: not seen

    @property
    def ok(self) -> bool:
        # the cause's own time is known to OUTSIDE_S (a companion fault: the take-off's send
        # time + the offset, the companion takes the command up to a loop iteration later)
        return self.measured_s is not None and -OUTSIDE_S <= self.measured_s <= self.bound_s


@dataclass
class FlightResult:
    name: str
    rows: list[Row] = field(default_factory=list)
    checks: dict[str, object] = field(default_factory=dict)  # outside facts the tests assert
    problems: list[str] = field(default_factory=list)


class Flight:
    """One real-time loopback flight with faults: SITL and companion processes on free ports,
    a :class:`Station` as the operator."""

    def __init__(
        self,
        out: Path,
        *,
        sitl_faults: dict | None = None,
        force_pulses: list[dict] | None = None,
        fault_injection: dict | None = None,
        campaign: dict | None = None,
        max_s: float = 90.0,
    ):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        camp, self.sitl_link, self.mocap_file, client = isolated_params(self.out, CAMPAIGN)
        sections = {**({"fault_injection": fault_injection} if fault_injection else {}), **(campaign or {})}
        if sections:
            lines = [f'extends = "{camp}"']
            for name, keys in sections.items():
                lines += [f"[{name}]"] + [f"{k} = {float(v)!r}" for k, v in keys.items()]
            camp_f = self.out / "params" / "campaign_faults.toml"
            camp_f.write_text("\n".join(lines) + "\n")
            camp = str(camp_f)
        self.campaign_file = camp
        self.campaign = load_campaign(camp)
        sitl_file = write_fault_overlay(
            self.out / "params" / "sitl_faults.toml", "ground", **(sitl_faults or {})
        )
        if force_pulses:
            text = sitl_file.read_text()
            for p in force_pulses:
                text += "\n[[disturbances.force_pulses]]\n" + "".join(
                    f"{k} = {json.dumps(v.tolist() if isinstance(v, np.ndarray) else v)}\n"
                    for k, v in p.items()
                )
            sitl_file.write_text(text)
        self.sitl_params = load_sitl(sitl_file)  # validated
        self.sitl_file = sitl_file
        self.sitl_dir, self.comp_dir = self.out / "sitl", self.out / "comp"
        self.client = client
        self.max_s = max_s
        self.sitl = self.comp = None
        self.station: Station | None = None
        self.t_kill: float | None = None

    def start(self) -> None:
        x, y, z, yaw = _start_pose(self.campaign)
        py = sys.executable
        env = dict(os.environ)
        self.sitl = subprocess.Popen(
            [py, "-m", "sitl.cli", "--clock", "realtime", "--sitl", str(self.sitl_file),
             "--vehicle", self.campaign.vehicle, "--link", self.sitl_link, "--mocap", self.mocap_file,
             f"--start={x},{y},{z},{yaw}", "--log-dir", str(self.sitl_dir), "--quiet",
             "--duration", str(self.max_s), "--rt-priority", str(RT_PRIORITY)],
            env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
        )  # fmt: skip
        self.comp = subprocess.Popen(
            [py, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", self.campaign_file,
             "--log-dir", str(self.comp_dir), "--max-duration", str(self.max_s),
             "--rt-priority", str(RT_PRIORITY)],
            env=env, cwd=ROOT, stdout=subprocess.DEVNULL,
        )  # fmt: skip
        self.station = Station(self.client)

    def alive(self) -> bool:
        return self.comp.poll() is None and (self.t_kill is not None or self.sitl.poll() is None)

    def wait_state(self, states: set[State], timeout_s: float) -> bool:
        st = self.station
        return st.pump(timeout_s, lambda: st.state in states, self.alive)

    def wait_sim(self, t_sim: float, timeout_s: float) -> bool:
        st = self.station
        return st.pump(timeout_s, lambda: st.sim_s >= t_sim, self.alive)

    def take_off(self) -> float:
        """READY -> arm -> take-off at simulated :data:`TAKEOFF_SIM_S` -> HOVER; returns the unix
        time the take-off was sent (the companion's fault injection counts from it)."""
        if not self.wait_state({State.READY}, 90.0):
            raise RuntimeError(f"the companion did not get READY (state {self.station.state})")
        self.station.send("arm")
        if not self.wait_state({State.ARMED}, 10.0):
            raise RuntimeError(f"not ARMED (state {self.station.state})")
        self.wait_sim(TAKEOFF_SIM_S, 30.0)
        if self.station.sim_s > TAKEOFF_SIM_S + 0.5:
            raise RuntimeError(
                f"armed only at {self.station.sim_s:.1f} s (take-off due at {TAKEOFF_SIM_S} s)"
            )
        self.takeoff_sim_s = self.station.sim_s
        t = self.station.send("takeoff")
        if not self.wait_state({State.HOVER}, 30.0):
            raise RuntimeError(f"no HOVER after take-off (state {self.station.state})")
        return t

    def kill_sitl(self) -> float:
        self.t_kill = time.time()
        self.sitl.send_signal(signal.SIGKILL)
        return self.t_kill

    def stop(self) -> None:
        for p in (self.comp, self.sitl):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in (self.comp, self.sitl):
            if p is None:
                continue
            try:
                p.wait(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(timeout=10)
        if self.station is not None:
            self.station.close()

    # -- after the flight -----------------------------------------------------------------------
    def injected_unix(self, t_takeoff_sent: float, after_s: float) -> float:
        """When a companion fault ``after_s`` after take-off happened, on the unix clock: the
        companion counts from its take-off on the FC's clock, which this ground station sees as
        the "-> takeoff" STATUSTEXT (sent in the loop iteration that applied the command);
        mapped to simulated time through the SITL's tlog, plus ``after_s``, and back. (The
        wall time the command was sent, plus ``after_s``, is off by however much the SITL's
        clock slipped against the wall clock in between.)"""
        hit = self.station.first_transition("takeoff", after=t_takeoff_sent - 0.5)
        if hit is None:
            return t_takeoff_sent + after_s
        sim, unix = self._map()
        return self.sim_unix(float(np.interp(hit[0], unix, sim)) + after_s)

    def sim_unix(self, t_sim: float) -> float:
        sim, unix = self._map()
        if not sim.size or not sim[0] <= t_sim <= sim[-1]:
            raise ValueError(f"simulated time {t_sim} s not in the SITL's tlog")
        return float(np.interp(t_sim, sim, unix))

    def _map(self):
        if not hasattr(self, "_map_cache"):
            self._map_cache = sim_to_unix(self.sitl_dir)
        return self._map_cache

    def logs(self) -> dict:
        return read_structured_log(self.sitl_dir)


def _tilt_deg(q_wxyz: np.ndarray) -> np.ndarray:
    qx, qy = q_wxyz[:, 1], q_wxyz[:, 2]
    return np.degrees(np.arccos(np.clip(1.0 - 2.0 * (qx * qx + qy * qy), -1.0, 1.0)))


def _fs(flight: Flight):
    return flight.campaign.failsafe


def _since(hit, t0: float) -> float | None:
    return None if hit is None else hit[0] - t0


def _hold_rows(res: FlightResult, f: Flight, t_out0: float, t_out1: float, *, lands: bool) -> None:
    """The rows of a mocap outage [t_out0, t_out1) (simulated s): HOLD, then HOVER when the poses
    return or (``lands``: longer than the hold timeout) LAND."""
    st, fs, mp = f.station, f.campaign.failsafe, f.sitl_params.mocap
    lat = mp.latency_s + 3 * mp.latency_jitter_std_s  # the last pose before the outage still flies
    u0, u1 = f.sim_unix(t_out0), f.sim_unix(t_out1)
    hold = st.first_transition("hold", after=u0 - 1.0)
    res.rows.append(Row(
        "mocap lost (outage starts)", "HOLD (STATUSTEXT)", fs.mocap_timeout_s + lat + WATCH_S + OUTSIDE_S,
        "mocap_timeout_s + mocap latency + watch period", _since(hold, u0)))  # fmt: skip
    res.checks["mocap_flag"] = st.first_flag(dialect.DSAM_FAILSAFE_FLAGS_MOCAP_LOST, after=u0) is not None
    if lands:
        land = st.first_transition("land", after=u0, frm="hold")
        res.rows.append(Row(
            f"mocap still lost {fs.hold_timeout_s:g} s into the hold", "LAND (STATUSTEXT)",
            fs.mocap_timeout_s + fs.hold_timeout_s + lat + 2 * WATCH_S + OUTSIDE_S,
            "from the outage: mocap_timeout_s + hold_timeout_s + mocap latency + 2 watch periods",
            _since(land, u0)))  # fmt: skip
        res.checks["hold_to_land_s"] = None if hold is None or land is None else land[0] - hold[0]
    else:
        back = st.first_transition("hover", after=u1 - 0.5, frm="hold")
        res.rows.append(Row(
            "mocap back (outage ends)", "HOVER (STATUSTEXT)", lat + 1 / mp.rate_hz + 2 * TICK_S + OUTSIDE_S,
            "mocap latency + one mocap period + 2 ticks", _since(back, u1)))  # fmt: skip


def _sitl_summary(f: Flight) -> dict:
    try:
        return json.loads((f.sitl_dir / "summary.json").read_text()).get("fc", {})
    except (OSError, ValueError):
        return {}


# ------------------------------------------------------------------------------------------------
# the flights. Simulated time starts when the companion's first heartbeat reaches the SITL; the
# companion is READY 2-7 s later; the take-off goes at TAKEOFF_SIM_S and the vehicle hovers ~3 s
# after it. Every fault is scheduled after that with margin, and the flight waits for it in hover.
# ------------------------------------------------------------------------------------------------
def flight_mocap_abort(out: Path, t_fault: float = TAKEOFF_SIM_S + 5.0) -> FlightResult:
    """A future-stamped pose (it must not blind the mocap failsafe), a 1 s mocap outage 0.5 s
    later (HOLD, then HOVER when it returns), then the operator's abort: LAND -> TOUCHDOWN ->
    DISARMED, the FC accepting the companion's disarm."""
    res = FlightResult("mocap loss and operator abort")
    t_out0, t_out1 = t_fault + 0.5, t_fault + 1.5
    f = Flight(out, sitl_faults={"mocap_future_stamp_at_s": t_fault, "mocap_outage_s": [t_out0, t_out1]})
    t_abort = None
    try:
        f.start()
        f.take_off()
        res.checks["hover_sim_s"] = f.station.sim_s
        if f.station.sim_s > t_fault - 0.5:
            raise RuntimeError(f"hovering only at {f.station.sim_s:.1f} s, the faults start at {t_fault} s")
        f.wait_sim(t_out1 + 1.0, 30.0)
        if f.station.state is not State.HOVER:
            raise RuntimeError(f"not back in HOVER after the outage (state {f.station.state})")
        t_abort = f.station.send("abort")
        f.station.pump(30.0, lambda: f.station.seen("disarmed"), f.alive)
        f.station.pump(0.5)
    except RuntimeError as exc:
        res.problems.append(str(exc))
    finally:
        f.stop()
    st = f.station
    try:
        _hold_rows(res, f, t_out0, t_out1, lands=False)
        m = read_structured_log(f.sitl_dir)["mocap"]
        res.checks["future_stamped_poses_sent"] = int(np.sum(m["t_capture_s"] - m["t_arrival_s"] > 100.0))
    except (OSError, KeyError, ValueError) as exc:
        res.problems.append(str(exc))
    if t_abort is not None:
        land = st.first_transition("land", after=t_abort)
        res.rows.append(Row(
            "operator abort (DO_FLIGHTTERMINATION sent)", "LAND (STATUSTEXT)",
            WATCH_S + TICK_S + OUTSIDE_S, "at the command: one loop iteration", _since(land, t_abort)))  # fmt: skip
        res.checks["after_abort"] = [b for t, _, b, _ in st.transitions() if t >= t_abort]
    try:
        fc = f.logs()["fc"]
        res.checks["fc_armed_last"] = float(fc["armed"][-1])
        res.checks["fc_failsafe_ever"] = bool(np.any(fc["failsafe"] > 0))
    except (OSError, KeyError, ValueError) as exc:
        res.problems.append(f"SITL log: {exc}")
    summary = _sitl_summary(f)
    res.checks["fc_disarms"] = summary.get("disarms")
    res.checks["fc_disarms_refused"] = summary.get("disarms_refused")
    return res


def flight_hold_land_nmpc_crash(
    out: Path,
    t_out0: float = TAKEOFF_SIM_S + 4.0,
    nmpc_after_s: float = 6.7,
    t_pulse: float = TAKEOFF_SIM_S + 7.4,
) -> FlightResult:
    """A 2.7 s mocap outage in hover: HOLD, LAND 2 s later; in the landing every NMPC step fails
    from ``nmpc_after_s`` after the take-off command (the fallbacks fly), then a 2 N m 0.1 s
    roll torque pulse flips the vehicle: CRASHED, the motors commanded to 0, the FC disarmed."""
    res = FlightResult("mocap hold timeout, NMPC failure, crash")
    t_out1 = t_out0 + 2.7
    f = Flight(
        out,
        sitl_faults={"mocap_outage_s": [t_out0, t_out1], "torque_pulse_body_nm": [2.0, 0.0, 0.0],
                     "torque_pulse_at_s": t_pulse, "torque_pulse_duration_s": 0.1},
        fault_injection={"nmpc_failure_after_takeoff_s": nmpc_after_s},
    )  # fmt: skip
    t_takeoff = None
    try:
        f.start()
        t_takeoff = f.take_off()
        res.checks["hover_sim_s"] = f.station.sim_s
        if f.station.sim_s > t_out0 - 0.5:
            raise RuntimeError(f"hovering only at {f.station.sim_s:.1f} s, the outage starts at {t_out0} s")
        f.wait_state({State.CRASHED}, t_pulse - f.station.sim_s + 10.0)
        f.station.pump(1.5)
    except RuntimeError as exc:
        res.problems.append(str(exc))
    finally:
        f.stop()
    st = f.station
    try:
        _hold_rows(res, f, t_out0, t_out1, lands=True)
    except ValueError as exc:
        res.problems.append(str(exc))
    if t_takeoff is not None:
        u = f.injected_unix(t_takeoff, nmpc_after_s)
        # its own text: a loaded machine's late plans are reported as "NMPC fallback: ... (late)"
        hit = st.first_text("(injected)", after=u - 0.5)
        res.rows.append(Row(
            f"NMPC failure (injected {nmpc_after_s:g} s after the take-off command)", "'NMPC fallback' STATUSTEXT",
            NMPC_PERIOD_S + 2 * TICK_S + WATCH_S + OUTSIDE_S,
            "the next NMPC step (5 ticks) + plan delay (2 ticks) + the command's loop iteration",
            _since(hit, u)))  # fmt: skip
        res.checks["nmpc_flag"] = (
            st.first_flag(dialect.DSAM_FAILSAFE_FLAGS_NMPC_FAILURE, after=u - 0.5) is not None
        )
        fallbacks = [r.t_unix for r in st.log if r.kind == "text" and "NMPC fallback" in r.value[1]]
        if len(fallbacks) > 1:
            res.checks["nmpc_fallback_texts_per_s"] = (len(fallbacks) - 1) / (fallbacks[-1] - fallbacks[0])
    _crash_rows(res, f, t_pulse)
    return res


def _crash_rows(res: FlightResult, f: Flight, t_pulse: float) -> None:
    """The crash's row and checks, timed by the SITL's truth log (the tilt passing the limit)."""
    fs, st = f.campaign.failsafe, f.station
    try:
        logs = f.logs()
        truth, fc = logs["truth"], logs["fc"]
        tilt = _tilt_deg(truth["q"][:, 3:7])
        over = np.flatnonzero((tilt > fs.crash_tilt_deg) & (truth["t_s"] >= t_pulse))
        if not over.size:
            raise ValueError(f"the true tilt never passed {fs.crash_tilt_deg} deg")
        t_cause = float(truth["t_s"][over[0]])
        crashed = st.first_transition("crashed", after=f.sim_unix(t_pulse) - 0.5)
        res.rows.append(Row(
            f"crash: true tilt beyond {fs.crash_tilt_deg:g} deg (torque pulse)", "CRASHED (STATUSTEXT)",
            2 * TICK_S + OUTSIDE_S, "the tick whose estimate shows it (+ the frame period)",
            _since(crashed, f.sim_unix(t_cause))))  # fmt: skip
        res.checks["state_before_crash"] = next(
            (a for _, a, b, _ in st.transitions() if b == "crashed"), None
        )
        res.checks["height_at_pulse_m"] = float(np.interp(t_pulse, truth["t_s"], truth["q"][:, 2]))
        res.checks["pulse_to_crashed_s"] = _since(crashed, f.sim_unix(t_pulse))
        res.checks["crash_flag"] = st.first_flag(dialect.DSAM_FAILSAFE_FLAGS_CRASH) is not None
        after = fc["t_s"] >= t_cause + 0.05  # the FC's commands from 50 ms after the cause on
        res.checks["fc_rotor_cmd_max_after"] = (
            float(np.max(fc["rotor_cmd_rad_s"][after])) if after.any() else None
        )
        res.checks["fc_armed_last"] = float(fc["armed"][-1])
        disarm = np.flatnonzero((fc["t_s"] >= t_cause) & (fc["armed"] == 0))
        res.checks["fc_disarmed_after_cause_s"] = (
            float(fc["t_s"][disarm[0]] - t_cause) if disarm.size else None
        )
        res.checks["fc_failsafe_ever"] = bool(np.any(fc["failsafe"] > 0))
    except (OSError, KeyError, ValueError) as exc:
        res.problems.append(f"SITL log: {exc}")


def flight_nan_tracking_link(
    out: Path,
    nan_after_s: float = 4.5,
    t_pulse: float = TAKEOFF_SIM_S + 5.5,
    pulse_n: float = 6.0,
    pulse_s: float = 1.0,
    max_tracking_error_m: float = TRACKING_LIMIT_M,
) -> FlightResult:
    """In hover: one NaN rotor command ``nan_after_s`` after the take-off command; then a
    horizontal force pulse pushes the vehicle off its reference: LAND; then the SITL is killed
    (the FC link is gone): FC_FAILSAFE. The campaign's ``failsafe.max_tracking_error_m`` is
    lowered to ``max_tracking_error_m`` for this flight (see :data:`TRACKING_LIMIT_M`)."""
    res = FlightResult("non-finite command, tracking error, FC link")
    pulse = {
        "t_start_s": t_pulse,
        "duration_s": pulse_s,
        "force_world_n": [pulse_n, 0.0, 0.0],
        "shape": "smooth",
    }
    f = Flight(
        out, force_pulses=[pulse], fault_injection={"nonfinite_command_after_takeoff_s": nan_after_s},
        campaign={"failsafe": {"max_tracking_error_m": max_tracking_error_m}},
    )  # fmt: skip
    fs = f.campaign.failsafe
    t_takeoff = t_kill = None
    try:
        f.start()
        t_takeoff = f.take_off()
        res.checks["hover_sim_s"] = f.station.sim_s
        if f.station.sim_s > t_pulse - 1.0:
            raise RuntimeError(f"hovering only at {f.station.sim_s:.1f} s, the pulse is at {t_pulse} s")
        if not f.station.pump(t_pulse + 5 - f.station.sim_s, lambda: f.station.seen("land"), f.alive):
            raise RuntimeError(f"no LAND after the force pulse (state {f.station.state})")
        f.station.pump(0.3)
        res.checks["state_before_kill"] = f.station.state
        t_kill = f.kill_sitl()
        f.station.pump(3.0, lambda: f.station.seen("fc_failsafe"))
        f.station.pump(0.3)
    except RuntimeError as exc:
        res.problems.append(str(exc))
    finally:
        f.stop()
    st = f.station
    if t_takeoff is not None:
        u = f.injected_unix(t_takeoff, nan_after_s)
        hit = st.first_text("non-finite command replaced", after=u - 0.5)
        res.rows.append(Row(
            f"non-finite rotor command (injected {nan_after_s:g} s after take-off)",
            "'non-finite command replaced' STATUSTEXT", TICK_S + WATCH_S + OUTSIDE_S,
            "in the tick + the command's loop iteration", _since(hit, u)))  # fmt: skip
        res.checks["nonfinite_flag"] = (
            st.first_flag(dialect.DSAM_FAILSAFE_FLAGS_NONFINITE_COMMAND, after=u - 0.5) is not None
        )
    _tracking_rows(res, f, t_pulse)
    if t_kill is not None:
        hit = st.first_transition("fc_failsafe", after=t_kill - 0.5)
        res.rows.append(Row(
            "FC link lost (SITL SIGKILLed)", "FC_FAILSAFE (STATUSTEXT)", fs.imu_timeout_s + WATCH_S + OUTSIDE_S,
            "imu_timeout_s + watch period", _since(hit, t_kill)))  # fmt: skip
        res.checks["link_flag"] = (
            st.first_flag(dialect.DSAM_FAILSAFE_FLAGS_LINK_LOST, after=t_kill) is not None
        )
    return res


def _tracking_rows(res: FlightResult, f: Flight, t_pulse: float) -> None:
    """The tracking failsafe's row and checks, timed by the SITL's truth log (the base passing
    the limit from where it hovered before the pulse)."""
    fs, st = f.campaign.failsafe, f.station
    try:
        logs = f.logs()
        truth, fc = logs["truth"], logs["fc"]
        res.checks["fc_rotor_cmd_all_finite"] = bool(np.all(np.isfinite(fc["rotor_cmd_rad_s"])))
        tt = truth["t_s"]
        before = (tt >= t_pulse - 0.5) & (tt < t_pulse)
        p_ref = np.median(truth["q"][before, 0:3], axis=0)
        d = np.linalg.norm(truth["q"][:, 0:3] - p_ref, axis=1)
        res.checks["hover_spread_m"] = float(np.max(d[before]))
        res.checks["max_displacement_m"] = float(np.max(d[tt >= t_pulse]))
        res.checks["max_tilt_deg"] = float(np.max(_tilt_deg(truth["q"][tt >= t_pulse, 3:7])))
        over = np.flatnonzero((d > fs.max_tracking_error_m) & (tt >= t_pulse))
        if over.size:
            t_cause = float(tt[over[0]])
            hit = st.first_transition("land", after=f.sim_unix(t_pulse) - 0.1)
            res.rows.append(Row(
                f"tracking error: base {fs.max_tracking_error_m:g} m off (force pulse)", "LAND (STATUSTEXT)",
                2 * TICK_S + OUTSIDE_S, "the tick that shows it (+ the frame period)",
                _since(hit, f.sim_unix(t_cause))))  # fmt: skip
        else:
            res.problems.append(f"the force pulse moved the base only {d[tt >= t_pulse].max():.2f} m")
    except (OSError, KeyError, ValueError) as exc:
        res.problems.append(f"SITL log: {exc}")


def flight_estimator(out: Path, unhealthy_after_s: float = 5.0) -> FlightResult:
    """In hover the estimator reports itself unhealthy ``unhealthy_after_s`` after the take-off
    command (the campaign's ``[fault_injection]``: no outside cause isolates it, a mocap outage
    lands the vehicle long before the filter's uncertainty passes its limit): LAND, and the
    landing ends in a disarm the FC accepts."""
    res = FlightResult("estimator unhealthy")
    f = Flight(out, fault_injection={"estimator_unhealthy_after_takeoff_s": unhealthy_after_s})
    t_takeoff = None
    try:
        f.start()
        t_takeoff = f.take_off()
        res.checks["hover_sim_s"] = f.station.sim_s
        if not f.station.pump(unhealthy_after_s + 5.0, lambda: f.station.seen("land"), f.alive):
            raise RuntimeError(f"no LAND after the estimator fault (state {f.station.state})")
        f.station.pump(30.0, lambda: f.station.seen("disarmed"), f.alive)
        f.station.pump(0.3)
    except RuntimeError as exc:
        res.problems.append(str(exc))
    finally:
        f.stop()
    st = f.station
    if t_takeoff is not None:
        u = f.injected_unix(t_takeoff, unhealthy_after_s)
        hit = st.first_text("estimator diverged", after=u - 0.5)
        res.rows.append(Row(
            f"estimator unhealthy (injected {unhealthy_after_s:g} s after take-off)", "LAND (STATUSTEXT)",
            TICK_S + WATCH_S + OUTSIDE_S, "the first tick that reports it + the command's loop iteration",
            _since(hit, u)))  # fmt: skip
        res.checks["estimator_flag"] = (
            st.first_flag(dialect.DSAM_FAILSAFE_FLAGS_ESTIMATOR_DIVERGED, after=u - 0.5) is not None
        )
        res.checks["after_fault"] = [b for t, _, b, _ in st.transitions() if t >= u - 0.5]
    return res


FLIGHTS = {
    1: flight_mocap_abort,
    2: flight_hold_land_nmpc_crash,
    3: flight_nan_tracking_link,
    4: flight_estimator,
}

NOT_MEASURED: list[tuple[str, str]] = []  # (cause, why) of a failsafe no flight here can cause


def table(rows: list[Row]) -> str:
    head = "| cause | reaction seen outside | stated bound | measured | ok |\n| --- | --- | --- | --- | --- |"
    lines = [head]
    for r in rows:
        m = "not seen" if r.measured_s is None else f"{r.measured_s * 1e3:.1f} ms"
        lines.append(
            f"| {r.cause} | {r.reaction} | {r.bound_s * 1e3:.0f} ms ({r.bound_why} + {OUTSIDE_S * 1e3:.0f} ms outside) "
            f"| {m} | {'yes' if r.ok else 'NO'} |"
        )
    for cause, why in NOT_MEASURED:
        lines.append(f"| {cause} | - | - | not measured | {why} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=None, help="run directory (default: a temporary one)")
    ap.add_argument(
        "--flights", default=",".join(str(k) for k in FLIGHTS), help="which flights (default %(default)s)"
    )
    ap.add_argument("--json", default=None, help="also write the rows and checks here")
    a = ap.parse_args(argv)
    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="failsafe_times_"))
    rows, results = [], []
    for k in (int(x) for x in a.flights.split(",")):
        t0 = time.monotonic()
        r = FLIGHTS[k](out / f"flight{k}")
        print(f"flight {k} ({r.name}): {time.monotonic() - t0:.0f} s wall; checks {r.checks}"
              + (f"; PROBLEMS {r.problems}" if r.problems else ""), flush=True)  # fmt: skip
        rows += r.rows
        results.append(r)
    print(table(rows))
    if a.json:
        Path(a.json).write_text(json.dumps(
            [{"flight": r.name, "rows": [{**vars(x), "ok": x.ok} for x in r.rows],
              "checks": {k: str(v) for k, v in r.checks.items()}, "problems": r.problems} for r in results],
            indent=2))  # fmt: skip
    return 0 if all(r.ok for r in rows) and not any(r.problems for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
