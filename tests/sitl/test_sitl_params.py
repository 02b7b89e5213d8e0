"""The SITL parameter schema: presets load, every invented default is documented, bad values
give one clear error naming the key."""

from __future__ import annotations

import tomllib

import pytest

from dsam_companion.config.core import ParameterError, load_params, vary
from dsam_companion.config.search import params_dir
from dsam_companion.config.sitl import SitlParams, SurfaceParams, load_sitl

PRESETS = sorted(p.stem for p in (params_dir() / "sitl").glob("*.toml"))


def test_presets_exist_and_load():
    for name in (
        "default",
        "whiteboard_vertical",
        "whiteboard_horizontal",
        "whiteboard_inclined",
        "blackboard_vertical",
        "mismatch_5_1_2",
        "hover_disturbance",
        "physical_like",
    ):
        assert name in PRESETS
    for name in PRESETS:
        p = load_sitl(name)
        assert p.name == name
        assert p.physics.rate_hz >= 1000.0


def leaf_keys(d, prefix=""):
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else k
        if isinstance(v, dict):
            yield from leaf_keys(v, key)
        else:
            yield key


def test_every_default_value_has_an_assumption():
    with (params_dir() / "sitl" / "default.toml").open("rb") as fh:
        raw = tomllib.load(fh)
    raw.pop("assumptions")
    keys = {k for k in leaf_keys(raw) if k not in ("name", "description")}
    documented = set(load_sitl("default").assumptions)
    assert keys - documented == set()


def test_writing_surfaces_follow_the_thesis():
    v = load_sitl("whiteboard_vertical").world.surfaces[0]
    assert list(v.point_m) == [0.0, 0.95, 0.0] and list(v.unit_normal) == [0.0, -1.0, 0.0]
    assert (v.mu_static, v.mu_kinetic, v.v_crit_mps) == (0.5, 0.3, 0.1)
    h = load_sitl("whiteboard_horizontal").world.surfaces[0]
    assert h.point_m[2] == 0.01 and list(h.unit_normal) == [0.0, 0.0, 1.0]
    i = load_sitl("whiteboard_inclined").world.surfaces[0]
    assert i.unit_normal == pytest.approx([0.0, -(0.5**0.5), 0.5**0.5])
    b = load_sitl("blackboard_vertical").world.surfaces[0]
    assert b.mu_static > v.mu_static and b.mu_kinetic > v.mu_kinetic


def test_round_trip_through_a_mapping():
    p = load_sitl("mismatch_5_1_2")
    q = SitlParams.from_mapping(p.to_mapping())
    assert q.to_mapping() == p.to_mapping()
    w = load_sitl("whiteboard_vertical")
    assert SitlParams.from_mapping(w.to_mapping()).world.surfaces[0].name == "whiteboard"


def write(tmp_path, text):
    f = tmp_path / "bad.toml"
    default = (params_dir() / "sitl" / "default.toml").resolve()
    f.write_text(f'extends = "{default}"\n' + text)
    return f


@pytest.mark.parametrize(
    "text,key",
    [
        ("[mocap]\nrate_hz = 300.0\n", "mocap.rate_hz"),
        ("[physics]\nrate_hz = 500.0\n", "physics.rate_hz"),
        ('[physics]\nintegrator = "euler"\n', "physics.integrator"),
        ("[imu]\nrate_hz = 2000.0\n", "imu.rate_hz"),
        ("[mocap]\nocclusion_windows_s = [[2.0, 1.0]]\n", "mocap.occlusion_windows_s"),
        ("[mocap]\nocclusion_windows_s = [1.0, 2.0, 3.0]\n", "mocap.occlusion_windows_s"),
        ("[disturbances]\nforce_pulses = [{ t_start_s = 1.0 }]\n", "disturbances.force_pulses[0].duration_s"),
        ("[servos]\nbogus = 1\n", "servos.bogus"),
        ("[servos]\ncontrol_rate_hz = 300.0\n", "servos.control_rate_hz"),
    ],
)
def test_bad_values_name_their_key(tmp_path, text, key):
    with pytest.raises(ParameterError) as e:
        load_params(SitlParams, write(tmp_path, text))
    assert e.value.key == key


SURF = """
[[world.surfaces]]
name = "s"
point_m = [0.0, 0.0, 0.0]
normal = {normal}
tangent_u = {tangent}
half_extent_m = [1.0, 1.0]
thickness_m = 0.05
stiffness_n_per_m = 1.0e4
damping_n_s_per_m = 30.0
transition_width_m = 1.0e-4
mu_static = 0.5
mu_kinetic = {muk}
v_crit_mps = 0.1
friction_eps_mps = 1.0e-5
"""


@pytest.mark.parametrize(
    "normal,tangent,muk,key",
    [
        ("[0.0, 0.0, 0.0]", "[1.0, 0.0, 0.0]", 0.3, "world.surfaces[0].normal"),
        ("[0.0, 0.0, 1.0]", "[0.0, 0.0, 2.0]", 0.3, "world.surfaces[0].tangent_u"),
        ("[0.0, 0.0, 1.0]", "[1.0, 0.0, 0.0]", 0.7, "world.surfaces[0].mu_kinetic"),
    ],
)
def test_bad_surface_names_the_element(tmp_path, normal, tangent, muk, key):
    with pytest.raises(ParameterError) as e:
        load_params(SitlParams, write(tmp_path, SURF.format(normal=normal, tangent=tangent, muk=muk)))
    assert e.value.key == key
    assert "bad.toml" in e.value.file


def test_in_memory_variation_is_validated():
    p = load_sitl("default")
    with pytest.raises(ParameterError):
        vary(p, **{"mocap.rate_hz": 50.0})
    with pytest.raises(ParameterError):
        SurfaceParams.from_mapping({"name": "x"})
