"""The blackboard experiment (5-2-4) in the SITL: the light crayon arm's servos settle with the
preset's gains (the default ones, sized for the 0.2 kg arm, limit-cycle on it), and NMPC-FF-CINDI
approaches the board and presses with about the 1 N asked."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle
from experiments.runner import run_experiment

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


def servo_step(sitl_name: str, goal=(0.3, -0.9), duration_s: float = 1.5):
    """Hovering plant (rotors held at the hover speeds), joints commanded to ``goal``; returns the
    joint angles and the servo's encoder-velocity estimates per 2 ms step."""
    from sitl.plant import Plant

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        vehicle = load_vehicle("blackboard")
    plant = Plant(vehicle, load_sitl(sitl_name), seed=0)
    plant.reset(np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0], np.zeros(8))
    w = plant.state.rotor_speed_rad_s.copy()
    eta, eta_dot, vel_est = [], [], []
    for _ in range(int(duration_s / 0.002)):
        plant.step(w, list(goal), dt_s=0.002)
        st = plant.state
        eta.append(st.q[7:9].copy())
        eta_dot.append(st.v[6:8].copy())
        vel_est.append(st.servo["velocity_estimate_rad_s"].copy())
    return np.array(eta), np.array(eta_dot), np.array(vel_est)


def test_blackboard_servos_settle_on_the_light_arm():
    eta, eta_dot, _ = servo_step("blackboard_vertical")
    last = slice(-250, None)  # the last 0.5 s
    np.testing.assert_allclose(eta[last].mean(axis=0), [0.3, -0.9], atol=0.01)
    assert np.abs(eta[last] - [0.3, -0.9]).max() < 0.02
    assert np.abs(eta_dot[last]).max() < 0.5


def test_default_servo_gains_limit_cycle_on_the_light_arm():
    """Why the preset scales the gains: on the 0.02 kg arm the default velocity loop runs far
    above its 40 Hz velocity filter and oscillates (the joint never settles)."""
    eta, eta_dot, _ = servo_step("default")
    last = slice(-250, None)
    assert np.abs(eta_dot[last]).max() > 5.0
    assert np.abs(eta[last, 1] + 0.9).max() > 0.05


def test_cindi_presses_on_the_blackboard_with_about_the_reference_force():
    """The move (3 s), the approach from the 3.5 cm stand-off at 1 cm/s (touch at about 6.5 s),
    the force ramp and the hold before the line (at 8 s): no divergence, EE within a few cm, true normal
    force near the 1 N reference once the impact transient is over."""
    exp = load_experiment("blackboard_line")
    res = run_experiment(exp, "nmpc-ff-cindi", duration_s=8.0)
    m = res.metrics
    assert not m["diverged"]
    assert m["ee_pos_max_m"] < 0.05
    assert 0.8 < m["force_normal_mean_n"] < 1.4
    assert m["rotor_saturation_fraction"] < 0.05
