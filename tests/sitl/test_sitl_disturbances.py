"""Disturbances on the base: pulses (rect, smooth), constant wind and torque, gusts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dsam_companion.config.sitl import load_sitl
from sitl.plant import Plant
from sitl.world import Disturbances

from .conftest import nominal_vehicle, sitl


def dist(**kw):
    from dsam_companion.config.core import vary

    base = load_sitl("default").disturbances
    return Disturbances(vary(base, **kw), np.random.default_rng(0))


def test_pulse_shapes_and_constants():
    from dsam_companion.config.sitl import ForcePulseParams, TorquePulseParams

    d = dist(
        force_pulses=(
            ForcePulseParams(t_start_s=1.0, duration_s=0.5, force_world_n=[2.0, 0.0, 0.0], shape="rect"),
            ForcePulseParams(t_start_s=2.0, duration_s=1.0, force_world_n=[0.0, -1.0, 0.0], shape="smooth"),
        ),
        torque_pulses=(
            TorquePulseParams(t_start_s=0.5, duration_s=0.1, torque_body_nm=[0, 0, 0.05], shape="rect"),
        ),
        wind_force_world_n=[0.1, 0.0, 0.0],
        constant_torque_body_nm=[0.0, 0.01, 0.0],
    )
    F, T = d.sample(0.0, 1e-3)
    assert F == pytest.approx((0.1, 0.0, 0.0)) and T == pytest.approx((0.0, 0.01, 0.0))
    assert d.sample(1.2, 1e-3)[0] == pytest.approx((2.1, 0.0, 0.0))
    assert d.sample(1.5, 1e-3)[0] == pytest.approx((0.1, 0.0, 0.0))  # [start, end)
    assert d.sample(2.5, 1e-3)[0] == pytest.approx((0.1, -1.0, 0.0))  # smooth peak at mid
    assert d.sample(2.25, 1e-3)[0][1] == pytest.approx(-0.5)  # sin^2(pi/4)
    assert d.sample(0.55, 1e-3)[1] == pytest.approx((0.0, 0.01, 0.05))


def test_gusts_have_the_configured_std_and_correlation_time():
    T = 0.2
    d = dist(gust_std_n=[0.3, 0.0, 0.1], gust_time_constant_s=T)
    h = 1e-2
    x = np.array([d.sample(k * h, h)[0] for k in range(40000)])
    assert abs(np.std(x[:, 0]) - 0.3) < 0.03
    assert abs(np.std(x[:, 2]) - 0.1) < 0.01
    assert np.all(x[:, 1] == 0.0)
    lag = round(T / h)
    r = np.corrcoef(x[:-lag, 0], x[lag:, 0])[0, 1]
    assert abs(r - math.exp(-1.0)) < 0.05


def test_pulse_acts_on_the_plant_with_its_truth_recorded():
    params = sitl("hover_disturbance")
    plant = Plant(nominal_vehicle(), params, seed=0)
    w = plant.hover_rotor_speeds()
    plant.step(w, None, 3.5)
    s = plant.state
    assert s.disturbance_force_world_n[0] == pytest.approx(2.0 * math.sin(math.pi * 0.499) ** 2, rel=1e-2)
    b = plant.sensors()
    assert np.max(b.truth.disturbance_force_world_n[:, 0]) > 1.9
