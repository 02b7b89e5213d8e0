"""The FC clock guard seen from outside: ``dsam-companion fly`` and ``dsam-sitl`` as two processes
in real time on loopback (free ports), watched by a ground station of our own.

- the companion stopped (SIGSTOP) for about a second, again and again, while on the ground
  against a genuine SITL: when it runs again, the frames that waited in its socket, the gap its
  full buffer dropped and the live frames behind are the FC's one clock: no reset is reported,
  and it becomes ready to arm again;
- the SITL's FC clock restarts from 0 (``faults.fc_clock_reset_at_s``) before take-off: the
  companion reports the reset once, starts again from BOOT and becomes ready to arm again.

(In flight a reset is the FC-link failsafe: ``tests/runtime/test_core_failsafes.py``.)
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.sitl import write_fault_overlay
from dsam_companion.runtime.statemachine import State
from experiments.loopback import Operator, _start_pose, isolated_params

pytestmark = pytest.mark.xdist_group("realtime")

RESET_TEXT = "clock reset"


class _Pair:
    """A SITL (real time) and a companion on isolated ports, and our ground station."""

    def __init__(self, tmp_path, *sitl_args: str, start_sitl: bool = True):
        self.tmp = tmp_path
        camp_file, self.sitl_link, self.mocap_file, client = isolated_params(tmp_path, "sitl_eight_short")
        self.start_pose = _start_pose(load_campaign(camp_file))
        self.sitl_args = sitl_args
        self.sitl: subprocess.Popen | None = None
        self.comp = subprocess.Popen(
            [sys.executable, "-m", "dsam_companion.runtime.cli", "fly", "--campaign", camp_file,
             "--log-dir", str(tmp_path / "comp"), "--max-duration", "120"],
            stdout=subprocess.PIPE, text=True,
        )  # fmt: skip
        self.op = Operator(client)
        if start_sitl:
            self.start_sitl()

    def start_sitl(self) -> None:
        x, y, z, yaw = self.start_pose
        self.sitl = subprocess.Popen(
            [sys.executable, "-m", "sitl.cli", "--clock", "realtime", "--link", self.sitl_link,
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
    finally:
        err = pair.close()
    assert _stat(err, "fc_clock_resets") == 1
