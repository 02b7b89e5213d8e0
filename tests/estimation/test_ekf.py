"""The EKF against the SITL sensor models (sitl/sensors.py, params/sitl/default.toml) on the
analytic 6-DoF eight of test_ekf_trajectory.py. Targets from issue 6: attitude < 1 deg,
position < 5 mm, velocity < 5 cm/s in steady flight; accelerometer bias converged within 10 s;
a 0.5 s mocap dropout bridged; latency compensation; outlier gating."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.estimation.ekf import MocapUpdate
from dsam_companion.model.so3 import quat_exp_np as quat_exp
from dsam_companion.model.so3 import quat_mul_np as quat_mul

from .test_ekf_trajectory import default_estimation, default_sitl, qconj, qmul, sensor_events, simulate

STEADY_FROM_S = 5.0


@pytest.fixture(scope="module")
def steady():
    return simulate(20.0, seed=1)


def test_steady_flight_meets_the_issue_targets(steady):
    pos, vel, att = steady.errors()
    w = steady.window(STEADY_FROM_S)
    assert pos[w].max() < 5e-3
    assert vel[w].max() < 0.05
    assert att[w].max() < 1.0
    # ... with room to spare (sub-millimetre mocap): the filter is not just inside the targets.
    assert np.sqrt(np.mean(pos[w] ** 2)) < 1e-3
    counts = steady.ekf.counters.mocap
    assert counts["accepted"] > 0.98 * 20.0 * default_sitl().mocap.rate_hz
    assert counts["gated"] == 0 and counts["reanchored"] == 0


def test_quaternion_stays_on_the_unit_sphere(steady):
    assert np.abs(np.linalg.norm(steady.x[:, 6:10], axis=1) - 1.0).max() < 1e-12


def test_covariance_stays_symmetric_positive_definite(steady):
    P = steady.ekf.covariance
    assert np.abs(P - P.T).max() < 1e-18
    assert np.linalg.eigvalsh(P).min() > 0.0
    assert np.all(steady.P_diag > 0.0)


def test_steady_flight_at_the_500_hz_link_rate():
    """The companion gets the IMU at 500 Hz over MAVLink: same targets."""
    r = simulate(15.0, seed=7, sitl=default_sitl(**{"imu.rate_hz": 500.0}))
    pos, vel, att = r.errors()
    w = r.window(STEADY_FROM_S)
    assert pos[w].max() < 5e-3 and vel[w].max() < 0.05 and att[w].max() < 1.0
    assert np.sqrt(np.mean(pos[w] ** 2)) < 1e-3


def test_flags_in_steady_flight(steady):
    w = steady.window(1.0)
    assert not steady.stale[w].any()
    out = steady.ekf.output()
    assert out.initialized and out.healthy and out.converged and not out.stale


def test_covariance_is_consistent_with_the_actual_errors(steady):
    """Normalised estimation error squared per axis, averaged over steady flight: 1 for a
    consistent filter; an overconfident one (wrong Q, R, Phi or latency handling) gives >> 1."""
    w = steady.window(STEADY_FROM_S)
    x, P = steady.x[w], steady.P_diag[w]
    tr = steady.truth
    dq = qmul(qconj(x[:, 6:10]), tr.q[w])
    dth = 2.0 * dq[:, 1:] * np.sign(dq[:, :1])
    for err, var in (
        (x[:, 0:3] - tr.p[w], P[:, 0:3]),
        (x[:, 3:6] - tr.v[w], P[:, 3:6]),
        (dth, P[:, 6:9]),
    ):
        nees = np.mean(err**2 / var, axis=0)
        assert np.all(nees > 0.3) and np.all(nees < 3.0), nees


def test_accelerometer_bias_converges_within_10_s():
    """Criterion: every sample after 10 s has |b_a_hat - b_a| < 0.05 m/s^2, i.e. below 12 % of
    the initial bias (0.44 m/s^2, ten times the default). The gyro bias too (< 1 mrad/s)."""
    b0 = np.array([0.3, -0.25, 0.2])
    sitl = default_sitl(
        **{"imu.accel_bias_initial_mps2": b0, "imu.gyro_bias_initial_rad_s": [0.01, -0.008, 0.005]}
    )
    r = simulate(20.0, seed=2, sitl=sitl)
    err = np.linalg.norm(r.x[:, 13:16] - r.accel_bias_true, axis=1)
    assert err[r.t < 0.05].min() > 0.2  # it starts wrong (the filter starts at zero bias)
    after = r.t >= 10.0
    assert err[after].max() < 0.05
    assert err[after].max() < 0.12 * np.linalg.norm(b0)
    gerr = np.linalg.norm(r.x[:, 10:13] - r.gyro_bias_true, axis=1)
    assert gerr[after].max() < 1e-3
    pos, vel, att = r.errors()
    w = r.window(STEADY_FROM_S)
    assert pos[w].max() < 5e-3 and vel[w].max() < 0.05 and att[w].max() < 1.0
    np.testing.assert_allclose(r.ekf.output().accel_bias_body, r.x[-1, 13:16])


def test_half_second_mocap_dropout_is_bridged():
    t0, t1 = 8.0, 8.5
    sitl = default_sitl(**{"mocap.occlusion_windows_s": [[t0, t1]], "mocap.dropout_probability": 0.0})
    r = simulate(12.0, seed=3, sitl=sitl)
    pos, vel, att = r.errors()
    est = default_estimation()
    lat = sitl.mocap.latency_s
    # Bounded on the IMU alone.
    gap = r.window(t0, t1 + 0.1)
    assert pos[gap].max() < 0.01 and vel[gap].max() < 0.05 and att[gap].max() < 1.0
    # Stale once no pose newer than stale_after_s has been accepted; cleared when poses return.
    surely_stale = r.window(t0 + lat + est.mocap.stale_after_s + 0.01, t1)
    assert r.stale[surely_stale].all()
    assert not r.stale[r.window(7.0, t0)].any()
    assert not r.stale[r.window(t1 + 0.05)].any()
    # Position variance grows through the gap, then shrinks back.
    var = r.P_diag[:, 0]
    grow = r.window(t0 + lat, t1)
    assert np.all(np.diff(var[grow]) > 0.0)
    before = var[r.window(7.9, t0)].max()
    assert var[grow][-1] > 10.0 * before
    assert var[r.window(t1 + 0.1, t1 + 0.2)].max() < 2.0 * before
    # Back inside the steady-flight targets after the gap.
    after = r.window(t1 + 0.1)
    assert pos[after].max() < 5e-3 and vel[after].max() < 0.05 and att[after].max() < 1.0
    n_occluded = sum(1 for _, res in r.mocap_results if res == MocapUpdate.OCCLUDED)
    assert n_occluded == pytest.approx(0.5 * sitl.mocap.rate_hz, abs=1)


@pytest.fixture(scope="module")
def latency_pair():
    events = sensor_events(10.0, 4)
    return simulate(events=events), simulate(events=events, ignore_latency=True)


def test_latency_compensation_is_measurably_better(latency_pair):
    """The same sensor stream, poses stamped with their capture time (compensated) or their
    arrival time (latency ignored, as a filter without the buffer would)."""
    comp, naive = latency_pair
    rms = []
    for r in (comp, naive):
        pos, _, _ = r.errors()
        rms.append(np.sqrt(np.mean(pos[r.window(3.0)] ** 2)))
    assert rms[0] < 1e-3
    assert rms[1] > 5e-3  # ignoring 10 ms at 1.4 m/s misses the target
    assert rms[0] < 0.1 * rms[1]


@pytest.fixture(scope="module")
def carry_pair():
    events = sensor_events(8.0, 5)
    lin = simulate(events=events, est=default_estimation(**{"buffer.repropagation": "linear"}))
    exa = simulate(events=events, est=default_estimation(**{"buffer.repropagation": "exact"}))
    return lin, exa


def test_linear_carry_forward_agrees_with_exact_repropagation(carry_pair):
    lin, exa = carry_pair
    assert lin.ekf.counters.mocap == exa.ekf.counters.mocap
    assert np.abs(lin.x[:, 0:3] - exa.x[:, 0:3]).max() < 1e-5
    assert np.abs(lin.x[:, 3:6] - exa.x[:, 3:6]).max() < 1e-4
    dq = qmul(qconj(lin.x[:, 6:10]), exa.x[:, 6:10])
    assert np.abs(dq[:, 1:]).max() < 1e-5
    assert np.abs(lin.P_diag - exa.P_diag).max() / np.abs(exa.P_diag).max() < 1e-3


def test_covariance_stays_symmetric_in_both_repropagation_modes(carry_pair):
    """'exact' never symmetrises P explicitly: the update must damp the antisymmetric rounding
    part of P (the Joseph form with H P, not (P H^T)^T, which would double it per update)."""
    for r in carry_pair:
        P = r.ekf.covariance
        assert np.abs(P - P.T).max() <= 1e-12 * np.abs(P).max()
        assert np.linalg.eigvalsh(P).min() > 0.0


def test_gross_outliers_are_gated_and_do_no_harm():
    period = 1.0 / default_sitl().mocap.rate_hz
    rot20 = quat_exp(np.radians([20.0, 0.0, 0.0]))
    corrupt = {
        601: lambda p, q: (p + np.array([0.3, 0.0, 0.0]), q),  # 30 cm jump
        841: lambda p, q: (p, quat_mul(q, rot20)),  # 20 deg flip
        1001: lambda p, q: (p + np.array([0.0, 0.0, -0.05]), q),  # 5 cm
    }
    events = sensor_events(10.0, 6, default_sitl(**{"mocap.dropout_probability": 0.0}))
    clean = simulate(events=events)
    r = simulate(events=events, corrupt=corrupt)

    def gated(run):
        return {round(t, 6) for t, res in run.mocap_results if res == MocapUpdate.GATED}

    bad_times = {round((f - 1) * period, 6) for f in corrupt}
    # Exactly the corrupted poses are rejected on top of what the clean stream's chi-square
    # tail rejects (at confidence 0.9999, about one good pose in 10^4).
    assert gated(r) == gated(clean) | bad_times
    assert len(gated(clean)) <= 1
    assert r.ekf.counters.mocap["gated"] == len(gated(r))
    pos, vel, att = r.errors()
    w = r.window(STEADY_FROM_S - 0.5)
    assert pos[w].max() < 5e-3 and vel[w].max() < 0.05 and att[w].max() < 1.0
    assert r.ekf.counters.mocap["reanchored"] == 0
