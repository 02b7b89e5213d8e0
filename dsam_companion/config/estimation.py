"""Estimator parameter set: the error-state EKF fusing the IMU (prediction) with mocap poses
(measurement). These are the *estimator's beliefs* about its sensors (datasheet-like numbers),
not the SITL's truth; they are chosen to match (or cover) the SITL's sensor models.

Noise conventions, the same as ``config/sitl.py``: IMU white noise as a density
(``..._density_..._sqrt_hz``; variance growth per step of dt is density^2 * dt), bias random walks
(``..._random_walk_..._sqrt_hz``; variance growth rw^2 * dt), mocap noise as standard deviation
per sample. The attitude error is a rotation vector in the body frame (q = q_hat ⊗ Exp(dtheta)).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from .core import ParamsBase, load_params, param_error, section, spec
from .search import resolve_param_file


@dataclass(frozen=True)
class EkfImuParams(ParamsBase):
    _section: ClassVar[str] = "imu"
    gyro_noise_density_rad_s_sqrt_hz: float = spec("float", gt=0.0, unit="rad/s/sqrt(Hz)")
    accel_noise_density_mps2_sqrt_hz: float = spec("float", gt=0.0, unit="m/s^2/sqrt(Hz)")
    gyro_bias_random_walk_rad_s2_sqrt_hz: float = spec("float", gt=0.0, unit="rad/s^2/sqrt(Hz)")
    accel_bias_random_walk_mps3_sqrt_hz: float = spec("float", gt=0.0, unit="m/s^3/sqrt(Hz)")
    max_dt_s: float = spec(
        "float", gt=0.0, le=1.0, unit="s", doc="a gap between IMU samples longer than this is counted"
    )
    delay_s: float = spec(
        "float",
        ge=0.0,
        le=0.02,
        unit="s",
        doc="the age of a sensor frame's IMU data at the frame's stamp (the sensor's delay plus half the "
        "window the flight controller averages into a frame): the EKF places each sample this much earlier",
    )


@dataclass(frozen=True)
class EkfMocapParams(ParamsBase):
    _section: ClassVar[str] = "mocap"
    position_std_m: float = spec("float", gt=0.0, unit="m", doc="per axis, per sample")
    attitude_std_rad: float = spec("float", gt=0.0, unit="rad", doc="per body axis, per sample")
    stale_after_s: float = spec(
        "float", gt=0.0, le=10.0, unit="s", doc="no accepted pose captured within this: the estimate is stale"
    )


@dataclass(frozen=True)
class EkfGatingParams(ParamsBase):
    _section: ClassVar[str] = "gating"
    confidence: float = spec(
        "float",
        gt=0.5,
        lt=1.0,
        doc="chi-square (6 dof) gate: a pose outside this confidence region is rejected",
    )
    max_consecutive_rejections: int = spec(
        "int", ge=1, doc="this many rejected poses in a row re-anchor position and attitude on the mocap"
    )

    @property
    def chi2_threshold(self) -> float:
        from scipy.stats import chi2

        return float(chi2.ppf(self.confidence, 6))


@dataclass(frozen=True)
class EkfBufferParams(ParamsBase):
    _section: ClassVar[str] = "buffer"
    samples: int = spec(
        "int", ge=2, le=10000, doc="IMU samples kept (states and covariances) for latency re-propagation"
    )
    repropagation: str = spec(
        "str",
        choices=("linear", "exact"),
        doc="how a delayed update reaches the newer buffered states: 'exact' re-runs the nonlinear "
        "propagation and covariance through every buffered IMU sample; 'linear' carries the update's "
        "correction and covariance reduction forward through the buffered transition matrices",
    )


@dataclass(frozen=True)
class EkfInitialParams(ParamsBase):
    """Initial standard deviations; position and attitude start at the first mocap pose, velocity
    and biases at zero."""

    _section: ClassVar[str] = "initial"
    position_std_m: float = spec("float", gt=0.0, unit="m")
    velocity_std_mps: float = spec("float", gt=0.0, unit="m/s")
    attitude_std_rad: float = spec("float", gt=0.0, unit="rad")
    gyro_bias_std_rad_s: float = spec("float", gt=0.0, unit="rad/s")
    accel_bias_std_mps2: float = spec("float", gt=0.0, unit="m/s^2")


@dataclass(frozen=True)
class EkfHealthParams(ParamsBase):
    _section: ClassVar[str] = "health"
    converged_attitude_std_rad: float = spec(
        "float", gt=0.0, unit="rad", doc="converged once every attitude std is below this ..."
    )
    converged_accel_bias_std_mps2: float = spec(
        "float", gt=0.0, unit="m/s^2", doc="... and every accelerometer-bias std is below this"
    )
    max_position_std_m: float = spec(
        "float", gt=0.0, unit="m", doc="a position std above this (or any NaN) marks the estimate unhealthy"
    )
    nis_window_poses: int = spec(
        "int", ge=10, le=10000, doc="poses in the window of the NIS consistency test and the rejection rate"
    )
    nis_confidence: float = spec(
        "float",
        gt=0.5,
        lt=1.0,
        doc="the window's mean NIS above the chi-square (6 N dof) quantile at this confidence, divided by N: "
        "the filter is inconsistent",
    )
    max_rejected_fraction: float = spec(
        "float", gt=0.0, lt=1.0, doc="more of the window's poses rejected than this: the filter is inconsistent"
    )
    warn_to_hold_s: float = spec(
        "float", gt=0.0, le=60.0, unit="s", doc="inconsistent this long (after the warning): hold"
    )
    hold_to_land_s: float = spec(
        "float", gt=0.0, le=60.0, unit="s", doc="still inconsistent this long after the hold began: land"
    )


@dataclass(frozen=True)
class EkfAdaptationParams(ParamsBase):
    """The mocap noise estimated online by covariance matching of the innovations (see
    :mod:`dsam_companion.estimation.ekf_health`); the ``[mocap]`` stds are its floor."""

    _section: ClassVar[str] = "adaptation"
    enabled: bool = spec("bool", doc="estimate the mocap noise online (false: the [mocap] stds are used as they are)")
    window_poses: int = spec("int", ge=10, le=10000, doc="poses in the covariance-matching window")
    min_std_scale: float = spec("float", ge=0.1, le=1.0, doc="the adapted std is at least this times the [mocap] std")
    max_std_scale: float = spec("float", ge=1.0, le=1000.0, doc="the adapted std is at most this times the [mocap] std")


@dataclass(frozen=True)
class EstimationParams(ParamsBase):
    name: str = spec("str")
    description: str = spec("str")
    imu: EkfImuParams = section()
    mocap: EkfMocapParams = section()
    gating: EkfGatingParams = section()
    buffer: EkfBufferParams = section()
    initial: EkfInitialParams = section()
    health: EkfHealthParams = section()
    adaptation: EkfAdaptationParams = section()

    @property
    def process_noise_density(self) -> np.ndarray:
        """Diagonal continuous-time noise spectral densities of the 15 error states' drivers:
        [accel (3), gyro (3), gyro-bias walk (3), accel-bias walk (3)], squared."""
        i = self.imu
        return np.repeat(
            np.array(
                [
                    i.accel_noise_density_mps2_sqrt_hz,
                    i.gyro_noise_density_rad_s_sqrt_hz,
                    i.gyro_bias_random_walk_rad_s2_sqrt_hz,
                    i.accel_bias_random_walk_mps3_sqrt_hz,
                ]
            )
            ** 2,
            3,
        )

    def check(self) -> None:
        if self.health.converged_attitude_std_rad >= self.initial.attitude_std_rad:
            raise param_error(
                "health.converged_attitude_std_rad",
                "must be below initial.attitude_std_rad, or the filter is 'converged' before it starts",
            )
        if self.health.converged_accel_bias_std_mps2 >= self.initial.accel_bias_std_mps2:
            raise param_error(
                "health.converged_accel_bias_std_mps2",
                "must be below initial.accel_bias_std_mps2, or the filter is 'converged' before it starts",
            )
        if self.health.max_position_std_m <= self.initial.position_std_m:
            raise param_error(
                "health.max_position_std_m",
                "must exceed initial.position_std_m, or the filter starts unhealthy",
            )


def load_estimation(name_or_path: str | Path) -> EstimationParams:
    """Load ``params/estimation/<name>.toml`` (or a path)."""
    return load_params(EstimationParams, resolve_param_file("estimation", name_or_path))
