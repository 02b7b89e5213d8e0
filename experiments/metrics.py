"""Experiment metrics. These definitions are the only ones; the README repeats them.

Evaluation window: samples with t >= ``t_eval_start_s`` (default 0).

- ``ee_pos_rmse_m`` / ``ee_pos_max_m``: RMS / maximum over the window of the end-effector
  position error ||p_e - p_e_ref|| (m, world, true state from the plant).
- ``ee_att_rmse_rad`` / ``ee_att_max_rad``: RMS / maximum of the end-effector direction error
  arccos(n_e . n_e_ref) (rad): the angle between the true and the reference pointing direction
  (the thesis's phi_err; the roll about the arm, eta2, is irrelevant in every experiment).
- ``force_normal_mean_n`` / ``force_normal_rmse_n``: mean of the true contact normal-force
  magnitude, and RMS of (|F_n| - f_n_ref), over the samples where the reference expects contact
  (i_c >= 0.99) and the time since the first true contact is at least ``contact_transient_s``
  (default 1 s, excluding the impact transient). NaN when there is no such sample.
- ``force_first_touch_peak_n``: the largest true contact normal-force magnitude |F_n| from the
  first true contact to ``contact_transient_s`` after it (the impact the force metrics above
  leave out; with an approach phase it stays near the reference force). NaN without contact.
- ``contact_fraction``: fraction of the samples in the window where the reference expects contact
  (i_c >= 0.99) at which the end effector truly touches (|F_n| > 0); the impact transient is not
  left out (a late first contact counts against it). NaN when the reference never expects contact.
- ``rotor_saturation_fraction``: fraction of ticks at which any rotor command is within
  0.5 rad/s of its bound.
- ``diverged``: the run produced a non-finite state, an end-effector error above 1 m, or a tilt
  above 80 deg (the run is then stopped).
- ``sim_time_s`` / ``wall_time_s``: simulated and elapsed time of the run.
"""

from __future__ import annotations

import math

import numpy as np

SATURATION_MARGIN_RAD_S = 0.5
DIVERGENCE_EE_ERROR_M = 1.0
DIVERGENCE_TILT_RAD = math.radians(80.0)


def tilt_rad(q_wxyz: np.ndarray) -> np.ndarray:
    """Angle between body z and world z for [w, x, y, z] rows."""
    q = np.atleast_2d(q_wxyz)
    # R_33 = 1 - 2 (x^2 + y^2)
    r33 = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    return np.arccos(np.clip(r33, -1.0, 1.0))


def is_diverged_state(p_e_err_m: float, q_wxyz: np.ndarray, *values: np.ndarray) -> bool:
    if not all(np.all(np.isfinite(v)) for v in (q_wxyz, *values)) or not math.isfinite(p_e_err_m):
        return True
    return p_e_err_m > DIVERGENCE_EE_ERROR_M or float(tilt_rad(q_wxyz)[0]) > DIVERGENCE_TILT_RAD


def compute_metrics(
    rec: dict[str, np.ndarray],
    *,
    speed_min_rad_s: float,
    speed_max_rad_s: float,
    t_eval_start_s: float = 0.0,
    contact_transient_s: float = 1.0,
    diverged: bool = False,
    wall_time_s: float = float("nan"),
) -> dict[str, float | bool]:
    t = rec["t_s"]
    sel = t >= t_eval_start_s
    e_pos = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
    cosang = np.einsum("ij,ij->i", rec["n_e_world"], rec["n_e_ref_world"])
    e_att = np.arccos(np.clip(cosang, -1.0, 1.0))

    def rms(x):
        return float(np.sqrt(np.mean(x**2))) if x.size else float("nan")

    fn = np.linalg.norm(rec["f_normal_world_n"], axis=1)
    touching = fn > 1e-6
    if np.any(touching):
        t_first = t[np.argmax(touching)]
        csel = sel & (rec["contact_indicator_ref"] >= 0.99) & (t >= t_first + contact_transient_s)
        first = (t >= t_first) & (t <= t_first + contact_transient_s)
        peak = float(fn[first].max())
    else:
        csel = np.zeros_like(sel)
        peak = float("nan")
    expects = sel & (rec["contact_indicator_ref"] >= 0.99)
    contact_fraction = float(np.mean(touching[expects])) if np.any(expects) else float("nan")
    cmd = rec["rotor_cmd_rad_s"]
    sat = np.any(
        (cmd <= speed_min_rad_s + SATURATION_MARGIN_RAD_S)
        | (cmd >= speed_max_rad_s - SATURATION_MARGIN_RAD_S),
        axis=1,
    )
    return {
        "ee_pos_rmse_m": rms(e_pos[sel]),
        "ee_pos_max_m": float(e_pos[sel].max()) if np.any(sel) else float("nan"),
        "ee_att_rmse_rad": rms(e_att[sel]),
        "ee_att_max_rad": float(e_att[sel].max()) if np.any(sel) else float("nan"),
        "force_normal_mean_n": float(fn[csel].mean()) if np.any(csel) else float("nan"),
        "force_normal_rmse_n": rms(fn[csel] - rec["f_n_ref_n"][csel]) if np.any(csel) else float("nan"),
        "force_first_touch_peak_n": peak,
        "contact_fraction": contact_fraction,
        "rotor_saturation_fraction": float(np.mean(sat[sel])) if np.any(sel) else float("nan"),
        "diverged": bool(diverged),
        "sim_time_s": float(t[-1] - t[0]) if t.size else 0.0,
        "wall_time_s": float(wall_time_s),
    }


def jsonable(metrics: dict) -> dict:
    """Metrics for JSON: non-finite floats become null, numpy scalars plain numbers."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (np.floating, np.integer, np.bool_)):
            v = v.item()
        if isinstance(v, float) and not math.isfinite(v):
            v = None
        out[k] = v
    return out
