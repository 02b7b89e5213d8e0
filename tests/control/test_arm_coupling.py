"""Arm coupling that helps: the whole-body laws with the joint acceleration the position servos
produce (the servo model, controller ``[servo_model] arm_acceleration = "servo"``) instead of the
PD arm model 4-37, and the servos sent the goal under which they follow the joint reference
(``goal = "reference_inverse"``), on the arm-swing experiments (truth feedback, Dynamixel-like
servos)."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.config.controller import load_controller
from dsam_companion.config.core import ParameterError
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.sitl import load_sitl
from dsam_companion.control.servo_model import ServoModel, inverse_goal, joint_inertias_kgm2, plan_joints_at
from experiments.runner import apply_case, run_experiment
from sitl.servos import ServoPair

from .servo_joint import FRAME_S, quiet_vehicle, servo_frame

PREFIX_S = 5.0  # four swing periods at 1 Hz after the 1 s ramp
STEP_S = 0.05  # the plan's (and its reference's) stage spacing, params/controller/sim.toml


_vehicle = quiet_vehicle


def test_the_servo_model_predicts_the_plants_servo_on_a_free_joint():
    """Both cascades on a joint of the arm's inertia (no gravity): the model's acceleration
    follows the SITL servo's (sitl/servos.py, configured with the same control table)."""
    vehicle = _vehicle()
    model = ServoModel(load_controller("sim").servo_model, vehicle)
    servo = ServoPair(load_sitl("default").servos, vehicle)
    inertia = joint_inertias_kgm2(vehicle)
    dt = FRAME_S
    eta, eta_dot = np.zeros(2), np.zeros(2)
    servo.reset(eta, [0.0, 0.0])
    model.reset(eta)
    true_acc, model_acc = [], []
    for k in range(2000):
        t = k * dt
        goal = 0.6 * np.sin(2 * np.pi * 1.0 * t) * np.array([1.0, 1.0])
        model_acc.append(model.acceleration().copy())
        servo.set_goal(goal)
        eta, eta_dot, acc = servo_frame(servo, eta, eta_dot, inertia)
        true_acc.append(acc)
        model.step(goal, eta, eta_dot, dt)
    a, m = np.array(true_acc)[500:], np.array(model_acc)[500:]
    for j in range(2):
        assert np.corrcoef(a[:, j], m[:, j])[0, 1] > 0.95
        assert np.sqrt(np.mean((a[:, j] - m[:, j]) ** 2)) < 0.3 * np.sqrt(np.mean(a[:, j] ** 2))


def _sinusoid_states(t0_s, amplitude_rad, freq_hz, n=21):
    """(n, 17) states STEP_S apart whose joints follow amplitude sin(2 pi f t) from t0_s."""
    w = 2 * np.pi * freq_hz
    t = t0_s + STEP_S * np.arange(n)
    x = np.zeros((n, 17))
    x[:, 13:15] = (amplitude_rad * np.sin(w * t))[:, None]
    x[:, 15:17] = (amplitude_rad * w * np.cos(w * t))[:, None]
    return x


def test_plan_joints_between_stages_are_the_cubic_through_angle_and_rate():
    x = _sinusoid_states(0.0, 0.3, 1.0)
    x[:, 13] = 2.0 * np.arange(21) ** 3 * STEP_S**3 - np.arange(21) * STEP_S  # a cubic in t on joint 1
    x[:, 15] = 6.0 * (np.arange(21) * STEP_S) ** 2 - 1.0
    eta, eta_dot = plan_joints_at(x, np.array([2.37, 20.0]), STEP_S)
    t = 2.37 * STEP_S
    assert eta[0] == pytest.approx(2.0 * t**3 - t, abs=1e-12)
    assert eta_dot[0] == pytest.approx(6.0 * t**2 - 1.0, abs=1e-9)
    assert eta[1] == pytest.approx(x[20, 14]) and eta_dot[1] == pytest.approx(x[20, 16])  # held at the end


def _servo_tracking_error(goal_of_time, vehicle, amplitude_rad, freq_hz):
    """RMS error (rad, per joint) of the SITL's servo (sitl/servos.py) on a free joint following
    amplitude sin(2 pi f t), fed goal_of_time(t) every 2 ms, after the first 2 s."""
    servo = ServoPair(load_sitl("default").servos, vehicle)
    inertia = joint_inertias_kgm2(vehicle)
    dt = FRAME_S
    eta, eta_dot = np.zeros(2), np.zeros(2)
    servo.reset(eta, [0.0, 0.0])
    errors = []
    for k in range(3000):
        t = k * dt
        servo.set_goal(goal_of_time(t))
        eta, eta_dot, _ = servo_frame(servo, eta, eta_dot, inertia)
        if t >= 2.0:
            errors.append(eta - amplitude_rad * np.sin(2 * np.pi * freq_hz * (t + dt)))
    return np.sqrt(np.mean(np.square(errors), axis=0))


def test_the_inverse_goal_makes_the_servo_follow_the_swing_the_lead_leaves_behind():
    """+-45 deg at 1 Hz asks 4.93 rad/s of a 4.8 rad/s servo: the inverse goal (angle + rate /
    k_pos) follows it within 0.01 rad RMS, under a third of the 40 ms plan lead's error."""
    vehicle = _vehicle()
    params = load_controller("sim_thesis_servo").servo_model
    assert params.goal == "reference_inverse"
    amplitude, f = np.pi / 4, 1.0

    def inverse(t):
        return inverse_goal(params, _sinusoid_states(t, amplitude, f), 2e-3, STEP_S)

    def lead(t):
        return np.full(2, amplitude * np.sin(2 * np.pi * f * (t + 2e-3 + 0.04)))

    e_inverse = _servo_tracking_error(inverse, vehicle, amplitude, f)
    e_lead = _servo_tracking_error(lead, vehicle, amplitude, f)
    assert np.all(e_inverse < 0.01)
    assert np.all(e_inverse < e_lead / 3)


def test_the_servo_model_is_parameters_of_the_controller_file():
    c = load_controller("sim_thesis_servo")
    assert c.servo_model.arm_acceleration == "servo"
    assert load_controller("sim").servo_model.arm_acceleration == "pd_model"  # the thesis
    assert load_controller("sim").servo_model.goal == "plan_lead"


def test_a_bad_servo_goal_is_one_error_naming_file_and_key(tmp_path):
    f = tmp_path / "bad.toml"
    shipped = _shipped("sim_thesis_servo")
    f.write_text(f'extends = "{shipped}"\n[servo_model]\ngoal = "ahead"\n')
    with pytest.raises(ParameterError) as err:
        load_controller(str(f))
    assert "bad.toml" in str(err.value) and "servo_model.goal" in str(err.value)


def _shipped(name):
    from dsam_companion.config.search import params_dir

    return str(params_dir() / "controller" / f"{name}.toml")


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


def test_arm_swing_02kg_1hz_whole_body_is_20_percent_below_decoupled(swing_02kg):
    """The target: with the servos sent the reference inverse (both couplings) the joints follow
    the swing, and the whole-body laws' base coupling puts the EE RMSE >= 20 % below the
    decoupled laws', neither saturating a rotor; and below the PD arm model's whole-body laws."""
    servo = swing_02kg["whole-body", "sim_thesis_servo"]
    pd = swing_02kg["whole-body", "sim_thesis"]
    decoupled = swing_02kg["decoupled", "sim_thesis_servo"]
    for m in (servo, pd, decoupled):
        assert not m["diverged"] and m["rotor_saturation_fraction"] == 0.0
    assert servo["ee_pos_rmse_m"] <= 0.8 * decoupled["ee_pos_rmse_m"]
    assert servo["ee_pos_rmse_m"] <= 0.8 * pd["ee_pos_rmse_m"]
    assert servo["ee_pos_max_m"] < decoupled["ee_pos_max_m"]


@pytest.mark.parametrize("coupling", ["whole-body", "decoupled"])
def test_arm_swing_05kg_2hz_does_not_diverge(coupling):
    """+-45 deg at 2 Hz asks 9.9 rad/s of a 4.8 rad/s servo: no goal makes the joints follow (the
    reference's rate is over followable_rate_rad_s: the plan lead is flown), but neither coupling
    may diverge."""
    exp = load_experiment("arm_swing_05kg_2hz")
    case = apply_case(exp, {"scheme.coupling": coupling, "controller": "sim_thesis_servo"})
    m = run_experiment(case, "nmpc-ff-cindi", plots=False, duration_s=PREFIX_S).metrics
    assert not m["diverged"]  # (diverged: EE error > 1 m, tilt > 80 deg or a non-finite state)
    if coupling == "whole-body":
        assert m["ee_pos_max_m"] < 0.3  # the decoupled laws' swing reaches 0.55 m
