"""Figures of a flight, like the thesis's (Figs. 5-1 ... 5-6, 5-13 ... 5-19): 3-D end-effector
path, position errors, absolute position/attitude error, contact normal and friction forces,
rotor speeds, joint angles. Every function takes one or several records (overlay) and writes PNGs.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

COLORS = ["tab:blue", "tab:orange", "tab:green", "tab:red", "tab:purple"]


def _runs(records) -> list[tuple[str, dict]]:
    if isinstance(records, dict):
        return [("flight", records)]
    return list(records)


def plot_ee_path_3d(records, path: Path) -> Path:
    fig = plt.figure(figsize=(6.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    runs = _runs(records)
    ref = runs[0][1]["p_e_ref_world_m"]
    ax.plot(ref[:, 0], ref[:, 1], ref[:, 2], "k--", lw=1.2, label="reference")
    for (label, rec), c in zip(runs, COLORS, strict=False):
        p = rec["p_e_world_m"]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color=c, lw=1.0, label=label)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_zlabel("z [m]")
    ax.set_title("End-effector path (world)")
    ax.legend(loc="upper left", fontsize=8)
    return _save(fig, path)


def plot_position_errors(records, path: Path) -> Path:
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(8, 6))
    for (label, rec), c in zip(_runs(records), COLORS, strict=False):
        e = rec["p_e_world_m"] - rec["p_e_ref_world_m"]
        for i, ax in enumerate(axes):
            ax.plot(rec["t_s"], 100 * e[:, i], color=c, lw=0.9, label=label)
    for ax, name in zip(axes, "xyz", strict=True):
        ax.set_ylabel(f"e_{name} [cm]")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    axes[-1].set_xlabel("t [s]")
    fig.suptitle("End-effector position error (world)")
    return _save(fig, path)


def plot_abs_errors(records, path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    for (label, rec), c in zip(_runs(records), COLORS, strict=False):
        e = np.linalg.norm(rec["p_e_world_m"] - rec["p_e_ref_world_m"], axis=1)
        cosang = np.einsum("ij,ij->i", rec["n_e_world"], rec["n_e_ref_world"])
        phi = np.degrees(np.arccos(np.clip(cosang, -1, 1)))
        axes[0].plot(rec["t_s"], 100 * e, color=c, lw=0.9, label=label)
        axes[1].plot(rec["t_s"], phi, color=c, lw=0.9, label=label)
    axes[0].set_ylabel("||e|| [cm]")
    axes[1].set_ylabel("phi_err [deg]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Absolute end-effector position and direction error")
    return _save(fig, path)


def plot_contact_forces(records, path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 5))
    runs = _runs(records)
    r0 = runs[0][1]
    axes[0].plot(r0["t_s"], r0["f_n_ref_n"] * r0["contact_indicator_ref"], "k--", lw=1.0, label="reference")
    for (label, rec), c in zip(runs, COLORS, strict=False):
        axes[0].plot(
            rec["t_s"], np.linalg.norm(rec["f_normal_world_n"], axis=1), color=c, lw=0.9, label=label
        )
        axes[1].plot(
            rec["t_s"], np.linalg.norm(rec["f_friction_world_n"], axis=1), color=c, lw=0.9, label=label
        )
    axes[0].set_ylabel("|F_n| [N]")
    axes[1].set_ylabel("|F_f| [N]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Contact normal and friction force (true, from the plant)")
    return _save(fig, path)


def plot_rotor_speeds(records, path: Path, speed_max_rad_s: float | None = None) -> Path:
    runs = _runs(records)
    fig, axes = plt.subplots(len(runs), 1, sharex=True, figsize=(8, 2.6 * len(runs)), squeeze=False)
    for ax, (label, rec) in zip(axes[:, 0], runs, strict=True):
        for i in range(4):
            ax.plot(rec["t_s"], rec["rotor_cmd_rad_s"][:, i], lw=0.7, label=f"w_cmd,{i + 1}")
        if speed_max_rad_s is not None:
            ax.axhline(speed_max_rad_s, color="k", ls=":", lw=0.8)
        ax.set_ylabel("[rad/s]")
        ax.set_title(f"{label}: commanded rotor speeds", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=7, ncol=4)
    axes[-1, 0].set_xlabel("t [s]")
    return _save(fig, path)


def plot_joints(records, path: Path) -> Path:
    fig, axes = plt.subplots(2, 1, sharex=True, figsize=(8, 4.5))
    for (label, rec), c in zip(_runs(records), COLORS, strict=False):
        for i, ax in enumerate(axes):
            ax.plot(rec["t_s"], np.degrees(rec["eta_rad"][:, i]), color=c, lw=0.9, label=f"{label}")
            ax.plot(rec["t_s"], np.degrees(rec["joint_cmd_rad"][:, i]), color=c, lw=0.6, ls="--")
    axes[0].set_ylabel("eta_1 [deg]")
    axes[1].set_ylabel("eta_2 [deg]")
    axes[1].set_xlabel("t [s]")
    for ax in axes:
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("Joint angles (solid) and commands (dashed)")
    return _save(fig, path)


def plot_all(records, out_dir: Path, *, speed_max_rad_s: float | None = None, prefix: str = "") -> list[Path]:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [
        plot_ee_path_3d(records, out_dir / f"{prefix}ee_path_3d.png"),
        plot_position_errors(records, out_dir / f"{prefix}ee_position_errors.png"),
        plot_abs_errors(records, out_dir / f"{prefix}ee_abs_errors.png"),
        plot_rotor_speeds(records, out_dir / f"{prefix}rotor_speeds.png", speed_max_rad_s),
        plot_joints(records, out_dir / f"{prefix}joint_angles.png"),
    ]
    runs = _runs(records)
    if any(
        np.any(np.linalg.norm(r["f_normal_world_n"], axis=1) > 0) or np.any(r["f_n_ref_n"] > 0)
        for _, r in runs
    ):
        paths.append(plot_contact_forces(records, out_dir / f"{prefix}contact_forces.png"))
    return paths


def _save(fig, path: Path) -> Path:
    path = Path(path)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
