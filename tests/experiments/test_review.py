"""``dsam-companion review``, ``dsam-companion export --mcap`` and ``dsam-sim compare DIR ...`` on
one real (short) loopback flight, flown once for this module, each command run as a user runs
it: the installed console scripts in a subprocess."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from collections import Counter
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.io.log import iter_tlog, read_structured_log
from dsam_companion.model import DSAMModel
from dsam_companion.runtime.companion import STATE_CODE
from dsam_companion.runtime.statemachine import State

from .shared_flight import LOOPBACK_CAMPAIGN as CAMPAIGN
from .shared_flight import LOOPBACK_GROUP

BIN = Path(sys.executable).parent
# the metrics a review recomputes: all of the loopback's but its wall time and the companion's
# own timing summary (tick_*, printed by the process, not in its logs)
NOT_FROM_LOGS = ("wall_time_s",)


pytestmark = LOOPBACK_GROUP


@pytest.fixture(scope="module")
def flight(loopback_flight):
    assert loopback_flight.code == 0, loopback_flight.stderr[-2000:]
    return loopback_flight.out


def _run(*args, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / args[0]), *args[1:]], capture_output=True, text=True, timeout=600, **kw)


def _shared(m: dict) -> dict:
    return {k: v for k, v in m.items() if not k.startswith(("tick_", "log_")) and k not in NOT_FROM_LOGS}


def test_review_of_a_loopback_run_gives_the_loopbacks_metrics_and_figures(flight, tmp_path):
    res = _run("dsam-companion", "review", str(flight), "--out", str(tmp_path / "r"))
    assert res.returncode == 0, res.stderr
    mine = json.loads((tmp_path / "r" / "metrics.json").read_text())
    own = json.loads((flight / "metrics.json").read_text())
    assert mine["source"] == own["source"] == "truth"
    assert _shared(mine) == _shared(own)
    assert mine["wall_time_s"] is None  # not in the logs: not made up
    assert mine["log_ticks"] == len(read_structured_log(flight / "companion")["tick"])
    figs = sorted(p.name for p in (tmp_path / "r" / "figures").glob("*.png"))
    assert figs == sorted(p.name for p in (flight / "figures").glob("*.png"))
    assert all((tmp_path / "r" / "figures" / f).stat().st_size > 10_000 for f in figs)
    rec = np.load(tmp_path / "r" / "record.npz")
    own_rec = np.load(flight / "record.npz")
    assert sorted(rec.files) == sorted(own_rec.files)
    np.testing.assert_array_equal(rec["p_e_world_m"], own_rec["p_e_world_m"])


def test_review_of_a_companion_only_log_uses_the_estimate_and_says_so(flight, tmp_path):
    """A vehicle flight has no truth: the companion's log alone (copied out of the loopback run).
    Its metrics are checked against a second path computed here: the estimate's EE pose through
    the model, against the reference, over the trajectory ticks."""
    comp = tmp_path / "vehicle_flight"
    shutil.copytree(flight / "companion", comp)
    camp_file = flight / "params" / "campaign.toml"
    res = _run("dsam-companion", "review", str(comp), "--campaign", str(camp_file))
    assert res.returncode == 0, res.stderr
    m = json.loads((comp / "review" / "metrics.json").read_text())
    assert m["source"] == "estimate"
    assert m["force_normal_mean_n"] is None and m["force_normal_rmse_n"] is None  # no truth: none
    tick = read_structured_log(comp)["tick"]
    traj = tick["state"] == float(STATE_CODE[State.TRAJECTORY])
    model = DSAMModel(load_vehicle(load_campaign(camp_file).vehicle))
    err = []
    for k in np.flatnonzero(traj):
        q = np.r_[tick["p_b_est_world_m"][k], tick["q_IB_est_wxyz"][k], tick["eta_est_rad"][k]]
        q[3:7] /= np.linalg.norm(q[3:7])
        err.append(np.linalg.norm(model.ee_pose(q)[0] - tick["p_e_ref_world_m"][k]))
    err = np.asarray(err)
    assert m["ee_pos_rmse_m"] == pytest.approx(float(np.sqrt(np.mean(err**2))), rel=1e-9)
    assert m["ee_pos_max_m"] == pytest.approx(float(err.max()), rel=1e-9)
    truth = json.loads((flight / "metrics.json").read_text())
    # the estimate is good to a few mm here: its EE error is close to the true one
    assert m["ee_pos_rmse_m"] == pytest.approx(truth["ee_pos_rmse_m"], rel=0.3)
    assert m["sim_time_s"] == truth["sim_time_s"]
    for f in ("ee_path_3d", "ee_position_errors", "ee_abs_errors", "rotor_speeds", "joint_angles"):
        assert (comp / "review" / "figures" / f"{f}.png").stat().st_size > 10_000


def test_review_with_the_sitl_log_beside_it_uses_the_truth(flight, tmp_path):
    """``fly --log-dir A`` beside ``dsam-sitl --log-dir B``: ``review A --truth B``."""
    comp = tmp_path / "a"
    shutil.copytree(flight / "companion", comp)
    res = _run(
        "dsam-companion", "review", str(comp), "--campaign", str(flight / "params" / "campaign.toml"),
        "--truth", str(flight / "sitl"),
    )  # fmt: skip
    assert res.returncode == 0, res.stderr
    m = json.loads((comp / "review" / "metrics.json").read_text())
    assert m["source"] == "truth"
    assert _shared(m) == _shared(json.loads((flight / "metrics.json").read_text()))


@pytest.mark.parametrize("case", ["missing", "empty", "no_campaign", "bad_truth"])
def test_review_of_a_bad_logdir_is_one_line_and_creates_nothing(flight, tmp_path, case):
    comp = tmp_path / "c"
    args = {
        "missing": [str(tmp_path / "nowhere")],
        "empty": [str(tmp_path)],
        "no_campaign": [str(comp)],
        "bad_truth": [str(comp), "--campaign", CAMPAIGN, "--truth", str(tmp_path)],
    }[case]
    if case in ("no_campaign", "bad_truth"):
        shutil.copytree(flight / "companion", comp)
    before = sorted(tmp_path.rglob("*"))
    res = _run("dsam-companion", "review", *args)
    assert res.returncode == 2
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("dsam-companion review: "), res.stderr
    assert "Traceback" not in res.stderr and res.stdout == ""
    assert sorted(tmp_path.rglob("*")) == before


def test_review_without_the_plotting_extra_is_one_line(flight, tmp_path):
    """An installation without matplotlib (the Pi's): a stand-in package that fails to import
    as a missing one does, first on the path."""
    fake = tmp_path / "site" / "matplotlib"
    fake.mkdir(parents=True)
    (fake / "__init__.py").write_text("raise ModuleNotFoundError(\"No module named 'matplotlib'\")\n")
    res = _run(
        "dsam-companion", "review", str(flight), env={**os.environ, "PYTHONPATH": str(tmp_path / "site")}
    )
    assert res.returncode == 2
    assert (
        res.stderr.strip()
        == "dsam-companion review needs the plotting extra: pip install 'dsam_companion[sim]'"
    )
    assert not (flight / "review").exists()


def test_mcap_export_of_a_flight_reads_back_every_tlog_message_once(flight, tmp_path):
    from mcap.reader import make_reader

    out = tmp_path / "flight.mcap"
    res = _run("dsam-companion", "export", str(flight), "--mcap", "--out", str(out))
    assert res.returncode == 0, res.stderr
    frames: dict[str, Counter] = {}
    last: dict[str, int] = {}
    per_topic = Counter()
    with open(out, "rb") as fh:
        reader = make_reader(fh)
        for schema, channel, msg in reader.iter_messages(log_time_order=False):
            assert schema.encoding == "jsonschema" and channel.message_encoding == "json"
            assert msg.log_time >= last.get(channel.topic, 0), channel.topic  # monotonic per channel
            last[channel.topic] = msg.log_time
            per_topic[channel.topic] += 1
            part = channel.topic.split("/")[1]
            if "/mavlink/" in channel.topic:
                body = json.loads(msg.data)
                frames.setdefault(part, Counter())[(msg.log_time // 1000, body["_frame_hex"])] += 1
    for part in ("companion", "sitl"):
        want = Counter((t, f.hex()) for t, f in iter_tlog(flight / part / "flight.tlog"))
        assert sum(want.values()) > 10_000
        assert frames[part] == want  # every frame once, with its tlog time, byte for byte
    logs = {
        "companion": read_structured_log(flight / "companion"),
        "sitl": read_structured_log(flight / "sitl"),
    }
    for part, channels in logs.items():
        for name, data in channels.items():
            assert per_topic[f"/{part}/{name}"] == len(data)
    assert per_topic["/sitl/truth"] > 0


def test_mcap_export_decodes_the_fields_as_mavlogdump_does(flight, tmp_path):
    """Every MAVLink message of the companion-only export against the standard tool's JSON dump
    of the same tlog (``mavlogdump.py --dialect dsam --format json``): same messages per type,
    in order, same fields and values, same time."""
    from mcap.reader import make_reader

    from dsam_companion.io.dialect import install_dialect

    install_dialect()
    out = tmp_path / "c.mcap"
    comp = tmp_path / "companion"
    shutil.copytree(flight / "companion", comp)
    assert _run("dsam-companion", "export", str(comp), "--mcap", "--out", str(out)).returncode == 0
    got: dict[str, list] = {}
    with open(out, "rb") as fh:
        for _, channel, m in make_reader(fh).iter_messages(log_time_order=False):
            if "/mavlink/" in channel.topic:
                body = {k: v for k, v in json.loads(m.data).items() if not k.startswith("_")}
                got.setdefault(channel.topic.rsplit("/", 1)[1], []).append((m.log_time, body))
    dump = _run("mavlogdump.py", "--dialect", "dsam", "--format", "json", str(comp / "flight.tlog"))
    assert dump.returncode == 0, dump.stderr
    want: dict[str, list] = {}
    for line in dump.stdout.splitlines():
        d = json.loads(line)
        want.setdefault(d["meta"]["type"], []).append((d["meta"]["timestamp"], d["data"]))
    assert sorted(got) == sorted(want) and sum(len(v) for v in want.values()) > 10_000
    for name, msgs in want.items():
        mine = sorted(got[name], key=lambda x: x[0])  # mavlogdump: file order; the MCAP: time order
        msgs = sorted(msgs, key=lambda x: x[0])
        assert len(mine) == len(msgs), name
        for (t_ns, body), (t_s, data) in zip(mine, msgs, strict=True):
            assert t_ns / 1e9 == pytest.approx(t_s, abs=2e-6)
            assert body == _nan_as_null(data), name  # JSON has no NaN: the export writes null


def _nan_as_null(v):
    if isinstance(v, float) and v != v:
        return None
    if isinstance(v, list):
        return [_nan_as_null(x) for x in v]
    if isinstance(v, dict):
        return {k: _nan_as_null(x) for k, x in v.items()}
    return v


def test_compare_flight_directories_side_by_side(flight, tmp_path):
    comp = tmp_path / "vehicle"
    shutil.copytree(flight / "companion", comp)
    camp = str(flight / "params" / "campaign.toml")
    assert _run("dsam-companion", "review", str(comp), "--campaign", camp).returncode == 0
    res = _run("dsam-sim", "compare", str(flight), str(comp), "--out", str(tmp_path / "cmp"))
    assert res.returncode == 0, res.stderr
    table = (tmp_path / "cmp" / "comparison.md").read_text()
    rows = [
        line
        for line in table.splitlines()
        if line.startswith(f"| {flight.name} |") or line.startswith("| vehicle |")
    ]
    assert len(rows) == 2
    own = json.loads((flight / "metrics.json").read_text())
    assert f"| {100 * own['ee_pos_rmse_m']:.2f} |" in rows[0]
    assert "metrics from the estimate" in table and "metrics from the truth" in table
    assert (tmp_path / "cmp" / "figures" / "ee_abs_errors.png").stat().st_size > 10_000
    bad = _run("dsam-sim", "compare", str(flight), str(tmp_path / "cmp"), "--out", str(tmp_path / "x"))
    assert bad.returncode == 2 and len(bad.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_a_broken_add_on_command_never_stops_the_companion_cli(monkeypatch, capsys):
    """An entry point of the dsam_companion.commands group that fails to load: ``fly`` and the
    rest still parse, the broken command says why in one line."""
    from dsam_companion.runtime import cli

    class Broken:
        name = "review"

        def load(self):
            raise RuntimeError("boom")

    monkeypatch.setattr("importlib.metadata.entry_points", lambda group: [Broken()])
    args = cli.build_parser().parse_args(["fly", "--campaign", "x", "--log-dir", str(Path.cwd())])
    assert args.cmd == "fly"
    assert cli.main(["review"]) == 2
    assert (
        capsys.readouterr().err.strip() == "dsam-companion review: not available in this installation (boom)"
    )
