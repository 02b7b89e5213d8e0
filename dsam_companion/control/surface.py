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

Contact overdue (the reference ``contact_overdue_m`` past the expected surface, plus the search,
and no contact seen yet): the reference force the NMPC expects (its dynamics 4-9 and force cost
4-6) is zero until the first contact, then ramps up over ``force_ramp_s`` from it: a surface
that is not there is not pushed on (else the expected force accelerates the vehicle into the
gap, and the late touch is an impact).

Each stage's end-effector and base positions move by the same offset along e_n (a translation:
velocities and accelerations are unchanged), and the surface point p_c moves to the estimated
surface, so the NMPC's contact indicator 4-8 sees the penetration of the real surface. A
reference without a contact force is returned unchanged (free flight, the eights).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np

from ..config.controller import SurfaceTrackingParams
from ..model.so3 import quat_to_rot_np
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
        """(n,) 0 ... 1 per stage: 1 while contact came when expected; once overdue, none until
        the first contact, then a min-jerk ramp over ``force_ramp_s`` from it."""
        if not self.overdue:
            return np.ones(n)
        if self.t_touch_s is None:
            return np.zeros(n)
        k = np.arange(n)
        u = np.clip((t_s + self.stage_step_s * k - self.t_touch_s) / self.p.force_ramp_s, 0.0, 1.0)
        return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))

    def adjust(self, ref: Any, t_s: float, q: np.ndarray, f_hat_world_n: np.ndarray) -> Any:
        """``ref`` for a surface where it was found (module doc); unchanged without contact force."""
        F_ref = getattr(ref, "F_ref", None)  # (a test's stand-in reference may have none)
        if not self.p.enabled or F_ref is None or not np.any(F_ref):
            return ref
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
        if self.depth_m is not None:
            lim = self.p.max_surface_error_m
            est = min(max(self.depth_m, -lim), lim)
            depth = np.minimum(d_ref + max(self.search_m, est), est + self.p.max_penetration_m)
            surface = est
        shift = (d_ref - depth)[:, None] * e_n  # along e_n: positive moves towards the vehicle
        x = np.array(ref.x_ref, dtype=float)
        x[..., 0:3] += shift if x.ndim == 2 else shift[0]  # (a stand-in reference: one state)
        F = F_ref * self.force_scale(t_s, len(F_ref))[:, None]
        return dataclasses.replace(ref, x_ref=x, p_E_ref=p_E + shift, p_c=p_c - surface * e_n, F_ref=F)

    @staticmethod
    def _asks_contact(ref: Any) -> bool:
        F = np.asarray(ref.F_ref[0], dtype=float)
        return bool(np.linalg.norm(F) > 0.0)
