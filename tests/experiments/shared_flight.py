"""The main job's short loopback flight, flown once per test worker for the modules that read
it (``test_loopback``, ``test_review``, ``test_lockstep_determinism``; one ``xdist_group``, so
one worker flies it): ``dsam-sim loopback --campaign sitl_eight_short --free-ports --out DIR``
in a subprocess, as the user starts it. The tests only read its directory."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from typing import NamedTuple

import pytest

ROOT = Path(__file__).resolve().parents[2]
LOOPBACK_CAMPAIGN = "sitl_eight_short"
LOOPBACK_GROUP = pytest.mark.xdist_group("loopback_flight")


class LoopbackRun(NamedTuple):
    code: int
    out: Path
    stdout: str
    stderr: str


def fly_loopback(out: Path) -> LoopbackRun:
    """One lockstep run of the main job's command on free ports, output in ``out``."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-m", "experiments.cli", "loopback", "--campaign", LOOPBACK_CAMPAIGN]
    cmd += ["--free-ports", "--out", str(out)]
    r = subprocess.run(cmd, cwd=out.parent, env=env, capture_output=True, text=True, timeout=1200)
    return LoopbackRun(r.returncode, out, r.stdout, r.stderr)
