"""A campaign's companion core (:func:`build_core`), as the runtime flies it and as in-process
callers (the loopback's start pose, tests, tools) build it; an experiment's
(:func:`build_experiment_core`), the same core flying the experiment's scheme variant and
reference, for runs fed back the estimate."""

from __future__ import annotations

import dataclasses
import math
import warnings

from ..config.campaign import CampaignParams
from ..config.controller import ControllerParams, load_controller
from ..config.core import ParameterWarning
from ..config.estimation import load_estimation
from ..config.experiment import ExperimentParams
from ..config.mocap import load_mocap
from ..config.vehicle import VehicleParams, load_vehicle
from ..reference import ReferenceTable, build_reference, trajectories
from .core import CompanionCore
from .options import CoreOptions, default_mission


def build_core(
    campaign: CampaignParams, nmpc_kwargs: dict | None = None, *, wait_for_plan: bool = True
) -> CompanionCore:
    """The campaign's core: its vehicle, controller, estimator, trajectory and options, and the
    mocap set's calibrated orientation offset."""
    vehicle = load_vehicle(campaign.vehicle)
    controller = load_controller(campaign.controller)
    estimation = load_estimation(campaign.estimation)
    fn = getattr(trajectories, campaign.trajectory.kind)
    traj = fn(**campaign.trajectory.args)
    table = build_reference(
        traj,
        vehicle,
        campaign.trajectory.duration_s,
        transition_width_m=controller.contact.transition_width_m,
        arm_model_gains=(controller.arm_model.kp_arm_per_s2, controller.arm_model.kd_arm_per_s),
    )
    options = CoreOptions.from_campaign(campaign, nmpc_kwargs=nmpc_kwargs, wait_for_plan=wait_for_plan)
    offset = load_mocap(campaign.mocap).calibration.offset_rpy_deg
    return CompanionCore(vehicle, controller, estimation, table, options, mocap_offset_rpy_deg=offset)


def build_experiment_core(
    exp: ExperimentParams,
    scheme: str,
    reference: ReferenceTable,
    *,
    vehicle: VehicleParams | None = None,
    controller: ControllerParams | None = None,
    nmpc_kwargs: dict | None = None,
) -> CompanionCore:
    """The companion core for one run of an experiment fed back the estimate: the experiment's
    vehicle model, controller, estimator (``exp.estimation``) and scheme variant
    (``exp.scheme.variant()``, its plan schedule that of the truth runs, so that the two
    differ only in what is fed back), flying ``reference`` (the experiment's trajectory as the
    runner builds it; its t = 0 is the experiment's). The mission and failsafe limits are the
    default campaign's (its ground below the trajectory, see below). The NMPC's wall-clock deadline is off (``deadline_s = inf``, as on
    truth) unless ``nmpc_kwargs`` says otherwise. ``vehicle``/``controller``: already loaded
    sets (default: loaded from ``exp``)."""
    if vehicle is None:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ParameterWarning)
            vehicle = load_vehicle(exp.vehicle)
    controller = load_controller(exp.controller) if controller is None else controller
    # an experiment's world has no floor under its trajectory (the eight starts at z = 1 cm):
    # the mission's ground, which only a landing uses, is put 1 m below the lowest base reference
    mission = dataclasses.replace(default_mission(), ground_z_m=float(reference.x_ref[:, 2].min()) - 1.0)
    options = CoreOptions(
        scheme=scheme,
        mission=mission,
        coupling=exp.scheme.coupling,
        variant=exp.scheme.variant(),
        nmpc_kwargs={"deadline_s": math.inf, **(nmpc_kwargs or {})},
    )
    return CompanionCore(vehicle, controller, load_estimation(exp.estimation), reference, options)
