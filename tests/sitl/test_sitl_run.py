"""The plain simulation loop and its smoke-test command."""

from __future__ import annotations

import numpy as np

from sitl.plant import Plant
from sitl.run import main, simulate

from .conftest import nominal_vehicle, sitl


def test_simulate_records_every_sample_and_truth_row():
    plant = Plant(nominal_vehicle(), sitl(**{"mocap.dropout_probability": 0.0}), seed=1)
    w = plant.hover_rotor_speeds()
    calls = []

    def controller(t, batch):
        calls.append((t, len(batch.imu)))
        return w, (0.0, 0.0)

    rec = simulate(plant, controller, 0.5, 0.002)
    assert len(calls) == 250 and calls[0] == (0.0, 0) and calls[1][1] == 2
    tr = rec.truth
    assert len(tr) == 500 and np.allclose(np.diff(tr.t_s), 0.001)
    assert len(rec.imu) == 500 and len(rec.mocap) == 60 - 1  # the last frame is still in flight
    assert np.allclose(tr.q[-1, 0:3], 0.0, atol=1e-6)  # hover held


def test_smoke_command_runs(capsys):
    assert main(["--sitl", "whiteboard_vertical", "--duration", "0.2"]) == 0
    out = capsys.readouterr().out
    assert "imu 200" in out and "truth rows 200" in out
