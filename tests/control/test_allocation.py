"""Newton allocation with the spin-up term (4-63 ... 4-70): accuracy, saturation, fallback."""

import numpy as np
import pytest

from dsam_companion.config.controller import load_controller
from dsam_companion.config.vehicle import load_vehicle
from dsam_companion.control.allocation import NewtonAllocator
from dsam_companion.model.rotors import rotor_maps

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("sim_nominal")


@pytest.fixture(scope="module")
def alloc(vehicle):
    return NewtonAllocator.from_params(vehicle, load_controller("sim").allocation)


def delivered(vehicle, w, w_f):
    """What the rotors produce per 2-29 with the first-order motor model 4-66, computed here from
    the rotor maps and the time constants (not from the allocator's internals)."""
    maps = rotor_maps(vehicle)
    w_dot = (w - w_f) / vehicle.rotors.time_constant_s
    return maps.G1_tilde @ (w * w) + maps.G2_tilde @ w_dot


def test_allocator_reads_the_parameters(alloc, vehicle):
    assert alloc.tolerance == 1e-3
    assert alloc.max_iterations == 10
    assert alloc.speed_max == vehicle.rotors.speed_max_rad_s


@pytest.mark.parametrize("seed", range(6))
def test_feasible_requests_are_met_to_1e_6(alloc, vehicle, seed):
    rng = np.random.default_rng(seed)
    w_true = 1000.0 + 150.0 * rng.standard_normal(4)
    w_f = w_true + 60.0 * rng.standard_normal(4)  # the motors lag: a real spin-up term
    mu = delivered(vehicle, w_true, w_f)
    res = alloc.allocate(mu, w_f)
    assert res.converged and not res.used_fallback
    assert 1 <= res.iterations <= 10
    assert not res.any_saturated and res.yaw_scale == 1.0
    np.testing.assert_allclose(delivered(vehicle, res.rotor_speeds_rad_s, w_f), mu, rtol=0, atol=1e-6)
    np.testing.assert_allclose(res.rotor_speeds_rad_s, w_true, atol=1e-6)
    np.testing.assert_allclose(res.residual, 0.0, atol=1e-6)


def test_spin_up_term_changes_the_answer(alloc, vehicle):
    """The static inverse G~1^-1 misses the yaw torque by the rotors' reaction torque; Newton
    accounts for it."""
    w_true = np.array([1100.0, 900.0, 1050.0, 950.0])
    w_f = np.array([1000.0, 1000.0, 1000.0, 1000.0])
    mu = delivered(vehicle, w_true, w_f)
    w_static = np.sqrt(np.linalg.solve(rotor_maps(vehicle).G1_tilde, mu))
    miss = delivered(vehicle, w_static, w_f) - mu
    assert np.abs(miss).max() > 1e-4  # > 100 x the allocator's accuracy (measured 5e-4 N m)
    res = alloc.allocate(mu, w_f)
    np.testing.assert_allclose(delivered(vehicle, res.rotor_speeds_rad_s, w_f), mu, atol=1e-6)


def test_steady_rotors_reduce_to_the_static_inverse(alloc, vehicle):
    w = np.array([980.0, 1010.0, 1005.0, 995.0])
    mu = rotor_maps(vehicle).G1_tilde @ (w * w)
    res = alloc.allocate(mu, w)
    np.testing.assert_allclose(res.rotor_speeds_rad_s, w, atol=1e-6)


def test_too_much_thrust_saturates_at_the_maximum(alloc, vehicle):
    b = vehicle.rotors.thrust_coeff_n_per_rad2_s2
    mu = np.array([0.0, 0.0, 0.0, float(b.sum()) * 2200.0**2])
    w_f = np.full(4, 1900.0)
    res = alloc.allocate(mu, w_f)
    assert res.saturated.all()
    np.testing.assert_allclose(res.rotor_speeds_rad_s, vehicle.rotors.speed_max_rad_s)
    assert res.residual[3] < 0.0  # less thrust than asked, and said so


def test_yaw_gives_way_before_thrust_roll_and_pitch(alloc, vehicle):
    maps = rotor_maps(vehicle)
    w_hover = np.full(4, 1800.0)
    mu = maps.G1_tilde @ (w_hover * w_hover)
    mu[0] += 0.05  # some roll
    mu[2] += 0.5  # far more yaw torque than the rotors can give near full thrust
    w_f = w_hover.copy()
    res = alloc.allocate(mu, w_f)
    assert 0.0 < res.yaw_scale < 1.0
    w = res.rotor_speeds_rad_s
    assert np.all(w <= vehicle.rotors.speed_max_rad_s) and np.all(w >= vehicle.rotors.speed_min_rad_s)
    # thrust, roll and pitch are delivered (to Newton accuracy, spin-up included) ...
    got = delivered(vehicle, w, w_f)
    np.testing.assert_allclose(got[[0, 1, 3]], mu[[0, 1, 3]], atol=1e-6)
    # ... and yaw is reduced, in the asked direction
    assert 0.0 < got[2] < mu[2]
    # the scale is the largest feasible one: a rotor sits at a bound in the static solution
    w2 = np.linalg.solve(maps.G1_tilde, np.r_[mu[0], mu[1], res.yaw_scale * mu[2], mu[3]])
    assert np.isclose(w2.max(), vehicle.rotors.speed_max_rad_s**2, rtol=1e-9) or np.isclose(
        w2.min(), 0.0, atol=1e-3
    )


def test_impossible_torque_at_low_thrust_clips_at_zero_and_flags(alloc, vehicle):
    mu = np.array([0.5, 0.0, 0.0, 1.0])  # large roll torque, almost no thrust: needs negative w^2
    res = alloc.allocate(mu, np.full(4, 300.0))
    assert res.yaw_scale == 0.0
    assert res.any_saturated
    assert np.all(res.rotor_speeds_rad_s >= 0.0)
    np.testing.assert_array_equal(res.saturated, res.rotor_speeds_rad_s == 0.0)


def test_non_convergence_falls_back_to_the_static_inverse(vehicle):
    """With one iteration allowed and a large spin-up correction to make, Newton cannot meet
    the tolerance: the documented fallback sqrt(max(G~1^-1 mu, 0)) is returned."""
    maps = rotor_maps(vehicle)
    one = NewtonAllocator(
        maps.G1_tilde,
        maps.G2_tilde,
        vehicle.rotors.time_constant_s,
        vehicle.rotors.speed_min_rad_s,
        vehicle.rotors.speed_max_rad_s,
        tolerance_rad_s=1e-3,
        max_iterations=1,
    )
    w_f = np.full(4, 1000.0)
    mu = delivered(vehicle, np.array([1200.0, 800.0, 1100.0, 900.0]), w_f)
    res = one.allocate(mu, w_f)
    assert not res.converged and res.used_fallback and res.iterations == 1
    np.testing.assert_allclose(
        res.rotor_speeds_rad_s, np.sqrt(np.linalg.solve(maps.G1_tilde, mu)), rtol=1e-12
    )


def test_bad_inputs(alloc, vehicle):
    with pytest.raises(ValueError, match=r"shape \(4,\)"):
        alloc.allocate(np.zeros(3), np.zeros(4))
    with pytest.raises(ValueError, match="finite"):
        alloc.allocate(np.array([0, 0, 0, np.nan]), np.zeros(4))
    maps = rotor_maps(vehicle)
    with pytest.raises(ValueError, match="singular"):
        NewtonAllocator(np.ones((4, 4)), maps.G2_tilde, np.full(4, 0.03), 0.0, 2000.0)
    with pytest.raises(ValueError, match="time_constant_s"):
        NewtonAllocator(maps.G1_tilde, maps.G2_tilde, np.zeros(4), 0.0, 2000.0)
