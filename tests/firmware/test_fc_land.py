"""fc_land.c's vehicle model is the SITL emulator's: the mixer inverse from the rotor geometry,
the inertia the attitude loop scales by, and the arm's gravity torque at any attitude and joint
angles (its feed-forward), compared with ``sitl.autopilot.FlightController``'s own (computed in
Python from the nominal vehicle file). The closed loop flies in ``test_c_fc_flight.py``."""

from __future__ import annotations

import json
import math
import subprocess
import warnings

import numpy as np
import pytest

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


def _land_lib(tmp_path):
    """fc_land.c and firmware/test/land_shim.c as a shared library (the same strict flags)."""
    import ctypes

    from .conftest import CFLAGS, FW, INCLUDES

    out = tmp_path / "land_shim.so"
    src = [str(FW / "test" / "land_shim.c"), str(FW / "src" / "fc_land.c")]
    r = subprocess.run(
        ["gcc", *CFLAGS, "-fPIC", "-shared", *INCLUDES, *src, "-lm", "-o", str(out)],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0 and r.stderr == "", r.stderr
    lib = ctypes.CDLL(str(out))
    f4, f3, f2 = ctypes.c_float * 4, ctypes.c_float * 3, ctypes.c_float * 2
    lib.shim_land_size.restype = ctypes.c_size_t
    lib.shim_land_vz.restype = ctypes.c_float
    lib.fc_land_imu.argtypes = [ctypes.c_void_p, ctypes.c_uint64, f3, f3, ctypes.c_int, ctypes.c_int]
    lib.fc_land_joints.argtypes = [ctypes.c_void_p, f2]
    lib.shim_land_control.argtypes = [ctypes.c_void_p, ctypes.c_uint64, ctypes.c_uint64, f4, f4]
    buf = ctypes.create_string_buffer(lib.shim_land_size())
    lib.shim_land_init(buf)
    return lib, buf, (f4, f3, f2)


@pytest.mark.parametrize("thrust_scale", [1.0, 1.1])
def test_fc_land_lands_a_hovering_vehicle_on_the_python_plant(tmp_path, thrust_scale):
    """The emulator's landing test (tests/sitl/test_autopilot.py) with the C controller: the
    plant at 1 m held by a truth-fed stabiliser, then silence; fc_land, fed the frames' IMU
    means and encoder readings as fc_host feeds it, lands the vehicle level and slowly and
    reports the landing."""
    from dsam_companion.config.core import vary
    from sitl.stabiliser import HoldStabiliser

    lib, land, (f4, f3, f2) = _land_lib(tmp_path)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        vehicle = load_vehicle("sim_nominal")
    sitl = vary(load_sitl("ground"), **{"mismatch.thrust_coeff_scale": np.full(4, thrust_scale)})
    p = Plant(vehicle, sitl, seed=2)
    p.reset(p.ground_rest_pose(0.0, 0.0, 0.0, (0.0, 0.0)), omega_rotor0=np.zeros(4))
    hold = HoldStabiliser(p, [0.0, 0.0, 1.0])
    w, armed, t_fs_us, t_landed, td, tilt = np.zeros(4), False, None, None, {}, []
    for k in range(1, 5001):  # 10 s of 2 ms frames: on the floor 1 s, 4 s to 1 m, then silence
        for _ in range(2):
            p.step(w.tolist(), None)
        b = p.sensors()
        t_us = round(b.imu[-1].t_s * 1e6)
        if b.joints:
            lib.fc_land_joints(land, f2(*b.joints[-1].eta_rad))
        g = np.mean([s.gyro_rad_s_body for s in b.imu], axis=0)
        a = np.mean([s.specific_force_mps2_body for s in b.imu], axis=0)
        lib.fc_land_imu(land, t_us, f3(*g), f3(*a), int(armed), int(t_fs_us is not None and armed))
        if k == 500:
            armed = True
        if armed and k < 2500:
            w = hold.command()
        elif armed:
            if t_fs_us is None:
                t_fs_us = t_us
                assert abs(p.state.q[2] - 1.0) < 0.02
            out = f4()
            if lib.shim_land_control(land, t_us, t_fs_us, f4(*w), out):
                armed, w, t_landed = False, np.zeros(4), k * 0.002
            else:
                w = np.array(out[:])
        if t_fs_us is not None:
            st = p.state
            x, y = st.q[4:6]
            tilt.append(math.degrees(math.acos(min(1.0, 1 - 2 * (x * x + y * y)))))
            if "t" not in td and st.ground_feet_in_contact:
                td.update(t=k * 0.002, v=st.v[0:3].copy())
    st = p.state
    assert t_landed is not None and not armed
    assert st.ground_feet_in_contact == 4 and np.abs(st.v[0:3]).max() < 1e-2
    assert -0.8 < td["v"][2] < -0.2  # a landing, not a fall (0.4 m/s commanded)
    assert np.linalg.norm(td["v"][0:2]) < 0.5
    assert max(tilt) < 5.0
    assert td["t"] < 5.0 + 4.0 and td["t"] < t_landed < td["t"] + 2.0
