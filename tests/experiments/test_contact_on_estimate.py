"""The walls NMPC-FF-INDI holds on the truth are held on the estimate too (the companion core and
its EKF on the SITL's sensors), through the approach, the touch, the force ramp and the start of
the writing, where the stick-slip of the pen excites a 5-6 Hz pitch oscillation of up to about
4 rad/s. With the IMU data placed at its measurement time (estimation ``[imu] delay_s``) the
EKF stays consistent with the mocap through it; placed at the frame time, the estimate's
attitude lagged by omega * 1.5 ms, the windowed NIS test failed at about 9.5 s and the
estimator health monitor held the vehicle off the wall (a failsafe ends the run: diverged)."""

from __future__ import annotations

import pytest

from dsam_companion.config.experiment import load_experiment
from experiments.runner import run_experiment

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

PREFIX_S = 11.0  # touch at about 6.7 s, writing from 8 s, the HOLD came at 9.8 s


def _fly(name: str):
    res = run_experiment(
        load_experiment(name), "nmpc-ff-indi", plots=False, duration_s=PREFIX_S, feedback="estimate"
    )
    return res.metrics, res.events


@pytest.mark.parametrize("name", ["writing_vertical", "writing_vertical_wall_2cm_closer"])
def test_indi_keeps_the_wall_on_the_estimate_through_the_touch_and_the_writing_start(name):
    m, events = _fly(name)
    assert not m["diverged"], events
    assert not any("inconsistent" in e for e in events), events  # no estimator warning at all
    assert m["ee_pos_max_m"] <= 0.08
    assert m["force_first_touch_peak_n"] > 0.5  # it touched
    if name.endswith("closer"):
        # touched at the approach speed: within twice the 1 N reference. On the task's wall the
        # touch bounces and the second touch peaked at 2.0-3.1 N (truth 2.09 N): the approach's
        # peak, not the estimate's (docs/contact-and-arm.md)
        assert m["force_first_touch_peak_n"] <= 2.0
