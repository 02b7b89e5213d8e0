"""The motion capture's orientation offset: its model, its removal from poses and its estimate
from a hover log.

The mocap's rigid body (the marker frame) may be defined a little off the body frame: it reports
q_mocap = q_IB ⊗ q_off ([w, x, y, z]) with R_off = R_z(yaw) R_y(pitch) R_x(roll). Uncorrected, a
level hover reads as tilted: the controller tilts the vehicle the other way, and the estimator
explains the gravity it then sees in the accelerometer as a bias (the external-force estimate
and the hover are biased by about m g sin(offset)).

The estimate (:func:`estimate_offset`): in a steady hover the only force on the vehicle besides
gravity is the rotors' thrust, so the body's "up" (R_IB^T e_z) is the direction of the rotor
force in the body, d = G1_force w^2 / |.| (:mod:`dsam_companion.model.rotors`, from the rotor
speeds), and the accelerometer reads f = g d + b_a. The mocap's "up" in its own frame is
m = R_mocap^T e_z = R_off^T d. Hence, averaged over the hover: roll and pitch of R_off from
R_off m = d (yaw is not observable from gravity and is kept), and the accelerometer bias
b_a = f - g d. The accelerometer alone cannot separate a tilt from its bias in a hover (a 0.05
m/s^2 bias looks like 0.3 deg); the thrust direction can, to the accuracy of the rotor geometry.

:func:`calibrate_ticks` takes a companion tick log (``structured/tick`` of a run directory: the
state, the attitude estimate, the specific force and the rotor speeds as received; the command
``dsam-companion calibrate-mocap`` reads it); the attitude estimate
tracks the mocap's (the filter puts the gravity mismatch into b_a), so the offset it finds is
the one left after the calibration the log was flown with: :func:`compose_offset` adds it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..config.vehicle import VehicleParams
from ..model.rotors import rotor_maps
from ..model.so3 import quat_conj_np, quat_mul_np, quat_to_rot_np

MIN_HOVER_S = 2.0  # the shortest hover the estimate accepts


class CalibrationError(ValueError):
    """The log cannot give an offset (no hover, too short, unreadable)."""


def offset_quat(roll_deg: float, pitch_deg: float, yaw_deg: float = 0.0) -> np.ndarray:
    """q_off [w, x, y, z] of R_off = R_z(yaw) R_y(pitch) R_x(roll)."""
    r, p, y = (0.5 * math.radians(a) for a in (roll_deg, pitch_deg, yaw_deg))
    qx = np.array([math.cos(r), math.sin(r), 0.0, 0.0])
    qy = np.array([math.cos(p), 0.0, math.sin(p), 0.0])
    qz = np.array([math.cos(y), 0.0, 0.0, math.sin(y)])
    return quat_mul_np(qz, quat_mul_np(qy, qx))


def offset_rpy_deg(q_off: np.ndarray) -> tuple[float, float, float]:
    """(roll, pitch, yaw) in degrees of q_off (the inverse of :func:`offset_quat`)."""
    R = quat_to_rot_np(np.asarray(q_off, dtype=float))
    pitch = math.asin(max(-1.0, min(1.0, -R[2, 0])))
    return (
        math.degrees(math.atan2(R[2, 1], R[2, 2])),
        math.degrees(pitch),
        math.degrees(math.atan2(R[1, 0], R[0, 0])),
    )


class OffsetRemover:
    """Removes a calibrated offset from mocap attitudes: q_IB = q_mocap ⊗ q_off^-1 (the core's
    one place where poses are corrected). ``None`` where there is no offset (poses unchanged)."""

    def __init__(self, roll_deg: float, pitch_deg: float, yaw_deg: float):
        self.q_off_inv = quat_conj_np(offset_quat(roll_deg, pitch_deg, yaw_deg))

    @classmethod
    def of(cls, rpy_deg) -> OffsetRemover | None:
        rpy = tuple(float(a) for a in rpy_deg)
        return cls(*rpy) if any(a != 0.0 for a in rpy) else None

    def __call__(self, q_wxyz) -> np.ndarray:
        return quat_mul_np(np.asarray(q_wxyz, dtype=float), self.q_off_inv)


def compose_offset(residual_rpy_deg, current_rpy_deg) -> tuple[float, float, float]:
    """The total offset of a log flown with ``current`` in which ``residual`` was measured:
    q_off = q_residual ⊗ q_current, as (roll, pitch, yaw) degrees."""
    return offset_rpy_deg(quat_mul_np(offset_quat(*residual_rpy_deg), offset_quat(*current_rpy_deg)))


@dataclass(frozen=True)
class OffsetEstimate:
    """roll/pitch (deg) of the marker frame's offset (yaw: not observable, 0), the accelerometer
    bias (m/s^2, body), the hover samples used and their time span (s), and the residual angle
    (deg) between the mocap's up rotated by the estimate and the thrust direction (0 when the
    two mean directions are fitted exactly)."""

    roll_deg: float
    pitch_deg: float
    accel_bias_body_mps2: np.ndarray
    samples: int
    span_s: float
    residual_deg: float


def estimate_offset(
    q_wxyz: np.ndarray,
    specific_force_body_mps2: np.ndarray,
    rotor_speed_rad_s: np.ndarray,
    vehicle: VehicleParams,
    span_s: float = math.nan,
) -> OffsetEstimate:
    """The offset from hover samples (N x 4 attitudes as the mocap reports them, N x 3 specific
    forces, N x 4 rotor speeds; see the module doc)."""
    q = np.asarray(q_wxyz, dtype=float)
    f = np.asarray(specific_force_body_mps2, dtype=float)
    w = np.asarray(rotor_speed_rad_s, dtype=float)
    G = rotor_maps(vehicle).G1[3:]  # body force per w^2
    force = (w * w) @ G.T
    d = force / np.linalg.norm(force, axis=1, keepdims=True)
    # the mocap's up in its own frame: the third row of R_mocap
    qw, qx, qy, qz = q.T
    m = np.stack([2 * (qx * qz - qw * qy), 2 * (qy * qz + qw * qx), 1 - 2 * (qx * qx + qy * qy)], axis=1)
    d_mean = d.mean(axis=0)
    d_mean /= np.linalg.norm(d_mean)
    m_mean = m.mean(axis=0)
    m_mean /= np.linalg.norm(m_mean)
    roll, pitch = _solve_roll_pitch(m_mean, d_mean)
    R = quat_to_rot_np(offset_quat(math.degrees(roll), math.degrees(pitch)))
    resid = math.degrees(math.acos(max(-1.0, min(1.0, float((R @ m_mean) @ d_mean)))))
    b = f.mean(axis=0) - vehicle.gravity_mps2 * d_mean
    return OffsetEstimate(math.degrees(roll), math.degrees(pitch), b, len(q), span_s, resid)


def _solve_roll_pitch(m: np.ndarray, d: np.ndarray) -> tuple[float, float]:
    """(roll, pitch) rad with R_y(pitch) R_x(roll) m = d (unit vectors): Gauss-Newton."""
    x = np.zeros(2)
    for _ in range(20):

        def res(z):
            return quat_to_rot_np(offset_quat(math.degrees(z[0]), math.degrees(z[1]))) @ m - d

        r0 = res(x)
        J = np.stack([(res(x + h) - r0) / 1e-7 for h in np.eye(2) * 1e-7], axis=1)
        step = np.linalg.lstsq(J, -r0, rcond=None)[0]
        x = x + step
        if np.abs(step).max() < 1e-12:
            break
    return float(x[0]), float(x[1])


def calibrate_ticks(
    tick: np.ndarray, vehicle: VehicleParams, hover_state_code: int, max_speed_mps: float = 0.05
):
    """:func:`estimate_offset` over the steady hover of a companion ``tick`` log (the structured
    array of :func:`dsam_companion.io.log.read_structured_log`): the records in state
    ``hover_state_code`` with an estimated speed below ``max_speed_mps``. Raises
    :class:`CalibrationError` (one line) if a field is missing or the hover is too short."""
    need = (
        "state",
        "t_fc_s",
        "q_IB_est_wxyz",
        "specific_force_body_mps2",
        "rotor_speed_rad_s",
        "v_b_est_world_mps",
    )
    missing = [k for k in need if k not in (tick.dtype.names or ())]
    if missing:
        raise CalibrationError(f"the tick log has no field {missing[0]!r} (needs {', '.join(need)})")
    sel = (tick["state"] == hover_state_code) & (
        np.linalg.norm(tick["v_b_est_world_mps"], axis=1) < max_speed_mps
    )
    for k in ("q_IB_est_wxyz", "specific_force_body_mps2", "rotor_speed_rad_s"):
        sel &= np.all(np.isfinite(tick[k]), axis=1)
    t = tick["t_fc_s"][sel]
    span = float(t[-1] - t[0]) if len(t) else 0.0
    if span < MIN_HOVER_S:
        raise CalibrationError(
            f"{span:.1f} s of steady hover in the log; the calibration needs at least {MIN_HOVER_S:g} s"
        )
    return estimate_offset(
        tick["q_IB_est_wxyz"][sel],
        tick["specific_force_body_mps2"][sel],
        tick["rotor_speed_rad_s"][sel],
        vehicle,
        span,
    )
