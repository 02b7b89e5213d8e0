"""The EKF's innovation monitor (:mod:`dsam_companion.estimation.ekf_health`) on synthetic
innovation sequences: a consistent filter stays OK, a mocap noisier than believed is learnt by
covariance matching (and the NIS is consistent again), without adaptation it goes WARN -> HOLD
-> LAND on the configured times; the parameters are validated."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from dsam_companion.config.core import ParameterError
from dsam_companion.config.estimation import load_estimation
from dsam_companion.estimation.ekf_health import HealthLevel, InnovationMonitor

RATE_HZ = 120.0


def feed(mon: InnovationMonitor, true_std, seconds: float, t0: float = 0.0, hph=(1e-8,) * 3 + (1e-7,) * 3):
    """Poses whose innovations have the true noise ``true_std`` (6) on top of H P H^T ``hph``,
    judged with the monitor's current R (as the filter does); the levels seen, per pose."""
    rng = np.random.default_rng(1)
    hph = np.asarray(hph)
    levels = []
    for k in range(int(seconds * RATE_HZ)):
        t = t0 + k / RATE_HZ
        r = rng.normal(0.0, np.sqrt(hph + np.asarray(true_std) ** 2))
        S = hph + mon.R_diag
        d2 = float(np.sum(r * r / S))
        kind = "accepted" if d2 <= 27.9 else "gated"
        R = mon.pose(t, kind, d2, r, hph)
        if R is not None:
            assert np.all(R == mon.R_diag)
        levels.append((t, mon.level))
    return levels


def params(adapt: bool):
    e = load_estimation("default")
    return e.health, dataclasses.replace(e.adaptation, enabled=adapt), e


def test_consistent_filter_stays_ok():
    h, a, e = params(True)
    R0 = np.array([e.mocap.position_std_m**2] * 3 + [e.mocap.attitude_std_rad**2] * 3)
    mon = InnovationMonitor(h, a, R0)
    levels = feed(mon, np.sqrt(R0), 10.0)
    assert all(lv is HealthLevel.OK for _, lv in levels)
    assert mon.nis_mean == pytest.approx(6.0, rel=0.15)
    # R adapts only within the window's sampling error of the truth, never below the floor
    assert np.all(mon.R_diag >= R0)
    assert np.all(mon.R_diag < 1.3 * R0)
    assert mon.rejected <= 2 and mon.reanchored == 0


def test_noisier_mocap_is_learnt_and_the_nis_is_consistent_again():
    h, a, e = params(True)
    R0 = np.array([e.mocap.position_std_m**2] * 3 + [e.mocap.attitude_std_rad**2] * 3)
    mon = InnovationMonitor(h, a, R0)
    true_std = np.array([0.002] * 3 + [0.005] * 3)
    levels = feed(mon, true_std, 10.0)
    p, att = mon.noise_std
    assert p == pytest.approx(0.002, rel=0.15) and att == pytest.approx(0.005, rel=0.15)
    late = [lv for t, lv in levels if t > 3.0]
    assert all(lv is HealthLevel.OK for lv in late)
    assert mon.nis_mean < mon.nis_upper
    assert "mm" in mon.counts_text() and "rejected" in mon.counts_text()


def test_without_adaptation_warn_then_hold_then_land_on_the_configured_times():
    h, a, e = params(False)
    R0 = np.array([e.mocap.position_std_m**2] * 3 + [e.mocap.attitude_std_rad**2] * 3)
    mon = InnovationMonitor(h, a, R0)
    feed(mon, np.sqrt(R0), 2.0)  # consistent first
    assert mon.level is HealthLevel.OK
    assert mon.R_diag.tolist() == R0.tolist()  # not adapted while consistent
    levels = feed(mon, [0.002] * 3 + [0.005] * 3, 5.0, t0=2.0)
    first = {}
    for t, lv in levels:
        first.setdefault(lv, t)
    assert HealthLevel.WARN in first
    t_warn = first[HealthLevel.WARN]
    assert t_warn - 2.0 < 1.0  # within the window
    assert first[HealthLevel.HOLD] - t_warn == pytest.approx(h.warn_to_hold_s, abs=2 / RATE_HZ)
    assert first[HealthLevel.LAND] - t_warn == pytest.approx(
        h.warn_to_hold_s + h.hold_to_land_s, abs=2 / RATE_HZ
    )
    assert mon.rejected > 0
    assert mon.R_diag.tolist() == R0.tolist()  # the level alone does not adapt
    # the fallback (the core sets it when the vehicle holds or lands for this): the learnt noise
    mon.fallback = True
    feed(mon, [0.002] * 3 + [0.005] * 3, 0.1, t0=7.0)
    assert mon.noise_std[0] == pytest.approx(0.002, rel=0.2)


def test_reanchor_and_rejections_make_it_inconsistent_then_it_recovers():
    h, a, e = params(False)
    R0 = np.array([e.mocap.position_std_m**2] * 3 + [e.mocap.attitude_std_rad**2] * 3)
    mon = InnovationMonitor(h, a, R0)
    feed(mon, np.sqrt(R0), 2.0)
    mon.pose(2.0, "reanchored", 30.0, None, None)
    assert mon.level is HealthLevel.WARN and "re-anchored" in mon.reason
    assert mon.reanchored == 1
    feed(mon, np.sqrt(R0), 2.0, t0=2.01)  # the re-anchor leaves the window
    assert mon.level is HealthLevel.OK


@pytest.mark.parametrize(
    "section, key, value, rule",
    [
        ("health", "nis_window_poses", 3, ">= 10"),
        ("health", "nis_confidence", 1.0, "< 1"),
        ("health", "warn_to_hold_s", 0.0, "> 0"),
        ("adaptation", "max_std_scale", 0.5, ">= 1"),
    ],
)
def test_bad_health_parameters_are_refused_with_file_and_key(tmp_path, section, key, value, rule):
    from dsam_companion.config.search import params_dir

    f = tmp_path / "est.toml"
    f.write_text(
        f'extends = "{params_dir() / "estimation" / "default.toml"}"\n[{section}]\n{key} = {value}\n'
    )
    with pytest.raises(ParameterError) as err:
        load_estimation(f)
    msg = str(err.value)
    assert str(f) in msg and f"{section}.{key}" in msg
