"""Where named parameter sets come from: $DSAM_PARAMS_DIR, the site directory, the shipped sets
(package data), the first match winning; nothing found is one clear error."""

from __future__ import annotations

from pathlib import Path

import pytest

from dsam_companion.config import search
from dsam_companion.config.core import ParameterError
from dsam_companion.config.search import available_param_sets, params_dir, resolve_param_file
from experiments import cli as sim_cli


def _write(d: Path, kind: str, name: str, text: str = "") -> Path:
    (d / kind).mkdir(parents=True, exist_ok=True)
    f = d / kind / f"{name}.toml"
    f.write_text(text)
    return f


def test_the_shipped_sets_are_package_data():
    assert (params_dir() / "vehicle" / "sim_nominal.toml").is_file()
    assert params_dir().parent.name == "dsam_companion"
    assert resolve_param_file("vehicle", "sim_nominal") == params_dir() / "vehicle" / "sim_nominal.toml"


def test_env_then_site_then_shipped(tmp_path, monkeypatch):
    env1, env2, site = tmp_path / "a", tmp_path / "b", tmp_path / "site"
    mine = _write(env2, "vehicle", "sim_nominal")  # shadows the shipped one
    only_site = _write(site, "vehicle", "lab_frame")
    shadowed = _write(site, "vehicle", "sim_nominal")
    env1.mkdir()
    monkeypatch.setenv("DSAM_PARAMS_DIR", f"{env1}:{env2}")
    monkeypatch.setattr(search, "SITE_PARAMS_DIR", site)
    assert search.params_dirs() == [env1, env2, site, params_dir()]
    assert resolve_param_file("vehicle", "sim_nominal") == mine
    assert resolve_param_file("vehicle", "lab_frame") == only_site
    assert resolve_param_file("controller", "sim") == params_dir() / "controller" / "sim.toml"
    sets = available_param_sets("vehicle")
    assert sets["sim_nominal"] == mine and sets["lab_frame"] == only_site and shadowed not in sets.values()


def test_a_missing_site_directory_is_left_out(tmp_path, monkeypatch):
    monkeypatch.delenv("DSAM_PARAMS_DIR", raising=False)
    monkeypatch.setattr(search, "SITE_PARAMS_DIR", tmp_path / "absent")
    assert search.params_dirs() == [params_dir()]


def test_an_unknown_name_lists_what_there_is(monkeypatch):
    monkeypatch.delenv("DSAM_PARAMS_DIR", raising=False)
    with pytest.raises(
        ParameterError, match=r"no vehicle parameter set named 'nope'.*available: \[.*'sim_nominal'"
    ):
        resolve_param_file("vehicle", "nope")


def test_no_sets_at_all_is_one_clear_error(tmp_path, monkeypatch, capsys):
    monkeypatch.delenv("DSAM_PARAMS_DIR", raising=False)
    monkeypatch.setattr(search, "SITE_PARAMS_DIR", tmp_path / "absent")
    monkeypatch.setattr(search, "params_dir", lambda: tmp_path / "empty")
    with pytest.raises(
        ParameterError, match="no vehicle parameter sets at all in .*installation is incomplete"
    ):
        resolve_param_file("vehicle", "sim_nominal")
    assert sim_cli.main(["list"]) == 2
    assert "no experiments in" in capsys.readouterr().err


def test_paths_inside_a_file_are_relative_to_that_file(tmp_path, monkeypatch):
    from dsam_companion.config.campaign import load_campaign
    from dsam_companion.config.vehicle import load_vehicle

    shipped = params_dir() / "campaigns" / "sitl_eight.toml"
    base_dir, lab = tmp_path / "base", tmp_path / "lab"
    (base_dir / "vehicles").mkdir(parents=True)
    lab.mkdir()
    (base_dir / "vehicles" / "mine.toml").write_text(
        f'extends = "{params_dir() / "vehicle" / "sim_nominal.toml"}"\nname = "mine"\n'
    )
    # the base sets the vehicle by a path relative to itself; the leaf, elsewhere, extends it
    (base_dir / "campaign.toml").write_text(f'extends = "{shipped}"\nvehicle = "vehicles/mine.toml"\n')
    (lab / "flight.toml").write_text('extends = "../base/campaign.toml"\nname = "lab flight"\n')
    monkeypatch.chdir("/")
    camp = load_campaign(lab / "flight.toml")
    assert Path(camp.vehicle) == base_dir / "vehicles" / "mine.toml"
    assert load_vehicle(camp.vehicle).name == "mine"
    # a name stays a name (looked up on the search path), an absolute path stays as it is
    assert load_campaign(shipped).vehicle == "sim_nominal"
