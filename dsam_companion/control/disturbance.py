"""What a scheme does about external forces its NMPC does not model.

Two mechanisms, both gated out where the reference asks for contact (there the force is the
task: the OCP has the reference force in its dynamics 4-9 and the measured one in its force cost
4-6). The free-flight factor is g = 1 - max i_c (4-8) of the reference over the next
``CONTACT_LOOKAHEAD_S`` (1 for a reference that asks no force). Reasons and their departures from
the thesis: ``docs/thesis-deviations.md``.

* Consistent NMPC state (NMPC-FF-CINDI, ``SchemeVariant.consistent_nmpc_state``): the NMPC's x0
  is the measured state without the position INDI's disturbance tilt d (low-passed, computed in
  the compiled inner step), q_b -> q_b (x) exp(-d), and with the arm correction the joint-1 angle
  shifted by the part of the correction the servo has realised.
* Offset-free NMPC (``SchemeVariant.disturbance_model``): the wrench estimate 4-4 / 4-5 becomes
  the constant base disturbance of the NMPC's prediction model, F_dist = g (F_hat - F_ref,0),
  M_dist = g (M_hat - p_E,B x R_IB^T F_ref,0).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np

from ..estimation.wrench import WrenchEstimate
from ..model.state import X_ETA, X_QUAT
from .indi import EndEffectorOffsetBody
from .tilt import quat_from_rotvec, quat_mul, quat_to_rot

CONTACT_LOOKAHEAD_S = 0.5  # contact expected within this time counts as contact


def contact_indicator_now(ref: Any, step_s: float, transition_width_m: float) -> float:
    """The largest i_c (4-8) of the reference over the next ``CONTACT_LOOKAHEAD_S`` (contact is
    expected now or soon: the end effector may touch before the reference does); 0 when the
    reference asks no contact force over its horizon (free flight: the 'surface' of such a
    reference is a placeholder)."""
    try:
        F_ref = np.asarray(ref.F_ref, dtype=float)
        if not np.any(F_ref):
            return 0.0
        n = max(1, min(len(F_ref), int(round(CONTACT_LOOKAHEAD_S / step_s)) + 1))
        p_c = np.asarray(ref.p_c[:n], dtype=float)
        e_n = np.asarray(ref.e_n[:n], dtype=float)
        p_e = np.asarray(ref.p_E_ref[:n], dtype=float)
    except (AttributeError, IndexError, TypeError, ValueError):
        return 0.0
    d = float(np.max(np.einsum("ij,ij->i", p_c - p_e, e_n)))
    w = transition_width_m
    if d <= -0.5 * w:
        return 0.0
    if d >= 0.5 * w:
        return 1.0
    return 0.5 * (1.0 - math.cos(math.pi * (d + 0.5 * w) / w))


class DisturbanceHandling:
    """The state of both mechanisms for one scheme (module doc): the disturbance tilt and the
    realised arm shift (fed to and taken from the inner step), the reference's known contact
    force and free-flight factor (set per solve) and the NMPC's disturbance wrench."""

    def __init__(
        self,
        *,
        consistent_nmpc_state: bool,
        position_arm_correction: bool,
        disturbance_model: bool,
        step_s: float,
        transition_width_m: float,
        p_be_body: EndEffectorOffsetBody,
    ):
        self.consistent_nmpc_state = consistent_nmpc_state
        self.position_arm_correction = position_arm_correction
        self.disturbance_model = disturbance_model
        self.step_s = step_s
        self.transition_width_m = transition_width_m
        self._p_be_body = p_be_body  # base CoG -> EE, body (m)
        self.reset()

    def reset(self) -> None:
        self.dist_tilt = np.zeros(3)  # low-passed disturbance tilt (B, rad)
        self.arm_shift = 0.0  # the part of the eta1 correction the servo has realised (rad)
        self.F_known = np.zeros(3)  # the reference's contact force F_ref,0 (world, N)
        self.free_flight = 1.0  # g = 1 - i_c
        self.wrench = np.zeros(6)  # [F_dist (world, N); M_dist (B, N m)] of the last solve

    def initial_state(self, x0: np.ndarray) -> np.ndarray:
        """The NMPC's x0 of the measured state x0 (changed in place): with the consistent state,
        the disturbance tilt taken out and joint 1 shifted by the realised arm correction."""
        if self.consistent_nmpc_state:
            d = self.dist_tilt
            if d.any():
                x0[X_QUAT] = quat_mul(x0[X_QUAT], quat_from_rotvec(-d))
            if self.position_arm_correction:
                x0[X_ETA.start] += self.arm_shift
        return x0

    def read_reference(self, ref: Any) -> None:
        """Take the reference's contact force and free-flight factor for the next solve."""
        F_ref = getattr(ref, "F_ref", None)
        self.F_known = np.asarray(F_ref[0], dtype=float) if F_ref is not None else np.zeros(3)
        self.free_flight = 1.0 - contact_indicator_now(ref, self.step_s, self.transition_width_m)

    def take_inner_outputs(self, o: dict) -> None:
        """Carry the inner step's low-passed tilt and arm shift to the next tick."""
        if self.consistent_nmpc_state:
            self.dist_tilt = o["dist_tilt"]
            self.arm_shift = float(o["arm_shift"][0])

    def nmpc_disturbance(self, q: np.ndarray, wrench: WrenchEstimate) -> tuple[np.ndarray, np.ndarray]:
        """F_dist, M_dist of the offset-free NMPC model (module doc) at the pose q."""
        g = self.free_flight
        F_known = self.F_known
        M_known = np.zeros(3)
        if g > 0.0 and F_known.any():  # the moment about the base of the force the NMPC already has
            R = quat_to_rot(q[3:7])
            M_known = np.cross(self._p_be_body(q), R.T @ F_known)
        F_dist = g * (wrench.force_world_n - F_known)
        M_dist = g * (wrench.moment_body_nm - M_known)
        self.wrench = np.concatenate((F_dist, M_dist))
        return F_dist, M_dist

    def nmpc_reference(self, ref: Any, q: np.ndarray, wrench: WrenchEstimate, scheme_name: str) -> Any:
        """A copy of ``ref`` with the wrench estimate as ``F_hat`` (the force cost's 4-4) and,
        with the disturbance model, ``F_dist`` / ``M_dist``."""
        F_hat = wrench.force_world_n.copy()
        if not self.disturbance_model:
            return dataclasses.replace(ref, F_hat=F_hat)
        F_dist, M_dist = self.nmpc_disturbance(q, wrench)
        if not all(hasattr(ref, n) for n in ("F_dist", "M_dist")):
            raise TypeError(
                f"{scheme_name} with the disturbance model needs a reference with F_dist and M_dist "
                f"(an NmpcReference), got {type(ref).__name__}"
            )
        return dataclasses.replace(ref, F_hat=F_hat, F_dist=F_dist, M_dist=M_dist)
