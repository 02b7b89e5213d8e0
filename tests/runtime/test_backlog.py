"""Real time: frames the flight controller sent while the companion was starting up are fed to
the estimator but are not deadline misses (the control loop was not running yet)."""

from __future__ import annotations

import time
import warnings

import numpy as np

from dsam_companion.config.campaign import load_campaign
from dsam_companion.config.core import ParameterWarning
from dsam_companion.config.link import load_link
from dsam_companion.io.mavlink import MavlinkLink, sensor_msg
from dsam_companion.runtime.companion import Companion
from dsam_companion.runtime.loopback import isolated_params


def test_frames_queued_before_the_loop_starts_are_counted_apart_not_as_misses(tmp_path):
    camp_file, sitl_link, _, _ = isolated_params(tmp_path, "sitl_eight_short")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        comp = Companion(load_campaign(camp_file), tmp_path / "comp")  # real time (no lockstep)
    fc = MavlinkLink(load_link(sitl_link))  # the flight controller's end of the link
    try:
        for k in range(12):
            fc.send(sensor_msg(2000 * (k + 1), np.zeros(3), [0.0, 0.0, 9.81], np.zeros(4), np.zeros(2)))
        time.sleep(0.3)  # queued at the companion before its loop runs
        comp.run(max_duration_s=0.3, exit_when_disarmed=False)
    finally:
        fc.close()
    t = comp.timing
    assert t.frames_before_loop == 12
    assert t.misses == 0 and t.skipped == 0 and t.latency.count == 0
    assert comp.core.skipped_frames == 12  # each one went into the estimator


def test_a_bad_cpu_latency_request_is_refused_before_the_companion_starts(tmp_path):
    import pytest

    camp_file, _, _, _ = isolated_params(tmp_path, "sitl_eight_short")
    with pytest.raises(ValueError, match="integer >= 0 us"):
        Companion(load_campaign(camp_file), tmp_path / "comp", cpu_latency_us=-5)
    assert not (tmp_path / "comp").exists()  # refused before anything was opened or written
