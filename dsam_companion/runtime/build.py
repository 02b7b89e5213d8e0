"""A campaign's companion core (:func:`build_core`), as the runtime flies it and as in-process
callers (the loopback's start pose, tests, tools) build it."""

from __future__ import annotations

from ..config.campaign import CampaignParams
from ..config.controller import load_controller
from ..config.estimation import load_estimation
from ..config.mocap import load_mocap
from ..config.vehicle import load_vehicle
from ..reference import build_reference, trajectories
from .core import CompanionCore
from .options import CoreOptions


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
