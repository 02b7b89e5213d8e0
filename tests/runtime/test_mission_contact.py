"""The mission's contact reference (what the companion logs as f_n_ref_n and
contact_indicator_ref, so that the contact metrics of a flight on the companion exist): the
trajectory's task during the trajectory phase, no contact outside it."""

from __future__ import annotations

import numpy as np
import pytest

from dsam_companion.config.experiment import load_experiment
from dsam_companion.model import DSAMModel
from dsam_companion.reference import build_reference
from dsam_companion.runtime.mission import Mission
from experiments.runner import make_trajectory, quiet_load_vehicle


@pytest.fixture(scope="module")
def wall_mission():
    exp = load_experiment("writing_vertical")
    vehicle = quiet_load_vehicle(exp.vehicle)
    table = build_reference(make_trajectory(exp), vehicle, 8.0)
    return Mission(DSAMModel(vehicle), table, 20, 0.05, ground_z_m=0.0), table


def test_outside_the_trajectory_there_is_no_contact(wall_mission):
    mission, _ = wall_mission
    assert mission.contact_reference_now(1.0) == (0.0, 0.0)


def test_in_the_trajectory_phase_the_tasks_force_and_indicator(wall_mission):
    mission, table = wall_mission
    mission.start_trajectory(10.0)
    got = np.array([mission.contact_reference_now(10.0 + t) for t in table.t_s[::40]])
    want = np.array(
        [(table.task_at(t).f_n_ref_n, table.task_at(t).contact_indicator) for t in table.t_s[::40]]
    )
    np.testing.assert_allclose(got, want, rtol=0.0, atol=1e-9)  # t_s - t_phase_s rounds
    assert got[:, 1].max() > 0.99 and got[:, 0].max() > 0.5  # the writing presses on the wall
