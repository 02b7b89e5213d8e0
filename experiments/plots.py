"""Figures of a flight, like the thesis's (Figs. 5-1 ... 5-6, 5-13 ... 5-19): 3-D end-effector
path, position errors, absolute position/attitude error, contact normal and friction forces,
distance to the writing surface, rotor speeds, joint angles. Every function takes one record or
several ``(label, record)`` pairs (overlaid) and writes a PNG.

What a reader can rely on:

- the 3-D path is drawn with equal axis scales (a 2 cm height error looks like 2 cm beside a
  1 m eight); the title says so;
- the metric window (the samples :mod:`experiments.metrics` averages over) is shaded in every
  time plot, and a flight record with a ``state`` channel (a companion flight: loopback,
  ``dsam-companion review``) has its phases marked: take-off, trajectory, landing;
- rotor commands have a colour and a line style per rotor, the speed bounds are drawn and
  labelled with their values;
- joint angles are solid, their commands dashed;
- a flight in contact has the surface drawn (in the 3-D path and in ``surface_distance.png``)
  and the reference's offset into the surface annotated. The surface is the one given
  (``surfaces=``) or, when none is given, the plane through the points where the end effector
  touched, with the mean direction of the contact normal force as its normal.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple", "tab:brown", "tab:pink"]
# colour, line style, width, opacity per rotor: wide and light first, thin and dark on top, so
# that two rotors flying the same speed (a symmetric vehicle's pairs) both stay visible
ROTOR_STYLES = [
    ("tab:blue", "-", 2.6, 0.45),
    ("tab:orange", "-", 2.6, 0.45),
    ("navy", (0, (4, 2)), 1.0, 1.0),
    ("darkred", (0, (1, 1.5)), 1.2, 1.0),
]
WINDOW_COLOR = "tab:green"
CONTACT_INDICATOR_MIN = 0.99  # as experiments.metrics: the reference expects contact


def _styled(runs) -> list[tuple[str, dict, dict]]:
    """``(label, record, line style)`` per run: one run a thin line; several runs wide and light
    first, thinner and dashed later, so that flights on top of each other stay distinguishable."""
    n = len(runs)
    out = []
    for i, ((label, rec), c) in enumerate(zip(runs, COLORS * (1 + n // len(COLORS)), strict=False)):
        if n == 1:
            style = {"color": c, "lw": 0.9}
        else:
            lw = 2.6 - 1.7 * i / (n - 1)
            ls = ["-", (0, (5, 2)), (0, (3, 1, 1, 1)), (0, (1, 1))][min(i, 3)] if i else "-"
            style = {"color": c, "lw": lw, "ls": ls, "alpha": 0.55 if i == 0 else 0.95}
        out.append((label, rec, style))
    return out


def _runs(records) -> list[tuple[str, dict]]:
    if isinstance(records, dict):
        return [("flight", records)]
    return list(records)


# --- phases and the metric window ---------------------------------------------------------


def _phase_codes() -> dict[str, tuple[float, ...]]:
    from dsam_companion.runtime.statemachine import State
    from dsam_companion.runtime.telemetry import STATE_CODE

    return {
        "take-off": (float(STATE_CODE[State.TAKEOFF]),),
        "trajectory": (float(STATE_CODE[State.TRAJECTORY]),),
        "landing": (float(STATE_CODE[State.LAND]), float(STATE_CODE[State.TOUCHDOWN])),
    }


def phase_starts(rec: dict) -> list[tuple[str, float]]:
    """``[(phase, start time s)]`` of a record with a ``state`` channel (the companion's state
    codes): the first tick of take-off, trajectory and landing; [] without one."""
    if "state" not in rec or len(rec["state"]) == 0:
        return []
    out = []
    for name, codes in _phase_codes().items():
        hit = np.isin(rec["state"], codes)
        if np.any(hit):
            out.append((name, float(rec["t_s"][np.argmax(hit)])))
    return out


def metric_window(rec: dict, given: tuple[float, float] | None = None) -> tuple[float, float]:
    """The time span the metrics cover: ``given``, else the trajectory phase of a record with a
    ``state`` channel, else the whole record."""
    if given is not None:
        return float(given[0]), float(given[1])
    t = rec["t_s"]
    if "state" in rec and len(t):
        traj = np.isin(rec["state"], _phase_codes()["trajectory"])
        if np.any(traj):
            return float(t[traj][0]), float(t[traj][-1])
    return (float(t[0]), float(t[-1])) if len(t) else (0.0, 0.0)


def _mark_time_axes(axes, rec: dict, window: tuple[float, float] | None) -> None:
    """Shade the metric window and mark the phase starts on each axis (labels on the first)."""
    t0, t1 = metric_window(rec, window)
    phases = phase_starts(rec)
    for j, ax in enumerate(axes):
        ax.axvspan(t0, t1, color=WINDOW_COLOR, alpha=0.08, lw=0, label="metric window" if j == 0 else None)
        for name, ts in phases:
            ax.axvline(ts, color="0.35", lw=0.8, ls=(0, (1, 2)))
            if j == 0:
                ax.annotate(
                    name,
                    (ts, 1.0),
                    xycoords=("data", "axes fraction"),
                    xytext=(2, -2),
                    textcoords="offset points",
                    va="top",
                    fontsize=7,
                    color="0.25",
                )


# --- surfaces ------------------------------------------------------------------------------


def contact_surface(rec: dict) -> tuple[np.ndarray, np.ndarray] | None:
    """``(point_m, unit normal)`` of the plane the end effector touched (world): the mean true
    EE position over the touching samples and the mean direction of the true contact normal
    force (on the vehicle: it points out of the surface). None without contact."""
    fn = rec["f_normal_world_n"]
    mag = np.linalg.norm(fn, axis=1)
    touching = np.isfinite(mag) & (mag > 1e-6)
    if not np.any(touching):
        return None
    n = (fn[touching] / mag[touching, None]).mean(axis=0)
    n /= np.linalg.norm(n)
    return rec["p_e_world_m"][touching].mean(axis=0), n


def _surfaces_for(runs, surfaces) -> list[tuple[np.ndarray, np.ndarray]]:
    if surfaces is not None:
        return [(np.asarray(p, float), np.asarray(n, float) / np.linalg.norm(n)) for p, n in surfaces]
    for _, rec in runs:
        s = contact_surface(rec)
        if s is not None:
            return [s]
    return []


def reference_offset_m(rec: dict, surface: tuple[np.ndarray, np.ndarray]) -> float | None:
    """Mean signed distance (m) of the reference EE position from ``surface`` where the reference
    expects contact (negative: behind the surface, inside the wall); None when it never does."""
    sel = rec["contact_indicator_ref"] >= CONTACT_INDICATOR_MIN
    if not np.any(sel):
        return None
    p, n = surface
    return float(np.mean((rec["p_e_ref_world_m"][sel] - p) @ n))


def _draw_plane_3d(ax, surface, pts: np.ndarray) -> None:
    """The part of the plane ``surface`` that the points ``pts`` span (projected onto it)."""
    p, n = surface
    a = np.cross(n, [0.0, 0.0, 1.0]) if abs(n[2]) < 0.9 else np.cross(n, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(n, a)
    ua, ub = (pts - p) @ a, (pts - p) @ b
    pad = 0.05 * max(float(np.ptp(ua)), float(np.ptp(ub)), 1e-3)
    u, v = np.meshgrid(
        np.linspace(ua.min() - pad, ua.max() + pad, 2), np.linspace(ub.min() - pad, ub.max() + pad, 2)
    )
    plane = p[:, None, None] + a[:, None, None] * u + b[:, None, None] * v
    ax.plot_surface(plane[0], plane[1], plane[2], color="0.6", alpha=0.3, lw=0)
    ax.plot([], [], [], color="0.6", lw=6, alpha=0.5, label="surface")


# --- the figures ---------------------------------------------------------------------------


def _set_equal_3d(ax, pts: np.ndarray) -> None:
    """Equal scales on x, y, z: each axis spans its data range (at least 5 % of the largest,
    so that a flat path stays visible) around its centre, and the box has those proportions."""
    lo, hi = np.nanmin(pts, axis=0), np.nanmax(pts, axis=0)
    span = np.maximum(hi - lo, 0.05 * max(float(np.max(hi - lo)), 1e-3)) * 1.05
    mid = (lo + hi) / 2
    ax.set_xlim(mid[0] - span[0] / 2, mid[0] + span[0] / 2)
    ax.set_ylim(mid[1] - span[1] / 2, mid[1] + span[1] / 2)
    ax.set_zlim(mid[2] - span[2] / 2, mid[2] + span[2] / 2)
    ax.set_box_aspect(tuple(span))


def plot_ee_path_3d(records, path: Path, surfaces=None) -> Path:
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    runs = _runs(records)
    ref = runs[0][1]["p_e_ref_world_m"]
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.2, label="reference")
    for label, rec, style in _styled(runs):
        p = rec["p_e_world_m"]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], **style, label=label)
    pts = np.vstack([ref] + [r["p_e_world_m"] for _, r in runs])
    pts = pts[np.all(np.isfinite(pts), axis=1)]
    title = "End-effector path (world), equal axis scales"
    for s in _surfaces_for(runs, surfaces):
        _draw_plane_3d(ax, s, pts)
        off = reference_offset_m(runs[0][1], s)
        if off is not None:
            title += (
                f"\nreference {100 * abs(off):.1f} cm {'behind' if off < 0 else 'in front of'} the surface"
            )
    _set_equal_3d(ax, pts)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title(title, fontsize=10)
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_position_errors(records, path: Path, metric_window_s=None, note: str | None = None) -> Path:
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 6.5))
    runs = _runs(records)
    for label, rec, style in _styled(runs):
        e = rec["p_e_world_m"] - rec["p_e_ref_world_m"]
        for i, ax in enumerate(axes):
            ax.plot(rec["t_s"], 100 * e[:, i], **style, label=label)
    _mark_time_axes(axes, runs[0][1], metric_window_s)
    for ax, name in zip(axes, "xyz", strict=True):
        ax.set_ylabel(f"e_{name} [cm]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("End-effector position error p_e - p_e,ref (world)" + (f"\n{note}" if note else ""))
    return _save(fig, path)


def plot_abs_errors(records, path: Path, metric_window_s=None, note: str | None = None) -> Path:
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    runs = _runs(records)
    for label, rec, style in _styled(runs):
        e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
        cosang = np.einsum("ij,ij->i", rec["n_e_world"], rec["n_e_ref_world"])
        phi = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        axes[0].plot(rec["t_s"], 100 * e, **style, label=label)
        axes[1].plot(rec["t_s"], phi, **style, label=label)
    _mark_time_axes(axes, runs[0][1], metric_window_s)
    axes[0].set_ylabel("||e|| [cm]")
    axes[1].set_ylabel("phi_err [deg]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Absolute end-effector position and direction error" + (f"\n{note}" if note else ""))
    return _save(fig, path)


def plot_contact_forces(records, path: Path, metric_window_s=None) -> Path:
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    runs = _runs(records)
    r0 = runs[0][1]
    axes[0].plot(r0["t_s"], r0["f_n_ref_n"] * r0["contact_indicator_ref"], "k--", lw=1.0, label="reference")
    for label, rec, style in _styled(runs):
        axes[0].plot(rec["t_s"], np.linalg.norm(rec["f_normal_world_n"], axis=1), **style, label=label)
        axes[1].plot(rec["t_s"], np.linalg.norm(rec["f_friction_world_n"], axis=1), **style, label=label)
    _mark_time_axes(axes, r0, metric_window_s)
    axes[0].set_ylabel("|F_n| [N]")
    axes[1].set_ylabel("|F_f| [N]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Contact normal and friction force (true, from the plant)")
    return _save(fig, path)


def plot_surface_distance(records, path: Path, surface, metric_window_s=None) -> Path:
    """Signed distance of the true and the reference EE position from ``surface`` (0: on it,
    negative: behind it): the whole flight above, the contact phase enlarged below, with the
    reference's mean offset where it expects contact annotated."""
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 6))
    runs = _runs(records)
    p, n = surface
    r0 = runs[0][1]
    off = reference_offset_m(r0, surface)
    for ax in axes:
        ax.axhline(0.0, color="0.3", lw=2.0, label="surface")
        ax.plot(r0["t_s"], 100 * (r0["p_e_ref_world_m"] - p) @ n, "k--", lw=1.0, label="reference")
        for label, rec, style in _styled(runs):
            ax.plot(rec["t_s"], 100 * (rec["p_e_world_m"] - p) @ n, **style, label=label)
        ax.set_ylabel("distance [cm]")
        ax.grid(alpha=0.3)
    _mark_time_axes(axes, r0, metric_window_s)
    if off is not None:
        sel = r0["contact_indicator_ref"] >= CONTACT_INDICATOR_MIN
        lim = max(3.0 * 100 * abs(off), 1.0)
        axes[1].set_ylim(-lim, lim)
        axes[1].set_title("contact phase enlarged", fontsize=9)
        t_mid = float(np.median(r0["t_s"][sel]))
        axes[1].annotate(
            f"reference {100 * abs(off):.1f} cm {'behind' if off < 0 else 'in front of'} the surface"
            " (mean where it expects contact)",
            (t_mid, 100 * off),
            xytext=(0, -26 if off < 0 else 26),
            textcoords="offset points",
            ha="center",
            fontsize=8,
            arrowprops={"arrowstyle": "->", "lw": 0.8},
        )
    axes[0].legend(fontsize=8, loc="upper right")
    axes[1].set_xlabel("t [s]")
    fig.suptitle("End-effector distance from the surface along its normal (positive: in front)", fontsize=10)
    return _save(fig, path)


def plot_rotor_speeds(
    records,
    path: Path,
    speed_max_rad_s: float | None = None,
    speed_min_rad_s: float | None = None,
    metric_window_s=None,
) -> Path:
    """Per run: the commanded rotor speeds with the bounds (above) and each rotor's difference
    from the mean of the four (below: rotors that fly at nearly the same speed stay apart)."""
    runs = _runs(records)
    fig, axes = plt.subplots(2 * len(runs), 1, sharex=True, figsize=(8, 4.6 * len(runs)), squeeze=False)
    for j, (label, rec) in enumerate(runs):
        ax, dax = axes[2 * j, 0], axes[2 * j + 1, 0]
        cmd = rec["rotor_cmd_rad_s"]
        mean = cmd.mean(axis=1)
        for i, (c, ls, lw, alpha) in enumerate(ROTOR_STYLES):
            for a, y in ((ax, cmd[:, i]), (dax, cmd[:, i] - mean)):
                a.plot(rec["t_s"], y, color=c, ls=ls, lw=lw, alpha=alpha, label=f"rotor {i + 1}")
        for value, name in ((speed_max_rad_s, "max"), (speed_min_rad_s, "min")):
            if value is not None:
                ax.axhline(value, color="k", ls=(0, (5, 3)), lw=0.9)
                ax.annotate(
                    f"bound: {name} {value:g} rad/s",
                    (1.0, value),
                    xycoords=("axes fraction", "data"),
                    xytext=(-3, 3 if name == "min" else -10),
                    textcoords="offset points",
                    ha="right",
                    fontsize=7,
                )
        lo, hi = ax.get_ylim()
        ax.set_ylim(lo, hi + 0.12 * (hi - lo))  # room for the phase labels above the upper bound
        _mark_time_axes([ax, dax], rec, metric_window_s)
        ax.set_ylabel("command [rad/s]")
        dax.set_ylabel("minus mean [rad/s]")
        ax.set_title(f"{label}: commanded rotor speeds", fontsize=9)
        dax.set_title(f"{label}: each rotor's command minus the mean of the four", fontsize=9)
        for a in (ax, dax):
            a.grid(alpha=0.3)
        dax.legend(fontsize=7, ncol=5, loc="lower right")
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)


def plot_joints(records, path: Path, metric_window_s=None) -> Path:
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 4.8))
    runs = _runs(records)
    for (label, rec), c in zip(runs, COLORS, strict=False):
        for i, ax in enumerate(axes):
            ax.plot(rec["t_s"], np.degrees(rec["eta_rad"][:, i]), color=c, lw=1.4, label=f"{label}: angle")
            ax.plot(
                rec["t_s"],
                np.degrees(rec["joint_cmd_rad"][:, i]),
                color="k" if len(runs) == 1 else c,
                lw=0.9,
                ls=(0, (4, 2)),
                label=f"{label}: command",
            )
    _mark_time_axes(axes, runs[0][1], metric_window_s)
    axes[0].set_ylabel("eta_1 [deg]")
    axes[1].set_ylabel("eta_2 [deg]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    fig.suptitle("Joint angles (solid) and commands (dashed)")
    return _save(fig, path)


def plot_all(
    records,
    out_dir: Path,
    *,
    speed_max_rad_s: float | None = None,
    speed_min_rad_s: float | None = None,
    metric_window_s: tuple[float, float] | None = None,
    surfaces=None,
    prefix: str = "",
) -> list[Path]:
    """Every figure of one flight or an overlay of several into ``out_dir``. ``metric_window_s``:
    the metrics' time span (default: see :func:`metric_window`); ``surfaces``: ``[(point_m,
    normal)]`` of the writing surfaces (default: the plane of the contact points, if any)."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    w = metric_window_s
    runs = _runs(records)
    found = _surfaces_for(runs, surfaces)
    note = None
    if found and (off := reference_offset_m(runs[0][1], found[0])) is not None:
        side = "behind" if off < 0 else "in front of"
        note = (
            f"in contact the reference sits {100 * abs(off):.1f} cm {side} the surface (surface_distance.png)"
        )
    paths = [
        plot_ee_path_3d(records, out_dir / f"{prefix}ee_path_3d.png", surfaces),
        plot_position_errors(records, out_dir / f"{prefix}ee_position_errors.png", w, note),
        plot_abs_errors(records, out_dir / f"{prefix}ee_abs_errors.png", w, note),
        plot_rotor_speeds(
            records, out_dir / f"{prefix}rotor_speeds.png", speed_max_rad_s, speed_min_rad_s, w
        ),
        plot_joints(records, out_dir / f"{prefix}joint_angles.png", w),
    ]
    if any(
        np.any(np.nan_to_num(np.linalg.norm(r["f_normal_world_n"], axis=1)) > 0) or np.any(r["f_n_ref_n"] > 0)
        for _, r in runs
    ):
        paths.append(plot_contact_forces(records, out_dir / f"{prefix}contact_forces.png", w))
    if found:
        paths.append(plot_surface_distance(records, out_dir / f"{prefix}surface_distance.png", found[0], w))
    return paths


def _save(fig, path: Path) -> Path:
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
