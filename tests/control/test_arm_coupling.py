"""Arm coupling that helps: the whole-body laws with the joint acceleration the position servos
produce (the servo model, controller ``[servo_model] arm_acceleration = "servo"``) instead of the
PD arm model 4-37, on the arm-swing experiments (truth feedback, Dynamixel-like servos)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from dsam_companion.config.controller import load_controller
from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.control.servo_model import ServoModel, joint_inertias_kgm2
from experiments.runner import apply_case, run_experiment
from sitl.servos import ServoPair

PREFIX_S = 5.0  # four swing periods at 1 Hz after the 1 s ramp


def _vehicle(name="sim_nominal"):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle(name)


def test_the_servo_model_predicts_the_plants_servo_on_a_free_joint():
    """Both cascades on a joint of the arm's inertia (no gravity): the model's acceleration
    follows the SITL servo's (sitl/servos.py, configured with the same control table)."""
    vehicle = _vehicle()
    model = ServoModel(load_controller("sim").servo_model, vehicle)
    servo = ServoPair(load_sitl("default").servos, vehicle)
    inertia = joint_inertias_kgm2(vehicle)
    h, dt = 1e-3, 2e-3
    eta, eta_dot = np.zeros(2), np.zeros(2)
    servo.reset(eta, [0.0, 0.0])
    model.reset(eta)
    true_acc, model_acc = [], []
    for k in range(2000):
        t = k * dt
        goal = 0.6 * np.sin(2 * np.pi * 1.0 * t) * np.array([1.0, 1.0])
        model_acc.append(model.acceleration().copy())
        servo.set_goal(goal)
        acc = np.zeros(2)
        for _ in range(2):
            servo.control(eta)
            servo.advance_torque(h)
            a = np.array(servo.joint_torque(eta, eta_dot)) / inertia
            eta, eta_dot = eta + h * eta_dot + 0.5 * h * h * a, eta_dot + h * a
            acc += a / 2
        true_acc.append(acc)
        model.step(goal, eta, eta_dot, dt)
    a, m = np.array(true_acc)[500:], np.array(model_acc)[500:]
    for j in range(2):
        assert np.corrcoef(a[:, j], m[:, j])[0, 1] > 0.95
        assert np.sqrt(np.mean((a[:, j] - m[:, j]) ** 2)) < 0.3 * np.sqrt(np.mean(a[:, j] ** 2))


def test_the_servo_model_is_parameters_of_the_controller_file():
    c = load_controller("sim_thesis_servo")
    assert c.servo_model.arm_acceleration == "servo"
    assert load_controller("sim").servo_model.arm_acceleration == "pd_model"  # the thesis


@pytest.fixture(scope="module")
def swing_02kg():
    exp = load_experiment("arm_swing_02kg_1hz")
    out = {}
    for coupling, controller in (
        ("whole-body", "sim_thesis_servo"),
        ("whole-body", "sim_thesis"),
        ("decoupled", "sim_thesis_servo"),
    ):
        case = apply_case(exp, {"scheme.coupling": coupling, "controller": controller})
        out[coupling, controller] = run_experiment(
            case, "nmpc-ff-cindi", plots=False, duration_s=PREFIX_S
        ).metrics
    return out


def test_arm_swing_02kg_1hz_the_servo_model_makes_whole_body_help(swing_02kg):
    servo = swing_02kg["whole-body", "sim_thesis_servo"]
    pd = swing_02kg["whole-body", "sim_thesis"]
    decoupled = swing_02kg["decoupled", "sim_thesis_servo"]
    for m in (servo, pd, decoupled):
        assert not m["diverged"] and m["rotor_saturation_fraction"] == 0.0
    assert servo["ee_pos_rmse_m"] <= 0.8 * pd["ee_pos_rmse_m"]  # >= 20 % below the PD arm model's
    assert servo["ee_pos_rmse_m"] < decoupled["ee_pos_rmse_m"]  # and below the decoupled laws'
    assert servo["ee_pos_max_m"] < decoupled["ee_pos_max_m"]


def test_arm_swing_05kg_2hz_whole_body_with_the_servo_model_does_not_diverge():
    exp = load_experiment("arm_swing_05kg_2hz")
    case = apply_case(exp, {"scheme.coupling": "whole-body", "controller": "sim_thesis_servo"})
    m = run_experiment(case, "nmpc-ff-cindi", plots=False, duration_s=PREFIX_S).metrics
    assert not m["diverged"]
    assert m["ee_pos_max_m"] < 0.3
