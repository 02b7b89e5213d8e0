"""What the error-state EKF (:mod:`.ekf`) reports: the fate of a mocap pose, its counters and
the estimate handed to the controller."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import numpy as np


class MocapUpdate(StrEnum):
    """What :meth:`ErrorStateEkf.update_mocap` did with a pose."""

    ACCEPTED = "accepted"
    INITIALIZED = "initialized"
    REANCHORED = "reanchored"
    GATED = "gated"
    PENDING = "pending"
    TOO_OLD = "too_old"
    OUT_OF_ORDER = "out_of_order"
    INVALID = "invalid"
    OCCLUDED = "occluded"


@dataclass
class EkfCounters:
    imu_samples: int = 0
    imu_invalid: int = 0
    imu_out_of_order: int = 0
    imu_gaps: int = 0
    mocap: dict[str, int] = field(default_factory=lambda: {m.value: 0 for m in MocapUpdate})
    pending_replaced: int = 0
    repropagated_steps: int = 0


@dataclass(slots=True)
class EkfOutput:
    """The estimate for the controller at ``t_s`` (the newest frame's time: the newest IMU
    sample's plus ``imu.delay_s``).

    p_b_world (m), v_b_world (m/s), q_IB (w, x, y, z), omega_b_body (rad/s, bias-corrected gyro
    of the newest sample), specific_force_body (m/s^2, bias-corrected), accel_bias_body (m/s^2)
    and gyro_bias_body (rad/s), covariance (15 x 15 in the error-state order dp, dv, dtheta,
    db_g, db_a). Flags: initialized, stale (no recent pose), converged, healthy.
    """

    t_s: float
    p_b_world: np.ndarray
    v_b_world: np.ndarray
    q_IB: np.ndarray
    omega_b_body: np.ndarray
    specific_force_body: np.ndarray
    accel_bias_body: np.ndarray
    gyro_bias_body: np.ndarray
    covariance: np.ndarray
    initialized: bool
    stale: bool
    converged: bool
    healthy: bool
    t_last_mocap_s: float
