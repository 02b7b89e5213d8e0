"""fc_land.c's vehicle model is the SITL emulator's: the mixer inverse from the rotor geometry,
the inertia the attitude loop scales by, and the arm's gravity torque at any attitude and joint
angles (its feed-forward), compared with ``sitl.autopilot.FlightController``'s own (computed in
Python from the nominal vehicle file). The closed loop flies in ``test_c_fc_flight.py``."""

from __future__ import annotations

import json
import subprocess
import warnings

import numpy as np

from dsam_companion.config.sitl import load_sitl
from dsam_companion.config.vehicle import load_vehicle
from sitl.autopilot import FlightController
from sitl.plant import Plant


def _emulator() -> FlightController:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vehicle = load_vehicle("sim_nominal")
    return FlightController(Plant(vehicle, load_sitl("ground")))


def test_mixer_inertia_and_arm_gravity_torque_match_the_emulator(fw_bin):
    fc = _emulator()
    rng = np.random.default_rng(7)
    cases = []
    for _ in range(50):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        eta = rng.uniform(fc.eta_min, fc.eta_max)
        cases.append((q, eta))
    cases.append((np.array([1.0, 0.0, 0.0, 0.0]), np.zeros(2)))
    stdin = "".join(" ".join(f"{x:.9f}" for x in (*q, *eta)) + "\n" for q, eta in cases)
    r = subprocess.run([fw_bin["land_tool"]], input=stdin, capture_output=True, text=True, timeout=30)
    assert r.returncode == 0, r.stderr
    lines = r.stdout.splitlines()
    cfg = json.loads(lines[0])
    assert abs(cfg["mass_kg"] - fc.mass_kg) < 1e-6
    np.testing.assert_allclose(cfg["inertia_diag_kgm2"], fc._J, rtol=1e-6)
    np.testing.assert_allclose(np.array(cfg["mixer_inv"]).reshape(4, 4), fc._Ginv, rtol=1e-5)
    tau_c = np.array([[float(x) for x in ln.split()] for ln in lines[1:]])
    assert tau_c.shape == (len(cases), 3)
    for (q, eta), tc in zip(cases, tau_c, strict=True):
        tp = fc._dyn.gravity(np.r_[0.0, 0.0, 0.0, q, eta])[3:6]
        np.testing.assert_allclose(tc, tp, atol=1e-6)
    assert np.abs(tau_c).max() > 0.1  # the arm's torque is there to compare (0.2 kg at ~0.12 m)
