"""In-process closed loop: SITL plant + state feedback + a control scheme + a reference, one
process, no transport. Used by the tests and by ``dsam-sim``.

State feedback ``truth`` (:func:`run_closed_loop`): per inner tick (500 Hz) the plant's true
state -> ControlInput (an accelerometer/gyro built from it, specific force R_IB^T (a_b - g_I)
and body rate, without noise; the plant samples no sensors) -> ``scheme.tick`` -> the plant
steps one inner period with the commands held -> one record row. State feedback ``estimate``
(:func:`run_on_estimate`): the companion core and its EKF on the SITL's noisy, delayed sensors
(``experiments.core_loop.fly_experiment``). ``run_experiment`` picks one from the experiment's
``[scheme] state_feedback`` or its ``feedback`` argument; the metrics are the plant's truth.
"""

from __future__ import annotations

import dataclasses
import inspect
import itertools
import json
import math
import sys
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dsam_companion.config.controller import ControllerParams, load_controller
from dsam_companion.config.core import ParameterError, ParameterWarning
from dsam_companion.config.experiment import ExperimentParams, check_state_feedback
from dsam_companion.config.sitl import SitlParams, load_sitl
from dsam_companion.config.vehicle import VehicleParams, load_vehicle
from dsam_companion.control.nmpc import NmpcReference, StageTable
from dsam_companion.control.schemes import ControlInput, Scheme, SchemeVariant, build_scheme
from dsam_companion.model.so3 import quat_to_rot_np
from dsam_companion.model.state import qv_from_x
from dsam_companion.reference import ReferenceTable, build_reference, trajectories
from dsam_companion.runtime.build import build_experiment_core
from sitl.plant import Plant  # the SITL stands beside the stack
from sitl.run import fly

from .core_loop import fly_experiment
from .metrics import DIVERGENCE_EE_ERROR_M, compute_metrics, is_diverged_state, jsonable
from .record import FlightRecord


def quiet_load_vehicle(name: str) -> VehicleParams:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ParameterWarning)
        return load_vehicle(name)


def make_trajectory(exp: ExperimentParams) -> trajectories.Trajectory:
    """The experiment's trajectory function, its arguments checked against the signature."""
    fn = getattr(trajectories, exp.trajectory.kind)
    sig = inspect.signature(fn)
    for key in exp.trajectory.args:
        if key not in sig.parameters:
            allowed = ", ".join(sig.parameters)
            raise ParameterError(
                exp.source,
                f"trajectory.args.{key}",
                f"unknown argument of {exp.trajectory.kind} (allowed: {allowed})",
            )
    try:
        return fn(**exp.trajectory.args)
    except (TypeError, ValueError) as exc:
        raise ParameterError(exp.source, "trajectory.args", str(exc)) from None


def sweep_cases(exp: ExperimentParams) -> list[dict[str, Any]]:
    """The cartesian product of the sweep lists (one empty case without a sweep)."""
    if not exp.sweep:
        return [{}]
    keys = list(exp.sweep)
    return [
        dict(zip(keys, values, strict=True)) for values in itertools.product(*(exp.sweep[k] for k in keys))
    ]


def apply_case(exp: ExperimentParams, case: dict[str, Any]) -> ExperimentParams:
    """The experiment with one sweep case's values set (validated like a file)."""
    args = dict(exp.trajectory.args)
    scheme_kw: dict[str, Any] = {}
    top: dict[str, Any] = {}
    for key, value in case.items():
        if key.startswith("trajectory.args."):
            args[key.removeprefix("trajectory.args.")] = value
        elif key.startswith("scheme."):
            scheme_kw[key.removeprefix("scheme.")] = value
        else:
            top[key] = value
    out = dataclasses.replace(
        exp,
        trajectory=dataclasses.replace(exp.trajectory, args=args),
        scheme=dataclasses.replace(exp.scheme, **scheme_kw),
        sweep={},
        **top,
    )
    out._set_provenance(exp.source, exp.assumptions)
    return out


def case_label(case: dict[str, Any]) -> str:
    if not case:
        return ""
    return "__".join(f"{k.split('.')[-1]}={v}" for k, v in case.items())


@dataclass
class RunResult:
    scheme: str
    metrics: dict[str, Any]
    record: dict[str, np.ndarray]
    out_dir: Path | None
    events: list[str]


class ReferenceProvider:
    """reference(t) -> NmpcReference over the NMPC horizon, from a sampled ReferenceTable."""

    def __init__(self, table: ReferenceTable, horizon_steps: int, step_s: float):
        self.table = table
        self._stages = StageTable(table)
        self.n = horizon_steps + 1
        self.step_s = step_s

    def __call__(self, t_s: float) -> NmpcReference:
        return self._stages.window(t_s, self.n, self.step_s)


class Progress:
    """Progress over simulated seconds (or another ``unit``) on stderr, to 100 %: a tqdm bar on a
    terminal; elsewhere (a log file, a pipe) a plain line at every 10 % and one at the end, so
    a file gets no carriage-return frames. ``close(t)`` ends it at ``t`` (the run may end
    before or after ``total_s``: the total becomes ``t``, so it ends at 100 %)."""

    def __init__(
        self, total_s: float, label: str, enabled: bool, *, unit: str = "s simulated", min_total: float = 5.0
    ):
        self.total = total_s
        self.label, self.unit = label, unit
        self._bar = None
        self._shown = 0.0
        self._plain = False
        self._next_line = 0.1 * total_s
        if not enabled or total_s < min_total:  # a short run needs none
            return
        if sys.stderr.isatty():
            from tqdm import tqdm

            self._bar = tqdm(
                total=round(total_s, 3), desc=label, unit="s", leave=True,
                bar_format="{desc} {bar} {n:.1f}/{total:.1f} " + unit + " [{elapsed}<{remaining}]",
            )  # fmt: skip
        else:
            self._plain = True

    def _line(self, t_s: float, total_s: float) -> None:
        pct = 100.0 * t_s / total_s if total_s > 0 else 100.0
        print(f"{self.label}: {t_s:.1f}/{total_s:.1f} {self.unit} ({pct:.0f} %)", file=sys.stderr, flush=True)

    def update(self, t_s: float) -> None:
        if self._bar is not None and t_s - self._shown >= 0.01 * self.total:
            self._bar.update(round(min(t_s, self.total) - self._shown, 3))
            self._shown = min(t_s, self.total)
        elif self._plain and t_s >= self._next_line and t_s < self.total:
            self._line(t_s, self.total)
            self._next_line = (int(10 * t_s / self.total) + 1) * 0.1 * self.total

    def close(self, t_s: float | None = None) -> None:
        t_s = self._shown if t_s is None else t_s
        if self._bar is not None:
            self._bar.total = round(max(t_s, self._shown), 3)
            self._bar.update(round(max(t_s - self._shown, 0.0), 3))
            self._bar.close()
        elif self._plain:
            self._line(t_s, t_s)
        self._bar, self._plain = None, False


def run_closed_loop(
    *,
    scheme_name: str,
    vehicle: VehicleParams,
    controller: ControllerParams,
    sitl: SitlParams,
    reference: ReferenceTable,
    duration_s: float,
    coupling: str = "whole-body",
    force_in_dynamics: bool = True,
    force_in_cost: bool = True,
    seed: int = 0,
    progress_label: str | None = None,
    nmpc_kwargs: dict | None = None,
    scheme_kwargs: dict | None = None,
    live=None,
    plant_vehicle: VehicleParams | None = None,
) -> tuple[FlightRecord, bool, Scheme]:
    """Fly ``reference`` for ``duration_s`` with ground-truth state feedback; returns the record,
    whether the run diverged (then stopped early) and the scheme. The NMPC's wall-clock deadline
    is off (``deadline_s = inf``) so that results do not depend on the machine's load. ``live``:
    a :class:`~dsam_companion.runtime.live.LiveView` offered the truth of every tick; the flight
    is then paced to the wall clock (never faster than real time: it is being watched).
    ``plant_vehicle``: the vehicle the plant flies (before the SITL's mismatch), default ``vehicle``
    (the controller's model)."""
    provider = ReferenceProvider(reference, controller.nmpc.horizon_steps, controller.nmpc.step_s)
    options = dict(scheme_kwargs or {})  # SchemeVariant fields, and optionally "nmpc"
    nmpc = options.pop("nmpc", None)
    variant = SchemeVariant(
        coupling=coupling, force_in_dynamics=force_in_dynamics, force_in_cost=force_in_cost, **options
    )
    scheme = build_scheme(
        scheme_name,
        vehicle,
        controller,
        provider,
        variant,
        nmpc=nmpc,
        **{"deadline_s": math.inf, **(nmpc_kwargs or {})},
    )
    plant = Plant(plant_vehicle or vehicle, sitl, seed=seed, sample_sensors=False)  # truth fed back
    plant.reset(*qv_from_x(reference.x_ref[0]))
    dt = 1.0 / controller.rates.inner_rate_hz
    n_ticks = int(round(duration_s / dt))
    g_I = np.array([0.0, 0.0, -vehicle.gravity_mps2])
    rec = FlightRecord()
    progress = Progress(duration_s, progress_label or scheme_name, progress_label is not None)
    t_wall0 = time.monotonic()

    def step(_k: int, t: float):
        st = plant.state
        q, v = st.q, st.v
        R_IB = quat_to_rot_np(q[3:7])
        f_body = R_IB.T @ (st.v_dot[0:3] - g_I)
        ci = ControlInput(
            q=q,
            v=v,
            specific_force_body_mps2=f_body,
            gyro_body_rad_s=v[3:6],
            rotor_speeds_rad_s=st.rotor_speed_rad_s,
        )
        cmd = scheme.tick(t, ci)
        ref = reference.task_at(t)
        p_e, n_e = st.contact.p_ee_world_m, st.contact.n_ee_world  # the plant's truth
        _append(rec, t, st, p_e, n_e, ref, cmd)
        if live is not None:
            _offer_live(live, t, st, p_e, ref, cmd)
            ahead_s = t - (time.monotonic() - t_wall0)
            if ahead_s > 0.0:
                time.sleep(ahead_s)
        err = float(np.linalg.norm(p_e - ref.p_e_ref_world_m))
        if is_diverged_state(err, q[3:7], q, v, cmd.rotor_speeds_rad_s):
            return None
        progress.update(t)
        return cmd.rotor_speeds_rad_s, cmd.joint_positions_rad

    flown = fly(plant, step, n_ticks, dt)
    diverged = flown < n_ticks
    progress.close(flown * dt)
    return rec, diverged, scheme


def _offer_live(live, t: float, st, p_e, ref, cmd) -> None:
    """The plant's truth of this tick to the live view (written into its shared-memory record)."""
    from dsam_companion.runtime.live import LiveSnapshot

    live.offer(
        LiveSnapshot(
            t_s=t,
            state="SIM",
            q=np.array(st.q),
            p_e_ref_world_m=np.array(ref.p_e_ref_world_m),
            f_world_n=st.contact.normal_force_world_n + st.contact.friction_force_world_n,
            f_n_ref_n=float(ref.f_n_ref_n),
            contact_indicator_ref=float(ref.contact_indicator),
            rotor_cmd_rad_s=np.array(cmd.rotor_speeds_rad_s),
            rotor_speed_rad_s=np.array(st.rotor_speed_rad_s),
            joint_cmd_rad=np.array(cmd.joint_positions_rad),
            p_e_world_m=np.array(p_e),
        )
    )


def open_live(host: str, port: int, vehicle: VehicleParams, sitl: SitlParams, reference: ReferenceTable):
    """The live view of an in-process flight on ``host:port``: the truth, the reference path, the
    SITL world's surfaces. Prints where it listens (stderr)."""
    from dsam_companion.runtime.live import LiveView, Surface

    surfaces = [
        Surface(s.point_m, s.unit_normal, s.unit_u, (float(s.half_extent_m[0]), float(s.half_extent_m[1])))
        for s in sitl.world.surfaces
    ]
    view = LiveView(vehicle, host=host, port=port, reference=reference, surfaces=surfaces, name="dsam-sim")
    print(f"dsam-sim: live view on ws://{host}:{view.port}", file=sys.stderr, flush=True)
    return view


def _append(rec: FlightRecord, t: float, st, p_e, n_e, ref, cmd) -> None:
    q = st.q
    rec.append(
        t_s=t,
        p_b_world_m=q[0:3],
        q_IB_wxyz=q[3:7],
        eta_rad=q[7:9],
        p_e_world_m=p_e,
        n_e_world=n_e,
        p_e_ref_world_m=ref.p_e_ref_world_m,
        n_e_ref_world=ref.n_e_ref_world,
        f_n_ref_n=ref.f_n_ref_n,
        contact_indicator_ref=ref.contact_indicator,
        f_normal_world_n=st.contact.normal_force_world_n,
        f_friction_world_n=st.contact.friction_force_world_n,
        f_disturbance_world_n=st.disturbance_force_world_n,
        rotor_cmd_rad_s=cmd.rotor_speeds_rad_s,
        rotor_speed_rad_s=st.rotor_speed_rad_s,
        joint_cmd_rad=cmd.joint_positions_rad,
        nmpc_ok=float(cmd.diagnostics.nmpc_ok),
        f_ext_est_world_n=cmd.diagnostics.wrench.force_world_n,
    )


@dataclass(frozen=True)
class ParamSets:
    """The parameter sets of one flight: the controller's vehicle model, the tuning, the SITL
    world, and the vehicle the plant flies (the SITL's mismatch then applies over it)."""

    vehicle: VehicleParams
    controller: ControllerParams
    sitl: SitlParams
    plant_vehicle: VehicleParams


def load_param_sets(exp: ExperimentParams) -> ParamSets:
    """The sets ``exp`` names, loaded; the plant flies the controller's vehicle file."""
    vehicle = quiet_load_vehicle(exp.vehicle)
    return ParamSets(vehicle, load_controller(exp.controller), load_sitl(exp.sitl), vehicle)


def reference_spec(exp: ExperimentParams, sets: ParamSets, duration_s: float) -> dict[str, Any]:
    """Everything the reference of ``exp`` flown ``duration_s`` with ``sets`` depends on: the
    trajectory (kind and arguments), the controller's vehicle model, the table's length (the
    flight, the NMPC horizon and 0.1 s more) and the controller's contact and arm-model options.
    The plant's vehicle and the SITL world are not in it. :func:`experiment_reference` builds
    from it, so a cache keyed by its content (a study's worker) reuses only equal references."""
    c = sets.controller
    return {
        "trajectory": exp.trajectory.kind,
        "args": dict(exp.trajectory.args),
        "vehicle": sets.vehicle.to_mapping(),
        "length_s": duration_s + c.nmpc.horizon_steps * c.nmpc.step_s + 0.1,
        "transition_width_m": c.contact.transition_width_m,
        "arm_model_gains": (c.arm_model.kp_arm_per_s2, c.arm_model.kd_arm_per_s),
    }


def experiment_reference(exp: ExperimentParams, sets: ParamSets, duration_s: float) -> ReferenceTable:
    """The sampled reference :func:`run_experiment` flies (built from :func:`reference_spec`)."""
    spec = reference_spec(exp, sets, duration_s)
    return build_reference(
        make_trajectory(exp),
        sets.vehicle,
        spec["length_s"],
        transition_width_m=spec["transition_width_m"],
        arm_model_gains=spec["arm_model_gains"],
    )


def run_experiment(
    exp: ExperimentParams,
    scheme_name: str | None = None,
    *,
    out_dir: str | Path | None = None,
    progress: bool = False,
    plots: bool = True,
    duration_s: float | None = None,
    live_port: int | None = None,
    live_host: str = "127.0.0.1",
    feedback: str | None = None,
    sets: ParamSets | None = None,
    nmpc=None,
    reference: ReferenceTable | None = None,
) -> RunResult:
    """Run one experiment case (no sweep) with one scheme; write the record, metrics.json and the figures
    to ``out_dir`` when given. ``duration_s`` flies only the first ``duration_s`` seconds of the
    experiment (same reference, same metric definitions over the shorter record); default: the
    experiment's ``duration_s``. ``feedback`` ("truth" or "estimate"; default: the file's ``[scheme]
    state_feedback``): what the controller is fed back, checked by
    ``config.experiment.check_state_feedback`` (sensor settings that cannot take effect are an error). On
    "estimate" the companion core flies (:func:`run_on_estimate`); the metrics are the plant's truth
    either way. ``RunResult.events`` holds the core's events. ``live_port``: serve the flight's live view
    there, on ``live_host`` (:mod:`dsam_companion.runtime.live`; needs the ``live`` extra; truth feedback
    only). ``sets``: the parameter sets to fly, default :func:`load_param_sets` of ``exp`` (a study varies
    them); ``nmpc``: an already built NMPC for them (reset, tuned to ``sets.controller``; a study's worker
    reuses one), default: built here; ``reference``: the :func:`experiment_reference` of ``exp``,
    ``sets`` and ``duration_s``, already built (a study's worker reuses one), default: built here."""
    if exp.sweep:
        raise ValueError("run_experiment runs one case; expand the sweep with sweep_cases/apply_case")
    if duration_s is None:
        duration_s = exp.duration_s
    elif not (math.isfinite(duration_s) and 0.0 < duration_s <= exp.duration_s):
        raise ValueError(
            f"duration_s must be in (0, {exp.duration_s:g}] s (the experiment's), got {duration_s}"
        )
    scheme_name = scheme_name or exp.default_scheme
    sets = sets or load_param_sets(exp)
    vehicle, sitl = sets.vehicle, sets.sitl
    reference = experiment_reference(exp, sets, duration_s) if reference is None else reference
    feedback = check_state_feedback(exp, sitl, feedback)
    t0 = time.perf_counter()
    rec, diverged, events = _fly_case(
        exp, scheme_name, sets, reference, duration_s, feedback, progress, (live_host, live_port), nmpc
    )
    wall = time.perf_counter() - t0
    arrays = rec.arrays()
    metrics = compute_metrics(
        arrays,
        speed_min_rad_s=vehicle.rotors.speed_min_rad_s,
        speed_max_rad_s=vehicle.rotors.speed_max_rad_s,
        t_eval_start_s=exp.metrics.t_eval_start_s,
        contact_transient_s=exp.metrics.contact_transient_s,
        diverged=diverged,
        wall_time_s=wall,
    )
    metrics = {"experiment": exp.name, "scheme": scheme_name, **metrics}
    out = (
        None
        if out_dir is None
        else _write_run(Path(out_dir), exp, scheme_name, rec, arrays, metrics, plots, vehicle, feedback)
    )
    return RunResult(scheme_name, metrics, arrays, out, events)


def _fly_case(exp, scheme_name, sets, reference, duration_s, feedback, progress, live_at, nmpc):
    """One case on ``feedback``: (record, diverged, events); ``live_at``: (host, port or None)."""
    vehicle, controller, sitl = sets.vehicle, sets.controller, sets.sitl
    if feedback == "estimate":
        if live_at[1] is not None:
            raise ValueError("the live view shows a flight on the true state; fly it with feedback truth")
        return run_on_estimate(
            exp, scheme_name, vehicle, controller, sitl, reference, duration_s, sets.plant_vehicle
        )
    label = f"{exp.name} {scheme_name}" if progress else None
    live = None if live_at[1] is None else open_live(live_at[0], live_at[1], vehicle, sitl, reference)
    try:
        return _run_on_truth(exp, scheme_name, sets, reference, duration_s, label, live, nmpc)
    finally:
        if live is not None:
            live.close()


def _run_on_truth(exp, scheme_name, sets, reference, duration_s, label, live=None, nmpc=None):
    """One experiment case on the true state (:func:`run_closed_loop`): (record, diverged, no
    events); ``nmpc``: an already built NMPC to reuse (a study's worker)."""
    rec, diverged, _ = run_closed_loop(
        scheme_name=scheme_name,
        vehicle=sets.vehicle,
        controller=sets.controller,
        sitl=sets.sitl,
        reference=reference,
        duration_s=duration_s,
        coupling=exp.scheme.coupling,
        force_in_dynamics=exp.scheme.force_in_dynamics,
        force_in_cost=exp.scheme.force_in_cost,
        seed=exp.seed,
        scheme_kwargs={
            "arm_correction": exp.scheme.arm_correction,
            "consistent_nmpc_state": exp.scheme.consistent_nmpc_state,
            "joint_command": exp.scheme.joint_command,
            **({} if nmpc is None else {"nmpc": nmpc}),
        },
        progress_label=label,
        live=live,
        plant_vehicle=sets.plant_vehicle,
    )
    return rec, diverged, []


def run_on_estimate(
    exp: ExperimentParams,
    scheme_name: str,
    vehicle: VehicleParams,
    controller: ControllerParams,
    sitl: SitlParams,
    reference: ReferenceTable,
    duration_s: float,
    plant_vehicle: VehicleParams | None = None,
) -> tuple[FlightRecord, bool, list]:
    """Fly one experiment case fed back the estimate: the companion core
    (``runtime.build.build_experiment_core``: the experiment's scheme variant, the EKF of
    ``exp.estimation``) on the SITL's sensors, delays and noise (a plant sampling its sensors,
    seeded with the experiment's seed), started in flight at the reference's initial pose
    (``experiments.core_loop.fly_experiment``). Returns the record, whether the run diverged or
    a failsafe ended it (then stopped early), and the core's events."""
    fc = sitl.flight_controller
    inner_hz = controller.rates.inner_rate_hz
    if abs(fc.sensor_rate_hz - inner_hz) > 1e-9:
        raise ParameterError(
            sitl.source,
            "flight_controller.sensor_rate_hz",
            f'must equal the controller\'s inner rate {inner_hz:g} Hz on state_feedback = "estimate" '
            f"(one sensor frame a tick; got {fc.sensor_rate_hz:g} Hz)",
        )
    core = build_experiment_core(exp, scheme_name, reference, vehicle=vehicle, controller=controller)
    plant = Plant(plant_vehicle or vehicle, sitl, seed=exp.seed)  # a study may vary the plant's vehicle
    plant.reset(*qv_from_x(reference.x_ref[0]))

    def stop(t: float, st, rotor_cmd) -> bool:
        err = float(np.linalg.norm(st.contact.p_ee_world_m - reference.task_at(t).p_e_ref_world_m))
        return is_diverged_state(err, st.q[3:7], st.q, st.v, rotor_cmd)

    flight = fly_experiment(core, plant, duration_s, fc, dt_s=1.0 / inner_hz, stop=stop)
    return (
        flight.record,
        flight.diverged,
        [f"{e.t_s:.3f} s {e.severity.name}: {e.text}" for e in flight.events],
    )


def _write_run(
    out: Path,
    exp: ExperimentParams,
    scheme_name: str,
    rec,
    arrays,
    metrics: dict,
    plots: bool,
    vehicle,
    feedback: str = "truth",
) -> Path:
    """record.npz, metrics.json and (``plots``) the figures of one run into ``out``; ``arrays``
    is ``rec.arrays()``, already built for the metrics."""
    out.mkdir(parents=True, exist_ok=True)
    rec.meta.update(
        experiment=exp.name,
        scheme=scheme_name,
        vehicle=exp.vehicle,
        controller=exp.controller,
        sitl=exp.sitl,
        state_feedback=feedback,
    )
    rec.save(out / "record.npz")
    (out / "metrics.json").write_text(json.dumps(jsonable(metrics), indent=2) + "\n")
    if plots:
        from .plots import plot_all

        plot_all(
            [(scheme_name, arrays)],
            out / "figures",
            speed_min_rad_s=vehicle.rotors.speed_min_rad_s,
            speed_max_rad_s=vehicle.rotors.speed_max_rad_s,
        )
    return out


__all__ = [
    "DIVERGENCE_EE_ERROR_M",
    "ParamSets",
    "ReferenceProvider",
    "RunResult",
    "apply_case",
    "case_label",
    "experiment_reference",
    "load_param_sets",
    "make_trajectory",
    "reference_spec",
    "run_closed_loop",
    "run_experiment",
    "run_on_estimate",
    "sweep_cases",
]
