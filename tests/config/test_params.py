"""Parameter files: every shipped file loads; every bad-input class gives one clear error that
names the file, the key and the rule; layering and assumptions work."""

from __future__ import annotations

import dataclasses
import math
import warnings
from pathlib import Path

import numpy as np
import pytest

from dsam_companion.config import (
    ControllerParams,
    Frequency,
    ParameterError,
    ParameterWarning,
    VehicleParams,
    load_controller,
    load_params,
    load_vehicle,
    params_dir,
    vary,
)

VEHICLE_FILES = sorted((params_dir() / "vehicle").glob("*.toml"))
CONTROLLER_FILES = sorted((params_dir() / "controller").glob("*.toml"))


def nominal_text() -> str:
    return (params_dir() / "vehicle" / "sim_nominal.toml").read_text()


def write(tmp_path: Path, text: str, name: str = "v.toml") -> Path:
    p = tmp_path / name
    p.write_text(text)
    return p


def load_bad_vehicle(tmp_path, text):
    path = write(tmp_path, text)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        with pytest.raises(ParameterError) as exc:
            load_params(VehicleParams, path)
    return path, exc.value


@pytest.mark.parametrize("path", VEHICLE_FILES, ids=lambda p: p.stem)
def test_every_vehicle_file_loads(path):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        v = load_vehicle(path)
    assert v.name == path.stem
    assert v.source == str(path.resolve())


@pytest.mark.parametrize("path", CONTROLLER_FILES, ids=lambda p: p.stem)
def test_every_controller_file_loads(path):
    c = load_controller(path)
    assert c.name == path.stem


def test_thesis_tables_are_in_the_files():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        sim = load_vehicle("sim_nominal")
        phys = load_vehicle("physical")
        bb = load_vehicle("blackboard")
    # Table 5-1
    assert sim.base.mass_kg == 0.775 and sim.arm.mass_kg == 0.2
    np.testing.assert_allclose(np.diag(sim.base.inertia_body_kgm2), [0.00254, 0.00220, 0.00515])
    np.testing.assert_allclose(sim.arm.p_re_arm_m, [0.19, 0, 0])
    np.testing.assert_allclose(sim.rotors.tilt_deg, [-15, 15, 15, -15])
    np.testing.assert_allclose(sim.arm.joint_max_rad, [7 * math.pi / 12, math.pi])
    # Table 5-5 and the blackboard arm
    assert phys.base.mass_kg == 0.787 and phys.arm.mass_kg == 0.02
    np.testing.assert_allclose(phys.arm.p_ra_arm_m, [0.12, 0, 0])
    np.testing.assert_allclose(bb.arm.p_re_arm_m, [0.17, 0, 0])
    # Tables 5-2 ... 5-4, 5-6 ... 5-8, B-1
    c = load_controller("sim")
    assert c.filters.f_att_cutoff == Frequency(60.0, "rad/s")
    assert c.filters.f_outer_cutoff == Frequency(30.0, "rad/s")
    assert c.rates.nmpc_rate_hz == 100.0 and c.rates.inner_rate_hz == 500.0
    assert c.nmpc.horizon_steps == 20 and c.nmpc.step_s == 0.05
    np.testing.assert_allclose(c.nmpc.weights.Q_eta, [1e-3, 10.0])
    assert c.attitude.k_q_red == 200.0 and c.attitude.k_q_yaw == 150.0
    p = load_controller("physical")
    assert p.filters.f_outer_cutoff == Frequency(6.0, "Hz")
    np.testing.assert_allclose(p.nmpc.weights.Q_p_B, [200, 200, 500])
    np.testing.assert_allclose(p.attitude.K_rate, [25, 25, 20])
    assert p.arm_model.kp_arm_per_s2 == 400.0 and p.contact.k_p_contact_n_per_m == 2.0
    assert load_controller("blackboard").filters.f_att_cutoff == Frequency(6.0, "Hz")
    b3 = load_controller("tuning_b1_3")
    np.testing.assert_allclose(b3.nmpc.weights.Q_p_E, [10, 10, 10])
    np.testing.assert_allclose(b3.nmpc.weights.Q_p_B, [200, 200, 200])


def test_frequencies_keep_their_unit():
    f = Frequency(60.0, "rad/s")
    assert f.hz == pytest.approx(60.0 / (2 * math.pi))
    assert Frequency(12.0, "Hz").rad_s == pytest.approx(24 * math.pi)
    assert str(f) == "60 rad/s"


def test_nominal_inertia_warns_about_the_triangle_inequality(tmp_path):
    with pytest.warns(ParameterWarning, match=r"base.inertia_body_kgm2.*triangle inequality"):
        load_vehicle("sim_nominal")
    # through a campaign file the warning names the file that set the inertia
    base = write(tmp_path, nominal_text(), "base.toml")
    campaign = write(tmp_path, 'extends = "base.toml"\n[arm]\nmass_kg = 0.25\n', "campaign.toml")
    with pytest.warns(ParameterWarning) as record:
        load_params(VehicleParams, campaign)
    assert [w.message.file for w in record] == [str(base.resolve())]


def test_assumptions_are_recorded():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        v = load_vehicle("sim_nominal")
    assert "rotors.thrust_coeff_n_per_rad2_s2" in v.assumptions
    assert all(isinstance(r, str) and r for r in v.assumptions.values())


# --- one error per bad-input class, naming file, key and rule --------------------------------
BAD_CASES = [
    (
        "unknown key",
        ("[arm]\nmass_kg = 0.2", "[arm]\nmass_kg = 0.2\nmas_kg = 1.0"),
        "arm.mas_kg",
        "unknown key",
    ),
    ("missing key", ("[arm]\nmass_kg = 0.2\n", "[arm]\n"), "arm.mass_kg", "missing key"),
    ("wrong type", ("[arm]\nmass_kg = 0.2", '[arm]\nmass_kg = "heavy"'), "arm.mass_kg", "must be a number"),
    (
        "wrong shape",
        ("p_br_body_m = [0.045, 0.0, -0.01]", "p_br_body_m = [0.045, 0.0]"),
        "arm.p_br_body_m",
        "shape (3)",
    ),
    (
        "ragged",
        ("p_br_body_m = [0.045, 0.0, -0.01]", "p_br_body_m = [[0.045], [0.0, 1.0]]"),
        "arm.p_br_body_m",
        "rectangular",
    ),
    (
        "non-finite",
        ("p_ra_arm_m = [0.075, 0.0, 0.0]", "p_ra_arm_m = [nan, 0.0, 0.0]"),
        "arm.p_ra_arm_m",
        "finite",
    ),
    ("infinite scalar", ("gravity_mps2 = 9.81", "gravity_mps2 = inf"), "gravity_mps2", "finite"),
    ("negative mass", ("[base]\nmass_kg = 0.775", "[base]\nmass_kg = -0.775"), "base.mass_kg", "> 0"),
    (
        "non-PD inertia",
        ("[0.0, 0.0, 0.00515],\n]\n\n[arm]", "[0.0, 0.0, -0.00515],\n]\n\n[arm]"),
        "base.inertia_body_kgm2",
        "positive definite",
    ),
    (
        "asymmetric inertia",
        (
            "[0.0, 0.00220, 0.0],\n    [0.0, 0.0, 0.00515],\n]\n\n[arm]",
            "[0.0, 0.00220, 0.0],\n    [0.001, 0.0, 0.00515],\n]\n\n[arm]",
        ),
        "base.inertia_body_kgm2",
        "symmetric",
    ),
    (
        "cannot hover",
        ("speed_max_rad_s = 2000.0", "speed_max_rad_s = 900.0"),
        "rotors.speed_max_rad_s",
        "cannot hover",
    ),
    (
        "spin not +-1",
        ("spin_dir = [-1.0, -1.0, 1.0, 1.0]", "spin_dir = [-1.0, -1.0, 1.0, 0.5]"),
        "rotors.spin_dir",
        "one of",
    ),
    (
        "joint limits",
        ("joint_min_rad = [-1.8325957145940461", "joint_min_rad = [1.9"),
        "arm.joint_max_rad",
        "exceed",
    ),
]


@pytest.mark.parametrize("case", BAD_CASES, ids=[c[0] for c in BAD_CASES])
def test_bad_vehicle_file_gives_one_clear_error(tmp_path, case):
    _, (old, new), key, rule = case
    text = nominal_text()
    assert old in text, f"test fixture out of date: {old!r}"
    path, err = load_bad_vehicle(tmp_path, text.replace(old, new, 1))
    assert err.file == str(path.resolve())
    assert err.key == key
    assert rule in err.rule
    assert str(path.resolve()) in str(err) and key in str(err)


def test_cutoff_above_nyquist_is_rejected(tmp_path):
    text = (params_dir() / "controller" / "sim.toml").read_text()
    bad = text.replace(
        'f_allo_cutoff = { value = 60.0, unit = "rad/s" }', 'f_allo_cutoff = { value = 300.0, unit = "Hz" }'
    )
    path = write(tmp_path, bad, "c.toml")
    with pytest.raises(ParameterError) as exc:
        load_params(ControllerParams, path)
    assert exc.value.key == "filters.f_allo_cutoff" and "Nyquist" in exc.value.rule
    assert exc.value.file == str(path.resolve())


def test_cutoff_without_unit_is_rejected(tmp_path):
    text = (params_dir() / "controller" / "sim.toml").read_text()
    bad = text.replace('f_att_cutoff = { value = 60.0, unit = "rad/s" }', "f_att_cutoff = 60.0")
    with pytest.raises(ParameterError, match=r"'filters.f_att_cutoff': must be a frequency with its unit"):
        load_params(ControllerParams, write(tmp_path, bad, "c.toml"))
    bad = text.replace(
        'f_att_cutoff = { value = 60.0, unit = "rad/s" }', 'f_att_cutoff = { value = 60.0, unit = "rpm" }'
    )
    with pytest.raises(ParameterError, match="unit must be one of"):
        load_params(ControllerParams, write(tmp_path, bad, "c.toml"))


def test_rates_must_be_whole_multiples(tmp_path):
    text = (params_dir() / "controller" / "sim.toml").read_text()
    bad = text.replace("inner_rate_hz = 500.0", "inner_rate_hz = 450.0")
    with pytest.raises(ParameterError, match="rates.inner_rate_hz"):
        load_params(ControllerParams, write(tmp_path, bad, "c.toml"))


def test_layering_overrides_and_names_the_file_that_set_the_key(tmp_path):
    write(tmp_path, nominal_text(), "base.toml")
    campaign = write(
        tmp_path, 'extends = "base.toml"\nname = "campaign"\n[arm]\nmass_kg = 0.25\n', "campaign.toml"
    )
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        v = load_params(VehicleParams, campaign)
    assert v.arm.mass_kg == 0.25 and v.base.mass_kg == 0.775 and v.name == "campaign"
    bad = write(tmp_path, 'extends = "base.toml"\n[arm]\nmass_kg = -1.0\n', "bad_campaign.toml")
    with pytest.raises(ParameterError) as exc, warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        load_params(VehicleParams, bad)
    assert exc.value.file == str(bad.resolve()) and exc.value.key == "arm.mass_kg"
    # an error in a key the campaign did not touch names the base file
    broken_base = write(tmp_path, nominal_text().replace("mass_kg = 0.775", "mass_kg = 0.0"), "base2.toml")
    child = write(tmp_path, 'extends = "base2.toml"\n[arm]\nmass_kg = 0.25\n', "child.toml")
    with pytest.raises(ParameterError) as exc:
        load_params(VehicleParams, child)
    assert exc.value.file == str(broken_base.resolve()) and exc.value.key == "base.mass_kg"


def test_layering_errors(tmp_path):
    write(tmp_path, 'extends = "b.toml"\n', "a.toml")
    write(tmp_path, 'extends = "a.toml"\n', "b.toml")
    with pytest.raises(ParameterError, match="circular"):
        load_params(VehicleParams, tmp_path / "a.toml")
    write(tmp_path, 'extends = "missing.toml"\n', "c.toml")
    with pytest.raises(ParameterError, match="file not found"):
        load_params(VehicleParams, tmp_path / "c.toml")
    write(tmp_path, "name = [unclosed\n", "d.toml")
    with pytest.raises(ParameterError, match="not valid TOML"):
        load_params(VehicleParams, tmp_path / "d.toml")


def test_assumption_on_a_missing_key_is_rejected(tmp_path):
    text = nominal_text() + '"rotors.no_such_key" = "a reason"\n'
    path, err = load_bad_vehicle(tmp_path, text)
    assert err.key == "assumptions.rotors.no_such_key" and "does not exist" in err.rule
    text = nominal_text().replace(
        '"rotors.inertia_kgm2" = "not in the thesis; propeller plus motor bell of a 5-inch rotor"',
        '"rotors.inertia_kgm2" = ""',
    )
    with pytest.raises(ParameterError, match="non-empty"):
        load_params(VehicleParams, write(tmp_path, text))


def test_in_memory_variation_is_validated_the_same_way():
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        v = load_vehicle("sim_nominal")
        heavier = vary(
            v,
            **{
                "arm.mass_kg": 0.25,
                "rotors.thrust_coeff_n_per_rad2_s2": 1.1 * v.rotors.thrust_coeff_n_per_rad2_s2,
            },
        )
        assert heavier.arm.mass_kg == 0.25 and v.arm.mass_kg == 0.2
        with pytest.raises(
            ParameterError, match=r"<in-memory>: 'arm.inertia_arm_kgm2': must have shape \(3, 3\)"
        ):
            vary(v, **{"arm.inertia_arm_kgm2": [1.0, 2.0, 3.0]})
        with pytest.raises(ParameterError, match="cannot hover"):
            dataclasses.replace(v, gravity_mps2=100.0)
    assert not heavier.arm.p_br_body_m.flags.writeable


def test_unknown_parameter_set_name_lists_the_available_ones():
    with pytest.raises(ParameterError, match="available: .*sim_nominal"):
        load_vehicle("no_such_vehicle")


# ------------------------------------------------------------------------------------------------
# the scheme's kind and variant
# ------------------------------------------------------------------------------------------------
def test_scheme_kind_is_parsed_once_from_the_name_and_says_which_loops_it_has():
    from dsam_companion.config.controller import SCHEME_NAMES, NmpcParams, SchemeKind

    assert SCHEME_NAMES == ("nmpc-ff", "nmpc-ff-indi", "nmpc-ff-cindi") == NmpcParams.SCHEMES
    loops = {k.value: (k.has_attitude_indi, k.has_position_indi) for k in SchemeKind}
    assert loops == {"nmpc-ff": (False, False), "nmpc-ff-indi": (True, False), "nmpc-ff-cindi": (True, True)}
    assert SchemeKind.parse("nmpc-ff-cindi") is SchemeKind.NMPC_FF_CINDI
    assert SchemeKind.parse(SchemeKind.NMPC_FF) is SchemeKind.NMPC_FF
    assert SchemeKind.NMPC_FF_INDI == "nmpc-ff-indi" and f"{SchemeKind.NMPC_FF_INDI}" == "nmpc-ff-indi"
    with pytest.raises(ValueError, match="unknown scheme 'nmpc-indi'"):
        SchemeKind.parse("nmpc-indi")


def test_scheme_variant_is_validated_and_frozen():
    from dsam_companion.config.experiment import PlanSchedule, SchemeVariant

    v = SchemeVariant()
    assert (v.coupling, v.joint_command, v.servo_lead_s, v.disturbance_model) == (
        "whole-body",
        "planned_position",
        0.04,
        None,
    )
    assert v.schedule == PlanSchedule(after_command=False, delay_ticks=1, wait_for_plan=True)
    with pytest.raises(dataclasses.FrozenInstanceError):
        v.coupling = "decoupled"
    with pytest.raises(ValueError, match="unknown coupling"):
        SchemeVariant(coupling="partial")
    with pytest.raises(ValueError, match="unknown joint_command"):
        SchemeVariant(joint_command="torque")
    with pytest.raises(TypeError, match="PlanSchedule"):
        SchemeVariant(schedule={"after_command": True})
    for bad in (0, 1.5, True):
        with pytest.raises(ValueError, match="delay_ticks must be an integer"):
            PlanSchedule(after_command=True, delay_ticks=bad)
    with pytest.raises(ValueError, match="needs after_command"):
        PlanSchedule(delay_ticks=2)
    assert SchemeVariant(arm_correction=0, servo_lead_s=0).arm_correction is False


def test_scheme_variant_is_checked_against_the_controller():
    from dsam_companion.config.controller import SchemeKind
    from dsam_companion.config.experiment import PlanSchedule, SchemeVariant

    c = load_controller("sim")
    SchemeVariant().check(c)
    SchemeVariant(schedule=PlanSchedule(True, c.rates.inner_ticks_per_nmpc)).check(c)
    with pytest.raises(ValueError, match="delay_ticks must be an integer in"):
        SchemeVariant(schedule=PlanSchedule(True, c.rates.inner_ticks_per_nmpc + 1)).check(c)
    with pytest.raises(ValueError, match="servo_lead_s"):
        SchemeVariant(servo_lead_s=c.nmpc.step_s * (c.nmpc.horizon_steps - 1)).check(c)
    for kind in SchemeKind:
        listed = kind.value in c.nmpc.disturbance_model_schemes
        assert SchemeVariant().uses_disturbance_model(kind, c) is listed
        assert SchemeVariant(disturbance_model=not listed).uses_disturbance_model(kind, c) is not listed


def test_an_experiments_scheme_section_gives_the_variant():
    from dsam_companion.config.experiment import SchemeVariant, load_experiment

    for name in ("eight_disturbed", "ablation_arm_correction", "ablation_coupling"):
        opts = load_experiment(name).scheme
        v = opts.variant()
        assert isinstance(v, SchemeVariant)
        for field in ("coupling", "arm_correction", "joint_command", "consistent_nmpc_state"):
            assert getattr(v, field) == getattr(opts, field)
        assert (v.force_in_dynamics, v.force_in_cost) == (opts.force_in_dynamics, opts.force_in_cost)
