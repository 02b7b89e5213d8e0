"""Figures of a study's result table (``dsam-sim study-report``): the distribution of each
metric per scheme, each metric against each varied parameter, and where the failures are."""

from __future__ import annotations

import math
import re
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from ..plots import COLORS  # noqa: E402


def _num(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return math.nan


def _slug(text: str) -> str:
    return re.sub(r"[^A-Za-z0-9_]+", "_", text).strip("_")


def _save(fig, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_study(
    rows: list[dict[str, str]], params: list[str], metrics: list[str], out: Path, scaled=()
) -> list[Path]:
    """Every figure of the module's docstring into ``out``; returns their paths. A parameter in
    ``scaled`` was varied as a factor of its nominal value: its axis says so."""

    def label(p: str) -> str:
        return f"{p}: factor of the nominal" if p in scaled else p

    schemes = list(dict.fromkeys(r["scheme"] for r in rows))
    ok = [r for r in rows if r["failed"] != "true"]
    numeric = [m for m in metrics if m != "diverged" and any(math.isfinite(_num(r[m])) for r in ok)]
    numeric_params = [p for p in params if all(math.isfinite(_num(r[p])) for r in rows)]
    paths = []
    for m in numeric:
        fig, ax = plt.subplots(figsize=(6.0, 4.0))
        data = [[v for r in ok if r["scheme"] == s and math.isfinite(v := _num(r[m]))] for s in schemes]
        ax.boxplot([d or [math.nan] for d in data], whis=(5, 95))
        ax.set_xticks(range(1, len(schemes) + 1), schemes)
        ax.set_ylabel(m)
        ax.set_title(f"{m} per scheme\n(whiskers 5th-95th percentile; failed flights left out)", fontsize=10)
        paths.append(_save(fig, out / f"distribution_{_slug(m)}.png"))
        for p in numeric_params:
            fig, ax = plt.subplots(figsize=(6.0, 4.0))
            for s, c in zip(schemes, COLORS, strict=False):
                pts = np.array([(_num(r[p]), _num(r[m])) for r in ok if r["scheme"] == s])
                if pts.size:
                    ax.plot(pts[:, 0], pts[:, 1], ".", color=c, label=s, alpha=0.7)
            ax.set_xlabel(label(p))
            ax.set_ylabel(m)
            ax.legend(fontsize=8)
            paths.append(_save(fig, out / f"{_slug(m)}_vs_{_slug(p)}.png"))
    if numeric_params:
        px = numeric_params[0]
        py = numeric_params[1] if len(numeric_params) > 1 else None
        fig, ax = plt.subplots(figsize=(6.0, 4.5))
        for s, c in zip(schemes, COLORS, strict=False):
            for failed, marker in ((False, "."), (True, "x")):
                sel = [r for r in rows if r["scheme"] == s and (r["failed"] == "true") == failed]
                if sel:
                    x = [_num(r[px]) for r in sel]
                    y = [_num(r[py]) if py else schemes.index(s) for r in sel]
                    ax.plot(
                        x,
                        y,
                        marker,
                        color=c,
                        ms=7 if failed else 4,
                        label=f"{s} {'failed' if failed else 'ok'}",
                    )
        ax.set_xlabel(label(px))
        ax.set_ylabel(label(py) if py else "scheme")
        ax.set_title("Failures (x) over the varied parameters")
        ax.legend(fontsize=7)
        paths.append(_save(fig, out / "failures.png"))
    return paths
