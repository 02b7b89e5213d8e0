"""The bad inputs a new user meets, driven from outside as subprocesses of the console
scripts: each is refused with exactly one line on stderr (no traceback), a non-zero exit
status, and nothing created on disk (an existing file is left as it was)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dsam_companion.config.search import params_dir

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = {
    "dsam-companion": "dsam_companion.runtime.cli",
    "dsam-sim": "experiments.cli",
    "dsam-sitl": "sitl.cli",
    "dsam-mocap-bridge": "dsam_companion.io.mocap_bridge",
}


def _tree(d: Path) -> dict[str, bytes | None]:
    return {str(p.relative_to(d)): (p.read_bytes() if p.is_file() else None) for p in sorted(d.rglob("*"))}


def refused(tmp_path: Path, script: str, *args: str) -> str:
    """Run ``script args`` in ``tmp_path``; assert the refusal; its one stderr line."""
    before = _tree(tmp_path)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    r = subprocess.run(
        [sys.executable, "-m", SCRIPTS[script], *args],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode != 0, f"{script} {args}: accepted (stdout {r.stdout!r})"
    assert "Traceback" not in r.stderr, r.stderr
    assert len(lines) == 1, f"{script} {args}: {len(lines)} lines on stderr:\n{r.stderr}"
    assert _tree(tmp_path) == before, f"{script} {args} changed {tmp_path}"
    return lines[0]


@pytest.fixture
def a_file(tmp_path) -> str:
    (tmp_path / "results.txt").write_text("a user's file\n")
    return "results.txt"


@pytest.mark.parametrize(
    "args",
    [
        ("run", "eight_disturbed", "--out", "results.txt"),
        ("compare", "eight_disturbed", "--out", "results.txt"),
        ("loopback", "--out", "results.txt"),
    ],
    ids=["run", "compare", "loopback"],
)
def test_an_existing_file_as_output_directory(tmp_path, a_file, args):
    line = refused(tmp_path, "dsam-sim", *args)
    assert (
        line.startswith(f"dsam-sim {args[0]}: error:") and "results.txt exists and is not a directory" in line
    )


def test_fly_with_a_file_as_log_dir(tmp_path, a_file):
    line = refused(tmp_path, "dsam-companion", "fly", "--campaign", "sitl_eight", "--log-dir", a_file)
    assert "results.txt exists and is not a directory" in line


@pytest.mark.parametrize("cmd", ["arm", "status"])
def test_a_negative_timeout(tmp_path, cmd):
    opt = "--seconds" if cmd == "status" else "--timeout"
    line = refused(tmp_path, "dsam-companion", cmd, opt, "-1")
    assert f"dsam-companion {cmd}: error:" in line and "a finite number of seconds > 0" in line


@pytest.mark.parametrize(
    "script,args",
    [
        ("dsam-sim", ("run", "no_such_experiment", "--out", "out")),
        ("dsam-sim", ("compare", "no_such_experiment", "--out", "out")),
        ("dsam-sim", ("loopback", "--campaign", "no_such_campaign", "--out", "out")),
        ("dsam-companion", ("fly", "--campaign", "no_such_campaign", "--log-dir", "out/logs")),
        ("dsam-companion", ("fly", "--campaign", "no_such_campaign", "--log-root", "out/logs")),
    ],
    ids=["run", "compare", "loopback", "fly-log-dir", "fly-log-root"],
)
def test_an_unknown_name(tmp_path, script, args):
    line = refused(tmp_path, script, *args)
    assert "no_such_" in line


def _bad_vehicle_campaign(tmp_path: Path) -> str:
    """A campaign whose vehicle file breaks a rule (a negative arm mass): the campaign itself
    loads, the companion refuses the vehicle once it builds its core."""
    d = tmp_path.parent / f"{tmp_path.name}-params"
    d.mkdir()
    veh = d / "vehicle.toml"
    veh.write_text(f'extends = "{params_dir() / "vehicle" / "sim_nominal.toml"}"\n[arm]\nmass_kg = -1.0\n')
    camp = d / "campaign.toml"
    camp.write_text(f'extends = "{params_dir() / "campaigns" / "sitl_eight.toml"}"\nvehicle = "{veh}"\n')
    return str(camp)


@pytest.mark.parametrize("where", ["--log-dir", "--log-root"])
def test_a_refused_fly_creates_no_log_directory(tmp_path, where):
    line = refused(
        tmp_path, "dsam-companion", "fly", "--campaign", _bad_vehicle_campaign(tmp_path), where, "new/logs"
    )
    assert "vehicle.toml" in line and "arm.mass_kg" in line


def test_a_refused_fly_leaves_an_existing_log_dir_as_it_was(tmp_path):
    (tmp_path / "logs").mkdir()
    (tmp_path / "logs" / "notes.txt").write_text("kept\n")
    line = refused(
        tmp_path, "dsam-companion", "fly", "--campaign", _bad_vehicle_campaign(tmp_path), "--log-dir", "logs"
    )
    assert "arm.mass_kg" in line


def test_a_bad_experiment_file(tmp_path):
    d = tmp_path.parent / f"{tmp_path.name}-params"
    d.mkdir()
    bad = d / "exp.toml"
    bad.write_text(f'extends = "{params_dir() / "experiments" / "eight_disturbed.toml"}"\nduration_s = -3\n')
    line = refused(tmp_path, "dsam-sim", "run", str(bad), "--out", "out")
    assert "exp.toml" in line and "duration_s" in line


@pytest.mark.parametrize(
    "args,says",
    [
        (("--duration", "-1"), "a finite number of seconds > 0"),
        (("--lockstep-timeout", "nan"), "a finite number of seconds > 0"),
        (("--start", "1,2"), "--start must be 4 finite"),
        (("--clock", "sometimes"), "invalid choice"),
        (("--log-dir", "results.txt"), "results.txt exists and is not a directory"),
        (("--no-such-option",), "unrecognized arguments"),
    ],
    ids=["duration", "lockstep-timeout", "start", "clock", "log-dir-file", "unknown-option"],
)
def test_dsam_sitl_refuses_a_bad_argument_in_one_line(tmp_path, a_file, args, says):
    line = refused(tmp_path, "dsam-sitl", *args)
    assert line.startswith("dsam-sitl: error:") and says in line and "(see dsam-sitl --help)" in line


@pytest.mark.parametrize(
    "args,says",
    [
        (("--sitl", "no_such_set"), "no_such_set"),
        (("--mocap-arena", "no_such_bridge"), "no_such_bridge"),  # after the log is opened
        (("--mocap-arena", "bridge_mock"), "capture.backend"),  # not a SITL arena's bridge file
    ],
    ids=["sitl-set", "arena-file", "arena-backend"],
)
def test_dsam_sitl_refuses_a_bad_parameter_set_and_leaves_no_run_directory(tmp_path, args, says):
    line = refused(tmp_path, "dsam-sitl", *args, "--log-dir", "new/run")
    assert line.startswith("dsam-sitl: error:") and says in line
    line = refused(tmp_path, "dsam-sitl", *args)  # the default run directory (runs/sitl/<time>)
    assert says in line


@pytest.mark.parametrize(
    "args,says",
    [
        (("--config", "bridge_mock", "--duration-s", "-2"), "a finite number of seconds > 0"),
        (("--config", "bridge_mock", "--duration-s", "inf"), "a finite number of seconds > 0"),
        (("--duration-s", "1"), "the following arguments are required: --config"),
        (("--config", "bridge_mock", "--log-level", "LOUD"), "invalid choice"),
        (("--config", "no_such_bridge"), "no_such_bridge"),
    ],
    ids=["negative-duration", "infinite-duration", "no-config", "log-level", "unknown-bridge"],
)
def test_dsam_mocap_bridge_refuses_a_bad_argument_in_one_line(tmp_path, args, says):
    line = refused(tmp_path, "dsam-mocap-bridge", *args)
    assert line.startswith("dsam-mocap-bridge:") and says in line
