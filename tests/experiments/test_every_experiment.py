"""Every experiment of `dsam-sim list` runs: for each file in params/experiments and each of its
sweep cases, the real runner (reference, scheme with its NMPC, SITL plant, metrics, metrics.json)
flies the first ``SHORT_S`` seconds with the experiment's default scheme. The full-length runs
and their numbers are in the README; here each case must give a finite, not diverged record
that followed its reference and a metrics.json with the documented keys."""

from __future__ import annotations

import json

import numpy as np
import pytest

from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.search import params_dir
from experiments.runner import apply_case, case_label, run_experiment, sweep_cases

SHORT_S = 0.2
METRIC_KEYS = (  # issue 5: what metrics.json holds at least
    "ee_pos_rmse_m",
    "ee_pos_max_m",
    "ee_att_rmse_rad",
    "ee_att_max_rad",
    "force_normal_mean_n",
    "force_normal_rmse_n",
    "rotor_saturation_fraction",
    "diverged",
    "sim_time_s",
    "wall_time_s",
)

CASES = [
    (path.stem, case)
    for path in sorted((params_dir() / "experiments").glob("*.toml"))
    for case in sweep_cases(load_experiment(path))
]

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


def test_the_cases_cover_every_file_and_sweep():
    files = sorted(p.stem for p in (params_dir() / "experiments").glob("*.toml"))
    assert sorted({name for name, _ in CASES}) == files
    assert sum(name == "sweep_penetration_force" for name, _ in CASES) == 18  # 3 forces x 3 depths x 2


@pytest.mark.parametrize(("name", "case"), CASES, ids=[f"{n}[{case_label(c)}]" for n, c in CASES])
def test_experiment_case_runs(name, case, tmp_path):
    exp = apply_case(load_experiment(name), case)
    res = run_experiment(exp, out_dir=tmp_path, plots=False, duration_s=SHORT_S)
    m = json.loads((tmp_path / "metrics.json").read_text())
    for key in METRIC_KEYS:
        assert key in m, key
    assert m["experiment"] == exp.name and m["scheme"] == exp.default_scheme
    assert m["diverged"] is False
    assert m["sim_time_s"] == pytest.approx(SHORT_S, abs=0.01)
    rec = res.record
    for ch in ("p_e_world_m", "q_IB_wxyz", "eta_rad", "rotor_cmd_rad_s", "joint_cmd_rad"):
        assert np.all(np.isfinite(rec[ch])), ch
    # every experiment starts on its reference at rest: the first 0.2 s stay on it (from the
    # record: the metrics' window may start later than that)
    err = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    assert err.max() < 0.02
    assert np.all(rec["nmpc_ok"][-10:] == 1.0)


@pytest.mark.parametrize("bad", [0.0, -1.0, float("nan"), 1e9])
def test_duration_override_outside_the_experiment_is_refused(bad):
    exp = load_experiment("hover_disturbed")
    with pytest.raises(ValueError, match="duration_s"):
        run_experiment(exp, duration_s=bad)
