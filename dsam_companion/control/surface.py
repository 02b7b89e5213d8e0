"""Surface tracking: a contact reference that tolerates a surface that is not where the task
expects it.

Why: a writing reference lies a fixed depth (``behind_m``, 1 cm) behind the surface the task
names. On a stiff surface the end effector stops where the real surface is, so a surface 2 cm
closer than expected leaves the reference 3 cm behind it (the position error pushes: too much
force), one 2 cm farther leaves the reference 1 cm short of it (no contact at all).

What it does, once per NMPC solve and only while the reference asks for a contact force:

* contact (the external-force estimate along e_n above ``detect_force_n``): the surface is where
  the end effector is; its depth behind the expected surface, d_s = (p_c - p_e)^T e_n, is
  low-passed (``surface_filter_s``); the reference penetration, moved deeper by d_s where the
  surface is farther, is capped at d_s + ``max_penetration_m`` (the depth the task asks behind
  the surface it actually touches);
* no contact although the reference is in contact (i_c >= 0.99 at its first stage): the surface
  is farther; the reference is moved deeper along -e_n at ``search_speed_mps``, at most
  ``max_surface_error_m``.

The reference force the NMPC expects (its dynamics 4-9 and force cost 4-6) is zero until the
first contact seen, then ramps up over ``force_ramp_s`` from it: a surface that is not there
(yet) is not pushed on (else the expected force accelerates the vehicle into the gap, and the
touch is an impact). Contact overdue (the reference ``contact_overdue_m`` past the expected
surface, plus the search, and no contact seen yet): the reference's penetration behind the
surface found ramps in with that force, so a late touch is no step in the position reference.

Contact before the force is asked (a surface closer than expected, touched during the approach,
while the reference force is still zero): the surface is where the end effector is (as above),
and no stage's reference goes deeper than that surface until the reference asks for a force
(then the rule above takes over, continuously: the penetration grows with the reference's).
Else the reference would keep moving into a surface that already stops the end effector, with
no contact force expected, and the position loop's integral action would press harder and harder.
This needs a reference with a surface (a p_c, e_n other than ``NO_SURFACE_P``, ``NO_SURFACE_N``
of :mod:`~dsam_companion.reference.trajectories`): free flight is never adjusted.

Each stage's end-effector and base positions move by the same offset along e_n (a translation:
velocities and accelerations are unchanged), and the surface point p_c moves to the estimated
surface, so the NMPC's contact indicator 4-8 sees the penetration of the real surface. A
reference without a surface is returned unchanged (free flight, the eights).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..config.controller import SurfaceTrackingParams
from ..model.so3 import quat_to_rot_np
from ..reference.trajectories import NO_SURFACE_N, NO_SURFACE_P
from .indi import EndEffectorOffsetBody

IN_CONTACT_INDICATOR = 0.99


class SurfaceTracker:
    """The estimated surface depth and the search offset of one scheme (module doc)."""

    def __init__(
        self,
        params: SurfaceTrackingParams,
        p_be_body: EndEffectorOffsetBody,
        solve_period_s: float,
        stage_step_s: float,
    ):
        self.p = params
        self._p_be_body = p_be_body
        self.dt = solve_period_s
        self.stage_step_s = stage_step_s
        self.reset()

    def reset(self) -> None:
        self.depth_m: float | None = None  # the real surface's depth behind the expected one (m)
        self.search_m = 0.0  # how much deeper than asked the reference has been moved searching
        self.in_contact = False
        self.t_touch_s: float | None = None  # the first contact seen
        self.overdue = False  # the reference passed the expected surface with no contact seen

    def force_scale(self, t_s: float, n: int) -> np.ndarray:
        """(n,) 0 ... 1 per stage: none until the first contact, then a min-jerk ramp over
        ``force_ramp_s`` from it (module doc)."""
        if self.t_touch_s is None:
            return np.zeros(n)
        k = np.arange(n)
        u = np.clip((t_s + self.stage_step_s * k - self.t_touch_s) / self.p.force_ramp_s, 0.0, 1.0)
        return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))

    def adjust(self, ref: Any, t_s: float, q: np.ndarray, f_hat_world_n: np.ndarray) -> Any:
        """``ref`` for a surface where it was found (module doc); unchanged without contact force."""
        F_ref = getattr(ref, "F_ref", None)  # (a test's stand-in reference may have none)
        if not self.p.enabled or F_ref is None:
            return ref
        if not np.any(F_ref):
            return self._before_force(ref, q, f_hat_world_n)
        F_ref = np.asarray(F_ref, dtype=float)
        p_c, e_n, p_E = (np.asarray(a, dtype=float) for a in (ref.p_c, ref.e_n, ref.p_E_ref))
        e0 = e_n[0]
        p_e = q[0:3] + quat_to_rot_np(q[3:7]) @ self._p_be_body(q)
        self.in_contact = float(f_hat_world_n @ e0) > self.p.detect_force_n
        d_ref = np.einsum("ij,ij->i", p_c - p_E, e_n)  # the reference's penetration (expected surface)
        if self.t_touch_s is None and not self.in_contact:
            self.overdue |= d_ref[0] - self.search_m > self.p.contact_overdue_m
        if self.in_contact:
            if self.t_touch_s is None:
                self.t_touch_s = float(t_s)
            d_meas = float((p_c[0] - p_e) @ e0)
            a = min(1.0, self.dt / self.p.surface_filter_s)
            self.depth_m = d_meas if self.depth_m is None else self.depth_m + a * (d_meas - self.depth_m)
        elif d_ref[0] >= self.p.max_penetration_m - 1e-9 and self._asks_contact(ref):
            self.search_m = min(self.search_m + self.p.search_speed_mps * self.dt, self.p.max_surface_error_m)
        depth = d_ref + self.search_m
        surface = self.search_m
        scale = self.force_scale(t_s, len(F_ref))
        if self.depth_m is not None:
            est = self._surface_estimate()
            depth = self._capped_depth(d_ref, est, scale if self.overdue else np.ones(len(d_ref)))
            surface = est
        return self._shifted(ref, d_ref - depth, surface, F_ref=F_ref * scale[:, None])

    def _before_force(self, ref: Any, q: np.ndarray, f_hat_world_n: np.ndarray) -> Any:
        """``ref`` held in front of a surface touched before the force is asked (module doc)."""
        p_c, e_n, p_E = (np.asarray(a, dtype=float) for a in (ref.p_c, ref.e_n, ref.p_E_ref))
        if np.array_equal(p_c[0], NO_SURFACE_P) and np.array_equal(e_n[0], NO_SURFACE_N):
            return ref  # free flight: no surface to touch
        e0 = e_n[0]
        p_e = q[0:3] + quat_to_rot_np(q[3:7]) @ self._p_be_body(q)
        d_meas = float((p_c[0] - p_e) @ e0)
        # a push farther out than the tolerated surface error is not this surface
        self.in_contact = (
            float(f_hat_world_n @ e0) > self.p.detect_force_n and d_meas > -self.p.max_surface_error_m
        )
        if self.in_contact:
            if self.t_touch_s is None:
                self.t_touch_s = 0.0  # seen (before any force was asked: no force ramp is owed)
            a = min(1.0, self.dt / self.p.surface_filter_s)
            self.depth_m = d_meas if self.depth_m is None else self.depth_m + a * (d_meas - self.depth_m)
        if self.depth_m is None:
            return ref
        est = self._surface_estimate()
        d_ref = np.einsum("ij,ij->i", p_c - p_E, e_n)
        return self._shifted(ref, d_ref - self._capped_depth(d_ref, est, np.ones(len(d_ref))), est)

    def _surface_estimate(self) -> float:
        """The touched surface's depth behind the expected one (m), within ``max_surface_error_m``."""
        lim = self.p.max_surface_error_m
        return min(max(self.depth_m, -lim), lim)

    def _capped_depth(self, d_ref: np.ndarray, est_m: float, scale: np.ndarray) -> np.ndarray:
        """Each stage's reference depth behind the expected surface once the surface was touched
        ``est_m`` behind it: moved deeper with a farther surface (and the search), and at most as
        far behind the touched surface as the reference is behind the expected one (0 ...
        ``max_penetration_m``): a closer surface is pressed on the reference's own schedule; and
        at most ``scale`` (the force ramp after an overdue touch) of ``max_penetration_m``, so a
        surface found late is pressed with the force ramp, not with a step in the position."""
        behind = np.minimum(np.clip(d_ref, 0.0, self.p.max_penetration_m), self.p.max_penetration_m * scale)
        return np.minimum(d_ref + max(self.search_m, est_m), est_m + behind)

    @staticmethod
    def _shifted(ref: Any, shift_m: np.ndarray, surface_m: float, **changes: Any) -> Any:
        """``ref`` with each stage's positions moved ``shift_m`` along e_n (towards the vehicle)
        and its surface point ``surface_m`` behind the expected one."""
        p_c, e_n, p_E = (np.asarray(a, dtype=float) for a in (ref.p_c, ref.e_n, ref.p_E_ref))
        shift = shift_m[:, None] * e_n
        x = np.array(ref.x_ref, dtype=float)
        x[..., 0:3] += shift if x.ndim == 2 else shift[0]  # (a stand-in reference: one state)
        return dataclasses.replace(ref, x_ref=x, p_E_ref=p_E + shift, p_c=p_c - surface_m * e_n, **changes)

    @staticmethod
    def _asks_contact(ref: Any) -> bool:
        F = np.asarray(ref.F_ref[0], dtype=float)
        return bool(np.linalg.norm(F) > 0.0)
