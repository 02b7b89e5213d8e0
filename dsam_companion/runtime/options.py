"""How the companion core flies (:class:`CoreOptions`): the scheme, the NMPC's schedule and the
campaign's mission and failsafe sections as they were loaded. Every limit the core uses is read
from those sections (``CoreOptions.mission``, ``.failsafe``), so no field of the campaign can be
left behind on the way. To fly with one limit changed, change the section::

    camp = load_campaign("sitl_eight")
    CoreOptions(mission=camp.mission, failsafe=dataclasses.replace(camp.failsafe, max_tracking_error_m=0.1))

(``dataclasses.replace`` runs the parameter rules on the new value.)
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, field

from ..config.campaign import FailsafeParams, MissionParams, load_campaign
from ..config.experiment import SchemeVariant

DEFAULT_CAMPAIGN = "sitl_eight"  # CoreOptions' defaults: this campaign's mission and failsafe


@functools.cache
def _default_campaign():
    return load_campaign(DEFAULT_CAMPAIGN)


def default_mission() -> MissionParams:
    """The mission parameters of ``params/campaigns/sitl_eight.toml``."""
    return _default_campaign().mission


def default_failsafe() -> FailsafeParams:
    """The failsafe parameters of ``params/campaigns/sitl_eight.toml``."""
    return _default_campaign().failsafe


@dataclass
class CoreOptions:
    """How the core flies. ``mission`` and ``failsafe`` are the campaign's sections as loaded
    (``campaign.mission``, ``campaign.failsafe``); their defaults are the sitl_eight campaign's."""

    scheme: str = "nmpc-ff-cindi"
    coupling: str = "whole-body"
    mission: MissionParams = field(default_factory=default_mission)
    failsafe: FailsafeParams = field(default_factory=default_failsafe)
    # the NMPC tick's command goes out before the solve (Scheme.nmpc_after_command): the caller
    # calls after_command() once the tick's commands are sent
    nmpc_after_command: bool = True
    # the tick (after the NMPC tick) whose command is the first from the new plan; > 1: the
    # compiled step runs on the solver's worker thread meanwhile (Scheme.nmpc_plan_delay_ticks)
    nmpc_plan_delay_ticks: int = 1
    # False (the companion in real time): a background step not done when its plan is due is
    # taken when it is, the tick never waits for it (Scheme.nmpc_wait_for_plan)
    nmpc_wait_for_plan: bool = True
    nmpc_kwargs: dict = field(default_factory=dict)
    # the campaign's [fault_injection] (tests); None: none
    fault_injection: object = None
    # the scheme variant in full, its schedule included (an experiment's [scheme], flown on the
    # estimate: experiments.core_loop.fly_experiment); None: ``coupling`` and the three nmpc_*
    # schedule fields above, the rest of SchemeVariant at its defaults (a campaign)
    variant: SchemeVariant | None = None

    @classmethod
    def from_campaign(
        cls, campaign, *, nmpc_kwargs: dict | None = None, wait_for_plan: bool = True
    ) -> CoreOptions:
        """The options a campaign (``CampaignParams``) flies with: its scheme, coupling, mission
        and failsafe sections as loaded, its NMPC schedule and its fault injection (if any)."""
        return cls(
            scheme=campaign.scheme,
            coupling=campaign.coupling,
            mission=campaign.mission,
            failsafe=campaign.failsafe,
            nmpc_plan_delay_ticks=campaign.schedule.nmpc_plan_delay_ticks,
            nmpc_wait_for_plan=wait_for_plan,
            nmpc_kwargs=dict(nmpc_kwargs or {}),
            fault_injection=campaign.fault_injection if campaign.fault_injection.any else None,
        )
