"""The arm's servo model and the whole-body laws fed back what the companion measures of the
joints: the encoders (200 Hz, 5 ms late, 12-bit, held between samples at the 500 Hz frames) through
the core's joint tracker, not the plant's joints."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.config.controller import load_controller
from dsam_companion.config.experiment import load_experiment
from dsam_companion.config.sitl import load_sitl
from dsam_companion.control.servo_model import ServoModel, joint_inertias_kgm2
from dsam_companion.runtime.frames import JointTracker
from experiments.runner import apply_case, run_experiment
from sitl.servos import ServoPair

from .servo_joint import FRAME_S, SUBSTEP_S, quiet_vehicle, servo_frame

PREFIX_S = 3.5  # two and a half swing periods at 1 Hz after the 1 s ramp


_vehicle = quiet_vehicle


def test_the_servo_model_on_encoder_joints_predicts_the_servos_acceleration():
    """A free joint of the nominal arm on the SITL's servo, +-45 deg at 1 Hz sent with the inverse
    lead; the model is given the joints as the core measures them (the SITL's encoder: 200 Hz,
    5 ms late, 4096 ticks a turn; held at the 500 Hz frames; the core's alpha-beta tracker). Its
    acceleration must still follow the servo's: the tracker's rate lags the joint by about 24 ms,
    and pulled towards it the model's acceleration error exceeded the acceleration itself."""
    vehicle = _vehicle()
    sitl = load_sitl("default")
    model = ServoModel(load_controller("sim").servo_model, vehicle)
    servo = ServoPair(sitl.servos, vehicle)
    inertia = joint_inertias_kgm2(vehicle)
    enc = sitl.joint_encoders
    tick_rad = sitl.servos.tick_rad
    every = round(1.0 / (enc.rate_hz * 1e-3))  # plant steps between encoder samples
    h, dt = SUBSTEP_S, FRAME_S
    w = 2 * np.pi * 1.0
    eta, eta_dot = np.zeros(2), np.zeros(2)
    servo.reset(eta, [0.0, 0.0])
    model.reset(eta)
    tracker = JointTracker()
    samples: list[tuple[float, np.ndarray]] = []  # (arrival time, quantised angles)
    held = eta.copy()
    true_acc, model_acc = [], []
    for k in range(2500):
        t = k * dt
        model_acc.append(model.acceleration().copy())
        goal = np.full(2, 0.785 * np.sin(w * t) + 0.785 * w * np.cos(w * t) / 25.0)
        servo.set_goal(goal)

        def encoder(i, eta_now, k=k, t=t):
            if (2 * k + i) % every == 0:  # an encoder sample
                samples.append((t + i * h + enc.delay_s, tick_rad * np.round(eta_now / tick_rad)))

        eta, eta_dot, acc = servo_frame(servo, eta, eta_dot, inertia, encoder)
        true_acc.append(acc)
        while samples and samples[0][0] <= t + dt + 1e-9:  # arrived by the next frame
            held = samples.pop(0)[1]
        tracker.update(t + dt, held)
        model.step(goal, tracker.eta, tracker.eta_dot, dt)
    a, m = np.array(true_acc)[500:], np.array(model_acc)[500:]
    for j in range(2):
        assert np.corrcoef(a[:, j], m[:, j])[0, 1] > 0.9
        assert np.sqrt(np.mean((a[:, j] - m[:, j]) ** 2)) < 0.4 * np.sqrt(np.mean(a[:, j] ** 2))


def test_arm_swing_02kg_1hz_on_the_estimate_whole_body_is_20_percent_below_decoupled():
    """The target on the companion core and its EKF (the SITL's IMU, mocap, encoders): over a
    3.5 s prefix of the +-45 deg, 1 Hz swing the whole-body laws with the servo model fly the end
    effector >= 20 % closer to its reference than the decoupled laws, neither saturating a rotor.
    (With the model's rate pulled towards the tracker's, whole-body flew 2.17 cm against 1.36.)"""
    exp = load_experiment("arm_swing_02kg_1hz")
    out = {}
    for coupling in ("whole-body", "decoupled"):
        case = apply_case(exp, {"scheme.coupling": coupling, "controller": "sim_thesis_servo"})
        m = run_experiment(
            case, "nmpc-ff-cindi", plots=False, duration_s=PREFIX_S, feedback="estimate"
        ).metrics
        assert not m["diverged"] and m["rotor_saturation_fraction"] == 0.0, coupling
        out[coupling] = m
    assert out["whole-body"]["ee_pos_rmse_m"] <= 0.8 * out["decoupled"]["ee_pos_rmse_m"]
    assert out["whole-body"]["ee_pos_max_m"] < out["decoupled"]["ee_pos_max_m"]


@pytest.mark.parametrize("scheme", ["nmpc-ff-cindi", "nmpc-ff-indi", "nmpc-ff"])
def test_arm_swing_05kg_2hz_on_the_estimate_does_not_diverge(scheme):
    """+-45 deg at 2 Hz with the 0.5 kg arm pitches the base at 1-2 rad/s RMS: with the frame's
    IMU sample taken at its stamp (1.5 ms late) the EKF's attitude innovations grew with the rate
    and its health test held the vehicle at about 2 s (CINDI 1.93 s, INDI 2.25 s). The
    default estimation set (``[imu] delay_s`` 1.5 ms) takes it at its own time. NMPC-FF, without inner
    loops, also needs the servo model's joint rate in its x0: planned from the tracker's rate
    (about 24 ms late) it swung the base 41 cm off by 2.4 s. No hold, no divergence over the
    first 3 s, the EE error within 20 cm (the rotors saturate a third of the ticks: 14-15 cm with
    or without the 3 s rest before it)."""
    exp = load_experiment("arm_swing_05kg_2hz")
    case = apply_case(exp, {"scheme.coupling": "whole-body", "controller": "sim_thesis_servo"})
    r = run_experiment(case, scheme, plots=False, duration_s=3.0, feedback="estimate")
    assert not r.metrics["diverged"], r.events
    assert not any("hold" in e for e in r.events), r.events
    assert r.metrics["ee_pos_max_m"] < 0.20
