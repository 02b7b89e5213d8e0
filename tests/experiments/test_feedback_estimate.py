"""Experiments flown on the estimate: ``[scheme] state_feedback = "estimate"`` (and ``dsam-sim
run --feedback estimate``) feeds back the companion core's EKF on the SITL's sensors, so the
SITL's sensor settings move the true end effector; fed back the truth, a sensor setting that
would change nothing is an error naming the file, the key and the rule."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config.core import ParameterError
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.search import params_dir
from dsam_companion.config.sitl import load_sitl, sensor_settings_changed
from experiments.record import load_record
from experiments.runner import make_trajectory, run_experiment

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

ROOT = Path(__file__).resolve().parents[2]
PREFIX_S = 1.5  # the eight's first 1.5 s: hovering at its start (metrics from 1 s on), here in
# the default world (nominal plant, no disturbance): every error is the estimate's
ROLL_OFFSET_DEG = 3.0
SCHEME = "nmpc-ff"  # no INDI: what the estimate gets wrong goes straight to the vehicle
DEFAULT_SITL = params_dir() / "sitl" / "default.toml"


def _sitl(tmp: Path, name: str, section: str, **values) -> Path:
    """A SITL file over the default world (nominal plant, no disturbance) with ``[section]``
    keys changed."""
    base = DEFAULT_SITL
    body = "\n".join(f"{k} = {v!r}" for k, v in values.items())
    path = tmp / f"{name}.toml"
    path.write_text(f'extends = "{base}"\nname = "{name}"\n\n[{section}]\n{body}\n')
    return path


def _experiment(tmp: Path, name: str, sitl: Path | None, feedback: str, duration_s: float = 24.0) -> Path:
    base = params_dir() / "experiments" / "eight_disturbed.toml"
    sitl_line = f'sitl = "{sitl or DEFAULT_SITL}"\n'
    path = tmp / f"{name}.toml"
    path.write_text(
        f'extends = "{base}"\nname = "{name}"\n{sitl_line}duration_s = {duration_s}\n\n'
        f'[scheme]\nstate_feedback = "{feedback}"\n'
    )
    return path


def _fly(path: Path):
    return run_experiment(load_experiment(path), SCHEME, duration_s=PREFIX_S, plots=False)


@pytest.fixture(scope="module")
def tmp(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("feedback")


@pytest.fixture(scope="module")
def nominal(tmp):
    """The eight's prefix on the estimate with the SITL's default sensors and world."""
    return _fly(_experiment(tmp, "eight_estimate", None, "estimate"))


def test_the_estimate_is_what_is_fed_back(tmp, nominal):
    """A mocap calibration offset (the rigid body defined 3 deg off level) puts the error into
    the estimate's attitude, which NMPC-FF flies: the true end effector leaves its reference
    by centimetres (with the default sensors: below a millimetre). On the truth nothing could
    see it, so the same file is refused."""
    assert nominal.metrics["diverged"] is False
    assert any("experiment start in flight" in e for e in nominal.events)
    assert nominal.metrics["ee_pos_rmse_m"] < 0.003
    # the recorded reference is the trajectory's from t = 0, before the core took over too
    start = make_trajectory(load_experiment(_experiment(tmp, "eight_estimate", None, "estimate")))(0.0)
    assert np.allclose(nominal.record["p_e_ref_world_m"][0], start.p_e_world_m, atol=1e-4)
    sitl = _sitl(tmp, "roll_offset", "mocap", calibration_roll_offset_deg=ROLL_OFFSET_DEG)
    tilted = _fly(_experiment(tmp, "eight_roll_offset", sitl, "estimate"))
    assert tilted.metrics["diverged"] is False
    assert tilted.metrics["ee_pos_rmse_m"] > 10 * nominal.metrics["ee_pos_rmse_m"]
    assert tilted.metrics["ee_pos_rmse_m"] > 0.01
    with pytest.raises(ParameterError) as err:
        _fly(_experiment(tmp, "eight_roll_offset_truth", sitl, "truth"))
    e = err.value
    assert e.file == str(sitl) and e.key == "mocap.calibration_roll_offset_deg"
    assert 'takes effect only with [scheme] state_feedback = "estimate"' in e.rule


def test_sensor_noise_changes_the_flight_on_the_estimate(tmp, nominal):
    """IMU noise x10 (the EKF still believes the datasheet's): the flight changes. The EKF's
    innovations go inconsistent with what it believes (the mocap noise it can learn, the IMU's it
    cannot), and its health keeps the vehicle from being ready at its rest before the start;
    started anyway, it is held or landed before the end effector is a few centimetres off."""
    sitl = _sitl(
        tmp,
        "noisy_imu",
        "imu",
        gyro_noise_density_rad_s_sqrt_hz=3.0e-3,
        accel_noise_density_mps2_sqrt_hz=4.0e-2,
    )
    noisy = _fly(_experiment(tmp, "eight_noisy_imu", sitl, "estimate"))
    assert nominal.metrics["diverged"] is False, nominal.events
    assert noisy.metrics["diverged"] is True  # ended by the failsafe, not flown to the end
    assert any("estimator warning" in e for e in noisy.events), noisy.events
    # not ready to arm after the rest before the start; started anyway, it is held or landed
    assert any("not ready to arm after" in e for e in noisy.events), noisy.events
    assert any("EKF HOLD" in e or "EKF LAND" in e for e in noisy.events), noisy.events
    assert noisy.metrics["sim_time_s"] < nominal.metrics["sim_time_s"] - 0.1  # ended early
    assert not noisy.metrics["ee_pos_max_m"] >= 0.03  # (NaN: not flown at all)


def test_the_truth_runs_see_default_sensors_only():
    """Every shipped experiment on the truth keeps the default sensors, so each flies as its file
    says (the two on the estimate change the mocap's noise); a changed key is listed with its
    section."""
    on_estimate = {}
    for path in sorted((params_dir() / "experiments").glob("*.toml")):
        exp = load_experiment(path)
        if exp.scheme.state_feedback == "estimate":
            on_estimate[exp.name] = sensor_settings_changed(load_sitl(exp.sitl))
            continue
        assert exp.scheme.state_feedback == "truth"
        assert sensor_settings_changed(load_sitl(exp.sitl)) == [], exp.name
    noisy = ["mocap.position_noise_std_m", "mocap.attitude_noise_std_rad"]
    assert on_estimate == {"eight_disturbed_noisy_mocap": noisy, "eight_noisy_mocap": noisy}
    assert sensor_settings_changed(load_sitl("physical_like")) == [
        "mocap.calibration_roll_offset_deg",
        "mocap.calibration_pitch_offset_deg",
    ]


def _dsam_sim(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "experiments.cli", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
    )


def test_dsam_sim_run_feedback_estimate_from_outside(tmp):
    """``dsam-sim run FILE --feedback estimate`` over a file that says truth: the core flies
    (its record says so); ``--feedback truth`` on a SITL with changed sensors: one line naming
    file, key and rule, exit 2, nothing written."""
    sitl = _sitl(tmp, "noisy_imu", "imu", gyro_noise_density_rad_s_sqrt_hz=3.0e-3)
    exp = _experiment(tmp, "eight_cli", sitl, "truth", duration_s=PREFIX_S)
    out = tmp / "cli_estimate"
    done = _dsam_sim("run", str(exp), "--feedback", "estimate", "--out", str(out), "--quiet")
    assert done.returncode == 0, done.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    assert metrics["diverged"] is False and metrics["sim_time_s"] == pytest.approx(PREFIX_S, abs=0.01)
    assert str(load_record(out / "record.npz")["meta__state_feedback"]) == "estimate"
    refused = tmp / "cli_truth"
    done = _dsam_sim("run", str(exp), "--feedback", "truth", "--out", str(refused), "--quiet")
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in done.stderr
    assert str(sitl) in lines[0] and "'imu.gyro_noise_density_rad_s_sqrt_hz'" in lines[0]
    assert 'state_feedback = "estimate"' in lines[0]
    assert not refused.exists()


def test_a_sensor_frame_rate_the_core_cannot_fly_is_refused(tmp):
    """The core ticks once per sensor frame: a frame rate other than the controller's inner
    rate cannot take effect on the estimate either, and on the truth it is a changed sensor."""
    sitl = _sitl(tmp, "fc_250hz", "flight_controller", sensor_rate_hz=250.0)
    for feedback, rule in (
        ("estimate", "must equal the controller's inner rate 500 Hz"),
        ("truth", "takes effect"),
    ):
        with pytest.raises(ParameterError) as err:
            _fly(_experiment(tmp, f"eight_fc_250hz_{feedback}", sitl, feedback))
        assert err.value.file == str(sitl) and err.value.key == "flight_controller.sensor_rate_hz"
        assert rule in err.value.rule
