"""The FC clock guard seen from outside: ``dsam-companion fly`` and ``dsam-sitl`` as two processes
in real time on loopback (free ports), watched by a ground station of our own.

- the companion stopped (SIGSTOP) for about a second, again and again, while on the ground
  against a genuine SITL: when it runs again, the frames that waited in its socket, the gap its
  full buffer dropped and the live frames behind are the FC's one clock: no reset is reported,
  and it becomes ready to arm again;
- the SITL's FC clock restarts from 0 (``faults.fc_clock_reset_at_s``) before take-off: the
  companion reports the reset once, starts again from BOOT and becomes ready to arm again.

- the same restart in flight is the FC-link failsafe: FC_FAILSAFE with the reset as its cause,
  the companion stops commanding, the FC's own failsafe lands and disarms, and the companion
  follows it to DISARMED (in process: ``tests/runtime/test_core_failsafes.py``).
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.sitl import write_fault_overlay
from dsam_companion.io.mavlink import dialect
from dsam_companion.runtime.statemachine import State
from experiments.loopback import Operator, _start_pose, isolated_params

pytestmark = pytest.mark.xdist_group("realtime")

RESET_TEXT = "clock reset"
RESET_FLAG = dialect.DSAM_FAILSAFE_FLAGS_FC_CLOCK_RESET


class _Pair:
    """A SITL (real time) and a companion on isolated ports, and our ground station."""

    def __init__(self, tmp_path, *sitl_args: str, start_sitl: bool = True, lockstep: bool = False):
        self.tmp = tmp_path
        self.clock = "lockstep" if lockstep else "realtime"
        camp_file, self.sitl_link, self.mocap_file, client = isolated_params(tmp_path, "sitl_eight_short")
        self.start_pose = _start_pose(load_campaign(camp_file))
        self.sitl_args = sitl_args
        self.sitl: subprocess.Popen | None = None
        self.comp = subprocess.Popen(
            [sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", camp_file,
             "--log-dir", str(tmp_path / "comp"), "--max-duration", "120", *(["--lockstep"] if lockstep else [])],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.op = Operator(client)
        if start_sitl:
            self.start_sitl()

    def start_sitl(self) -> None:
        x, y, z, yaw = self.start_pose
        self.sitl = subprocess.Popen(
            [sys.executable, "-m", "sitl.cli", "--clock", self.clock, "--link", self.sitl_link,
             "--mocap", self.mocap_file, f"--start={x},{y},{z},{yaw}", "--log-dir", str(self.tmp / "sitl"),
             "--quiet", "--duration", "120", *self.sitl_args],
        )  # fmt: skip

    def alive(self) -> bool:
        return self.comp.poll() is None and (self.sitl is None or self.sitl.poll() is None)

    def close(self) -> str:
        """Both stopped (SIGINT); the companion's stdout (its stats line)."""
        self.op.close()
        for p in (self.comp, self.sitl):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGCONT)
                p.send_signal(signal.SIGINT)
        out = self.comp.communicate(timeout=30)[0]
        if self.sitl is not None:
            self.sitl.wait(timeout=30)
        return out

    def reset_texts(self) -> list[str]:
        return [t for t in self.op.texts if RESET_TEXT in t]

    def status_flags(self) -> list[int]:
        """DSAM_CONTROLLER_STATUS.failsafe_flags of every status received, in order."""
        return [r.value[2] for r in self.op.log if r.kind == "status"]


def _stat(stdout: str, key: str) -> int:
    for word in stdout.split():
        if word.startswith(key + "="):
            return int(word.split("=", 1)[1])
    raise AssertionError(f"no {key} in the companion's output:\n{stdout}")


def test_a_companion_stopped_for_a_second_on_the_ground_comes_back_without_a_reset(tmp_path):
    pair = _Pair(tmp_path)
    try:
        assert pair.op.wait_for({State.READY}, 90, pair.alive) is State.READY
        for stop_s in (0.2, 1.0, 1.0, 2.0):
            pair.comp.send_signal(signal.SIGSTOP)
            time.sleep(stop_s)
            pair.comp.send_signal(signal.SIGCONT)
            pair.op.pump(0.5, alive=pair.alive)
            assert pair.op.wait_for({State.READY}, 30, pair.alive) is State.READY, pair.op.texts[-5:]
        assert pair.alive()
        assert pair.reset_texts() == []
    finally:
        err = pair.close()
    assert _stat(err, "fc_clock_resets") == 0
    assert _stat(err, "fc_clock_rejected") == 0  # not one genuine frame refused


def test_an_fc_clock_restart_before_take_off_is_reported_once_and_the_companion_is_ready_again(tmp_path):
    overlay = write_fault_overlay(tmp_path / "sitl_reset.toml", "ground", fc_clock_reset_at_s=12.0)
    # the companion's loop runs (its first heartbeat) before the SITL starts: it sees the reset
    pair = _Pair(tmp_path, "--sitl", str(overlay), start_sitl=False)
    try:
        assert pair.op.wait_for({State.BOOT}, 90, pair.alive) is State.BOOT
        pair.start_sitl()
        assert pair.op.wait_for({State.READY}, 60, pair.alive) is State.READY
        assert pair.reset_texts() == [], "reset before the companion was ready: start-up too slow"
        deadline = time.monotonic() + 40
        while not pair.reset_texts() and time.monotonic() < deadline and pair.alive():
            pair.op.pump(0.2, alive=pair.alive)
        assert len(pair.reset_texts()) == 1, pair.op.texts[-10:]
        t_reset = time.monotonic()
        pair.op.pump(0.2, alive=pair.alive)
        assert pair.op.wait_for({State.READY}, 30, pair.alive) is State.READY, pair.op.texts[-10:]
        t_ready = time.monotonic()
        pair.op.pump(2.0, alive=pair.alive)  # ready it stays, the reset reported once
        assert pair.op.state is State.READY
        assert len(pair.reset_texts()) == 1
        assert pair.op.seen(State.BOOT.value)
        assert t_ready - t_reset < 30
        flags = pair.status_flags()
        assert any(f & RESET_FLAG for f in flags)  # in the status while the reset is handled
        assert not flags[-1] & RESET_FLAG  # and no longer once ready again
    finally:
        err = pair.close()
    assert _stat(err, "fc_clock_resets") == 1


def test_an_fc_clock_restart_in_flight_is_the_fc_link_failsafe(tmp_path):
    """In lockstep (a loaded machine cannot fly in real time without missing deadlines, whose
    own failsafe would land it first); the guard's verdicts do not depend on the clock mode."""
    reset_at_s = 10.0
    overlay = write_fault_overlay(tmp_path / "sitl_reset.toml", "ground", fc_clock_reset_at_s=reset_at_s)
    pair = _Pair(tmp_path, "--sitl", str(overlay), start_sitl=False, lockstep=True)
    op = pair.op

    def sitl_alive() -> bool:  # the companion exits by itself once disarmed after flying
        return pair.sitl is not None and pair.sitl.poll() is None

    try:
        assert op.wait_for({State.BOOT}, 90, pair.alive) is State.BOOT
        pair.start_sitl()
        assert op.wait_for({State.READY}, 60, pair.alive) is State.READY
        op.send("arm")
        assert op.wait_for({State.ARMED}, 10, pair.alive) is State.ARMED
        op.send("takeoff")
        assert op.wait_for({State.TAKEOFF, State.HOVER}, 30, pair.alive) is not None
        assert op.sim_s < reset_at_s - 1.0, f"airborne only at {op.sim_s:.1f} s: start-up too slow"
        assert op.wait_for({State.FC_FAILSAFE}, 60, sitl_alive) is State.FC_FAILSAFE, op.texts
        assert op.wait_for({State.DISARMED}, 60, sitl_alive) is State.DISARMED, op.texts[-10:]
        # read once landed: the text comes in chunks, after the heartbeat, and is complete by now
        failsafe = [t for t in op.texts if "-> fc_failsafe" in t]
        assert len(failsafe) == 1 and RESET_TEXT in failsafe[0], failsafe
        assert pair.reset_texts() == failsafe  # reported once
        assert any(f & RESET_FLAG for f in pair.status_flags())
    finally:
        out = pair.close()
    assert pair.comp.returncode == 0
    assert _stat(out, "fc_clock_resets") == 1
