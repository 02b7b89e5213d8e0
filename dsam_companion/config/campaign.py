"""Flight-campaign parameter set (``params/campaigns/*.toml``): everything the companion process
needs for one campaign — which vehicle, controller tuning, estimator, links and mocap files, the
scheme, the mission's trajectory, take-off/landing, the failsafe limits and the flight logs'
rate and size limits. The service reads one campaign file (``dsam-companion fly --campaign NAME``).
Every key is required (no defaults in code): a file that extends another inherits its keys.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

from .core import ParamsBase, load_params, param_error, section, spec
from .experiment import COUPLING, SCHEMES, TRAJECTORY_KINDS
from .search import resolve_param_file


@dataclass(frozen=True)
class MissionTrajectory(ParamsBase):
    _section: ClassVar[str] = "trajectory"
    kind: str = spec(
        "str", choices=TRAJECTORY_KINDS, doc="a function of dsam_companion.reference.trajectories"
    )
    args: dict = spec("table", doc="its keyword arguments")
    duration_s: float = spec("float", gt=0.0, le=600.0, unit="s", doc="how long the trajectory runs")


@dataclass(frozen=True)
class MissionParams(ParamsBase):
    _section: ClassVar[str] = "mission"
    ground_z_m: float = spec(
        "float", unit="m", doc="base CoG height (world z) when resting on the landing gear"
    )
    idle_speed_rad_s: float = spec("float", ge=0.0, unit="rad/s", doc="rotor speed while armed on the ground")
    spinup_s: float = spec("float", gt=0.0, le=10.0, unit="s", doc="take-off: idle -> hover thrust ramp")
    climb_speed_mps: float = spec("float", gt=0.0, le=3.0, unit="m/s", doc="take-off: peak climb speed")
    land_speed_mps: float = spec("float", gt=0.0, le=3.0, unit="m/s", doc="landing: peak descent speed")
    landed_height_m: float = spec("float", gt=0.0, le=0.5, unit="m", doc="landed within this of ground_z_m")
    max_takeoff_offset_m: float = spec(
        "float", gt=0.0, unit="m", doc="take-off refused farther from the start"
    )
    landed_max_tilt_deg: float = spec(
        "float",
        gt=0.0,
        le=45.0,
        unit="deg",
        doc="touchdown / landed only with the body z axis within this of world z",
    )
    spindown_s: float = spec(
        "float", gt=0.0, le=10.0, unit="s", doc="touchdown: hover -> idle thrust ramp before the disarm"
    )


@dataclass(frozen=True)
class FailsafeParams(ParamsBase):
    _section: ClassVar[str] = "failsafe"
    mocap_timeout_s: float = spec(
        "float", gt=0.0, le=5.0, unit="s", doc="mocap older than this in flight: hold"
    )
    hold_timeout_s: float = spec(
        "float", gt=0.0, le=30.0, unit="s", doc="hold on the IMU this long, then land"
    )
    imu_timeout_s: float = spec(
        "float", gt=0.0, le=1.0, unit="s", doc="IMU older: stop commanding (FC failsafe)"
    )
    joints_timeout_s: float = spec("float", gt=0.0, le=5.0, unit="s", doc="joint encoders older: not alive")
    max_tracking_error_m: float = spec(
        "float", gt=0.0, unit="m", doc="base this far from its reference in flight: land"
    )
    deadline_s: float = spec(
        "float", gt=0.0, le=1.0, unit="s", doc="a tick slower than this counts as a miss"
    )
    mocap_max_future_s: float = spec(
        "float",
        ge=0.0,
        le=1.0,
        unit="s",
        doc="a pose captured later than its arrival plus this is rejected (a clock or spoofing fault)",
    )
    mocap_max_latency_s: float = spec(
        "float",
        gt=0.0,
        le=5.0,
        unit="s",
        doc="a pose captured earlier than its arrival minus this is rejected (stale or replayed)",
    )
    crash_tilt_deg: float = spec(
        "float",
        gt=10.0,
        le=180.0,
        unit="deg",
        doc="body z axis farther than this from world z in flight: crash, motors stopped",
    )
    deadline_window_s: float = spec(
        "float", gt=0.0, le=10.0, unit="s", doc="window of the sustained deadline-miss failsafe"
    )
    nmpc_failure_land_s: float = spec(
        "float",
        gt=0.0,
        le=10.0,
        unit="s",
        doc="NMPC plans failing in a row for this long in flight (the fallback flies): land",
    )
    max_deadline_miss_fraction: float = spec(
        "float",
        gt=0.0,
        le=1.0,
        doc="more of the window's ticks than this missed in flight: land",
    )


@dataclass(frozen=True)
class ClockParams(ParamsBase):
    _section: ClassVar[str] = "clock"
    mocap_capture_clock: str = spec(
        "str",
        choices=("fc", "arrival"),
        doc="'fc': capture times are on the FC clock (SITL); 'arrival': arrival time minus mocap_latency_s",
    )
    mocap_latency_s: float = spec("float", ge=0.0, le=1.0, unit="s", doc="used with 'arrival'")


@dataclass(frozen=True)
class TelemetryParams(ParamsBase):
    _section: ClassVar[str] = "telemetry"
    status_rate_hz: float = spec(
        "float",
        ge=0.0,
        le=50.0,
        unit="Hz",
        doc="DSAM_CONTROLLER_STATUS to the FC and ground-station links (0: never)",
    )


@dataclass(frozen=True)
class ScheduleParams(ParamsBase):
    _section: ClassVar[str] = "schedule"
    nmpc_plan_delay_ticks: int = spec(
        "int",
        ge=1,
        le=5,
        doc=(
            "inner ticks from an NMPC tick to the first tick flying its plan; 1: the solve runs "
            "after the tick's command and blocks the loop; 2..5: the compiled step runs on a "
            "worker thread beside the ticks and x0 is predicted to the plan's start"
        ),
    )


@dataclass(frozen=True)
class LoggingParams(ParamsBase):
    _section: ClassVar[str] = "logging"
    idle_tick_rate_hz: float = spec(
        "float",
        gt=0.0,
        le=1000.0,
        unit="Hz",
        doc="the per-tick log's rate while not armed (armed and in flight: every tick)",
    )
    max_run_mb: float = spec("float", ge=0.0, unit="MB", doc="one run's logs stop at this size (0: no limit)")
    max_total_mb: float = spec(
        "float",
        ge=0.0,
        unit="MB",
        doc="retention: the oldest runs under the log root are deleted beyond this total (0: none)",
    )

    def check(self) -> None:
        if 0.0 < self.max_total_mb < self.max_run_mb:
            raise param_error(
                self.key("max_total_mb"),
                f"must be >= max_run_mb ({self.max_run_mb:g} MB) or 0 (got {self.max_total_mb:g})",
            )


@dataclass(frozen=True)
class FaultInjectionParams(ParamsBase):
    """Faults the companion puts into its own control path on purpose, so that the failsafes
    that answer them can be tested from outside the process (as PX4's failure injection).
    Times count from the operator's take-off command; a negative time is off. Every flight
    campaign leaves them off."""

    _section: ClassVar[str] = "fault_injection"
    nmpc_failure_after_takeoff_s: float = spec(
        "float",
        unit="s",
        doc="from then on every NMPC step fails (shifted plan, then hover, as on a solver failure); < 0: off",
    )
    nonfinite_command_after_takeoff_s: float = spec(
        "float",
        unit="s",
        doc="one tick's rotor command is made NaN then (it must never be sent); < 0: off",
    )

    estimator_unhealthy_after_takeoff_s: float = spec(
        "float",
        unit="s",
        doc="from then on the estimator reports itself unhealthy (as a diverged filter would); < 0: off",
    )

    @property
    def any(self) -> bool:
        return (
            self.nmpc_failure_after_takeoff_s >= 0
            or self.nonfinite_command_after_takeoff_s >= 0
            or self.estimator_unhealthy_after_takeoff_s >= 0
        )


@dataclass(frozen=True)
class CampaignParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str")
    vehicle: str = spec("str", ref="vehicle", doc="a vehicle set: a name, or a path relative to this file")
    controller: str = spec(
        "str", ref="controller", doc="a controller set: a name, or a path relative to this file"
    )
    estimation: str = spec(
        "str", ref="estimation", doc="a estimation set: a name, or a path relative to this file"
    )
    fc_link: str = spec(
        "str", ref="link", doc="the flight controller's link set (a name, or a path relative to this file)"
    )
    gcs_link: str = spec(
        "str", ref="link", doc="the ground stations' link set ('' = none; a name or a relative path)"
    )
    mocap: str = spec("str", ref="mocap", doc="a mocap set: a name, or a path relative to this file")
    scheme: str = spec("str", choices=SCHEMES)
    coupling: str = spec("str", choices=COUPLING)
    trajectory: MissionTrajectory = section()
    mission: MissionParams = section()
    failsafe: FailsafeParams = section()
    clock: ClockParams = section()
    telemetry: TelemetryParams = section()
    schedule: ScheduleParams = section()
    logging: LoggingParams = section()
    fault_injection: FaultInjectionParams = section()

    def check(self) -> None:
        if self.mission.climb_speed_mps <= 0:
            raise param_error("mission.climb_speed_mps", "must be positive")
        if self.mission.landed_max_tilt_deg >= self.failsafe.crash_tilt_deg:
            raise param_error(
                "mission.landed_max_tilt_deg",
                f"must be below failsafe.crash_tilt_deg ({self.failsafe.crash_tilt_deg:g} deg), "
                f"got {self.mission.landed_max_tilt_deg:g}",
            )


def load_campaign(name_or_path: str | Path) -> CampaignParams:
    """Load ``params/campaigns/<name>.toml`` (or a path)."""
    return load_params(CampaignParams, resolve_param_file("campaigns", name_or_path))
