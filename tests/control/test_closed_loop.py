"""Closed loop against the SITL plant (not the controller's model): the three schemes of thesis
Chapter 4 flown in-process by ``run_closed_loop`` with ground-truth state feedback.

The plant (``sitl/``) is independent of the controller's model: Dynamixel-like position servos
instead of the PD arm model 4-13, first-order motors with spin-up and gyroscopic torques, and
(``mismatch_5_1_2``) the thesis's 5-1-2 model mismatch (arm 0.25 kg instead of 0.2 kg, arm
inertia x1.1, thrust coefficients x1.1) that the controller does not know about.

Scenarios (short: a few simulated seconds each, one reference per module):

* hover: the vehicle starts 5 cm below and 3 cm beside the hover reference, at rest; after the
  transient the end effector must stay within 2 cm of its reference, on the nominal plant and on
  a plant with unmodelled rotor dynamics (motor time constants x1.5, drag coefficients x1.1);
* hover on the 5-1-2 mismatched plant (a static force/torque error the NMPC's model does not
  have): every scheme holds 2 cm -- NMPC-FF and NMPC-FF-INDI with the offset-free disturbance
  model of their NMPC (``nmpc.disturbance_model_schemes``, measured 0.6 / 0.8 cm), NMPC-FF-CINDI
  through its position INDI (0.6 cm). The thesis's own NMPC-FF (disturbance model off) settles at
  a steady offset (no integral action, the limitation the thesis states; measured 4.7 cm), which
  must be bounded, steady and really above 2 cm (so that the model is what removes it);
* a 2 N force pulse on the base (1 s, rectangular, world y = body x = along the arm, the
  direction of the thesis's hover test at t = 7 s): every scheme, with and without the
  disturbance model, must bring the end effector back near its reference; NMPC-FF-CINDI must
  have the smallest peak error and be back within 2 cm for good first; against the thesis's
  NMPC-FF and NMPC-FF-INDI (no disturbance model) it must also halve the peak and the integrated
  error and be back within 2 cm while the force still acts (those drift for as long as it acts),
  which the disturbance model lets them do as well;
* NMPC failures in flight: the real NMPC is made to fail (a deadline of 0 s, so every solve is
  "late") for 0.3 s; the scheme flies on the NMPC's shifted-plan and hover fallbacks and returns to
  hover when the solver works again.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from dsam_companion.config.controller import load_controller
from dsam_companion.config.core import vary
from dsam_companion.config.sitl import ForcePulseParams, load_sitl
from dsam_companion.control.nmpc import NmpcFF
from dsam_companion.control.schemes import SCHEME_NAMES
from dsam_companion.reference import build_reference, trajectories
from experiments.runner import quiet_load_vehicle, run_closed_loop

pytestmark = pytest.mark.filterwarnings("ignore::dsam_companion.config.core.ParameterWarning")

START_OFFSET_M = np.array([0.0, 0.03, -0.05])  # initial base position error
HOVER_S = 3.0
PULSE_T0_S, PULSE_S, PULSE_N = 1.5, 1.0, 2.0
PULSE_RUN_S = 4.5
HOVER_BOUND_M = 0.02


@pytest.fixture(scope="module")
def vehicle():
    return quiet_load_vehicle("sim_nominal")


@pytest.fixture(scope="module")
def controller():
    return load_controller("sim")


@pytest.fixture(scope="module")
def reference(vehicle, controller):
    """Hover reference (end effector at the origin pointing along world y, heading pi/2)."""
    a = controller.arm_model
    return build_reference(
        trajectories.hover(), vehicle, PULSE_RUN_S + 1.2, arm_model_gains=(a.kp_arm_per_s2, a.kd_arm_per_s)
    )


@pytest.fixture(scope="module")
def displaced_reference(reference):
    """The same reference whose first state (where the plant starts) is displaced and at rest."""
    x = reference.x_ref.copy()
    x[0, 0:3] += START_OFFSET_M
    return dataclasses.replace(reference, x_ref=x)


def ee_error(rec) -> tuple[np.ndarray, np.ndarray]:
    r = rec.arrays()
    return r["t_s"], np.linalg.norm(r["p_e_world_m"] - r["p_e_ref_world_m"], axis=1)


def sitl_without_pulses(name):
    return vary(load_sitl(name), **{"disturbances.force_pulses": ()})


def plant_params(plant):
    if plant == "rotor_dynamics_mismatch":
        return vary(
            load_sitl("default"),
            **{
                "mismatch.rotor_time_constant_scale": np.full(4, 1.5),
                "mismatch.drag_coeff_scale": np.full(4, 1.1),
            },
        )
    sitl = sitl_without_pulses(plant)
    if plant == "mismatch_5_1_2":  # the preset really differs from the controller's model
        assert sitl.mismatch.arm_mass_scale == 1.25 and np.all(sitl.mismatch.thrust_coeff_scale == 1.1)
    return sitl


THESIS = "thesis"  # the scheme with the thesis's NMPC model (disturbance model off)
PLANTS = ("default", "rotor_dynamics_mismatch", "mismatch_5_1_2")
# (scheme, plant, variant) -> bound on the settled end-effector error
HOVER_CASES = {
    **{(s, p, "default"): HOVER_BOUND_M for s in SCHEME_NAMES for p in PLANTS},
    ("nmpc-ff", "default", THESIS): HOVER_BOUND_M,
    ("nmpc-ff", "mismatch_5_1_2", THESIS): 0.06,  # steady offset, measured 4.7 cm
}


def variant_kwargs(variant):
    return {"disturbance_model": False} if variant == THESIS else {}


def test_the_default_tuning_models_the_disturbance_for_nmpc_ff_and_indi(controller):
    assert set(controller.nmpc.disturbance_model_schemes) == {"nmpc-ff", "nmpc-ff-indi"}


@pytest.mark.parametrize(("scheme", "plant", "variant"), list(HOVER_CASES))
def test_hover_holds_the_end_effector(scheme, plant, variant, vehicle, controller, displaced_reference):
    sitl = plant_params(plant)
    bound = HOVER_CASES[(scheme, plant, variant)]
    rec, diverged, sch = run_closed_loop(
        scheme_name=scheme,
        vehicle=vehicle,
        controller=controller,
        sitl=sitl,
        reference=displaced_reference,
        duration_s=HOVER_S,
        scheme_kwargs=variant_kwargs(variant),
    )
    assert sch.disturbance_model is (
        variant != THESIS and scheme in controller.nmpc.disturbance_model_schemes
    )
    t, e = ee_error(rec)
    assert not diverged
    assert e[0] > 0.05  # the start really is off the reference ...
    settled = t >= 1.5
    assert e[settled].max() < bound, f"{scheme} on {plant}: {e[settled].max() * 100:.2f} cm"
    if bound > HOVER_BOUND_M:  # the thesis's NMPC on the mismatched plant: really off, and steady
        assert e[settled].min() > 1.5 * HOVER_BOUND_M
    # ... and the vehicle came to rest there (not drifting through the window)
    r = rec.arrays()
    drift = np.linalg.norm(r["p_b_world_m"][-1] - r["p_b_world_m"][np.argmax(settled)])
    assert drift < 0.01


def pulse_response(scheme, vehicle, controller, reference, variant="default"):
    pulse = ForcePulseParams(
        t_start_s=PULSE_T0_S, duration_s=PULSE_S, force_world_n=np.array([0.0, PULSE_N, 0.0]), shape="rect"
    )
    sitl = vary(load_sitl("default"), **{"disturbances.force_pulses": (pulse,)})
    rec, diverged, _ = run_closed_loop(
        scheme_name=scheme,
        vehicle=vehicle,
        controller=controller,
        sitl=sitl,
        reference=reference,
        duration_s=PULSE_RUN_S,
        scheme_kwargs=variant_kwargs(variant),
    )
    t, e = ee_error(rec)
    r = rec.arrays()
    f = r["f_disturbance_world_n"]
    on = np.linalg.norm(f, axis=1) > 0.5 * PULSE_N
    assert np.isclose(t[np.argmax(on)], PULSE_T0_S, atol=2e-3) and np.isclose(
        on.sum() * (t[1] - t[0]), PULSE_S, atol=5e-3
    )
    after = t >= PULSE_T0_S
    above = np.nonzero(after & (e > HOVER_BOUND_M))[0]
    return {
        "diverged": diverged,
        "before_m": float(e[(t >= 1.0) & (t < PULSE_T0_S)].max()),
        "peak_m": float(e[after].max()),
        "iae_m_s": float(e[after].sum() * (t[1] - t[0])),
        "back_within_2cm_s": float(t[above[-1]] - PULSE_T0_S) if len(above) else 0.0,
        "at_pulse_end_m": float(e[(t >= PULSE_T0_S + PULSE_S - 0.02) & (t < PULSE_T0_S + PULSE_S)].max()),
        "end_m": float(e[t >= PULSE_RUN_S - 0.3].max()),
    }


PULSE_CASES = [(s, "default") for s in SCHEME_NAMES] + [("nmpc-ff", THESIS), ("nmpc-ff-indi", THESIS)]


@pytest.fixture(scope="module")
def pulse_results(vehicle, controller, reference):
    return {c: pulse_response(*c[:1], vehicle, controller, reference, c[1]) for c in PULSE_CASES}


@pytest.mark.parametrize("case", PULSE_CASES)
def test_a_2_n_pulse_on_the_base_is_rejected(case, pulse_results):
    r = pulse_results[case]
    assert not r["diverged"]
    assert r["before_m"] < HOVER_BOUND_M  # hovering before the pulse
    assert r["peak_m"] < 0.5  # pushed, but not lost (1 s of 2 N unopposed would be ~1 m)
    assert r["end_m"] < 0.04, f"{case}: {r}"  # and brought back (still closing in at the end)


def test_cindi_rejects_the_pulse_best_and_returns_first(pulse_results):
    """Measured (SITL, 2 N rect for 1 s along world y = body x): peak 26 / 26 / 4.7 cm, integrated
    error 26 / 26 / 4.8 cm s, error when the pulse ends 26 / 26 / 1.7 cm, back within 2 cm for
    good 2.11 / 2.14 / 1.54 s after the pulse start (thesis NMPC-FF / -INDI / -CINDI). With the
    disturbance model NMPC-FF / -INDI: peak 8.2 / 8.5 cm, integrated error 9.0 / 9.7 cm s, 0.3 /
    0.9 cm when the pulse ends, back within 2 cm for good after 1.88 / 1.93 s. Along world x
    (body y, thesis models) CINDI's peak (8.5 cm) and integrated error (9.2 cm s) are again ~3x
    smaller, but it answers the pulse's END, a second 2 N step, with the same excursion as its
    start, and stays above 2 cm until 1.91 s, after NMPC-FF (1.63 s): not asserted here."""
    c = pulse_results[("nmpc-ff-cindi", "default")]
    assert c["at_pulse_end_m"] < HOVER_BOUND_M, c  # back while the force still acts
    for other in ("nmpc-ff", "nmpc-ff-indi"):
        o = pulse_results[(other, THESIS)]  # the thesis's comparison
        assert c["peak_m"] < 0.5 * o["peak_m"], (c, o)
        assert c["iae_m_s"] < 0.5 * o["iae_m_s"], (c, o)
        assert o["at_pulse_end_m"] > 5 * HOVER_BOUND_M, o  # they drift as long as it acts
        assert c["back_within_2cm_s"] < o["back_within_2cm_s"] - 0.3, (c, o)
        d = pulse_results[(other, "default")]  # with the disturbance model
        assert c["peak_m"] < d["peak_m"], (c, d)
        assert c["back_within_2cm_s"] < d["back_within_2cm_s"] - 0.15, (c, d)
        assert d["at_pulse_end_m"] < HOVER_BOUND_M, d  # they are back while it acts, too ...
        assert d["peak_m"] < 0.5 * o["peak_m"] and d["iae_m_s"] < 0.5 * o["iae_m_s"], (d, o)  # ... halved


class FailingForAWhile:
    """The real NMPC whose wall-clock deadline is 0 s between two times, so that every solve
    there is 'late' and the NMPC answers with its fallbacks (shifted plan, then hover)."""

    def __init__(self, nmpc: NmpcFF, t_fail_s: float, t_recover_s: float, step_s: float):
        self.nmpc = nmpc
        self.t_fail, self.t_recover, self.step = t_fail_s, t_recover_s, step_s
        self.calls = 0
        self.fallbacks = []

    def solve(self, x0, ref):
        t = self.calls * self.step
        self.calls += 1
        self.nmpc.deadline_s = 0.0 if self.t_fail <= t < self.t_recover else math.inf
        sol = self.nmpc.solve(x0, ref)
        self.fallbacks.append(sol.fallback_used)
        return sol


@pytest.mark.parametrize("scheme", ["nmpc-ff", "nmpc-ff-cindi"])
def test_nmpc_failures_in_flight_are_survived(scheme, vehicle, controller, reference):
    step = 1.0 / controller.rates.nmpc_rate_hz
    stand_in = FailingForAWhile(NmpcFF(vehicle, controller, deadline_s=math.inf), 0.5, 0.8, step)
    rec, diverged, sch = run_closed_loop(
        scheme_name=scheme,
        vehicle=vehicle,
        controller=controller,
        sitl=sitl_without_pulses("default"),
        reference=reference,
        duration_s=2.0,
        scheme_kwargs={"nmpc": stand_in},
    )
    assert not diverged
    fb = stand_in.fallbacks
    assert fb.count("shifted") == stand_in.nmpc.max_shifted_fallbacks  # used, then ...
    assert fb.count("hover") == 30 - stand_in.nmpc.max_shifted_fallbacks  # ... hover until it recovers
    assert all(f is None for f in fb[80:])  # solves succeed again
    t, e = ee_error(rec)
    assert e[(t >= 0.5) & (t < 1.0)].max() < 0.05  # held near the reference while failing
    assert e[t >= 1.6].max() < HOVER_BOUND_M  # and back on it
