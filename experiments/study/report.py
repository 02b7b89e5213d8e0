"""``dsam-sim study-report DIR``: a study's result table read back into a Markdown summary and
figures.

``DIR/summary.md``: per experiment, case and scheme the number of flights, the failure rate
(a task that raised, or a flight that diverged), and the median, 95th percentile and maximum
of the EE position RMSE and maximum, the EE direction RMSE, the normal-force RMSE and the rotor
saturation, over the flights that did not fail (a diverged flight's errors cover only the part
it flew). The errors of failed tasks are listed.

``DIR/figures/``: ``distribution_<metric>.png`` (per scheme, box plots of the metric),
``<metric>_vs_<parameter>.png`` (the metric against each varied parameter, one colour per
scheme) and ``failures.png`` (the failed samples over the first two varied parameters).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np

from .engine import read_table

SUMMARY_METRICS = (
    ("ee_pos_rmse_m", "EE pos RMSE [cm]", 100.0),
    ("ee_pos_max_m", "EE pos max [cm]", 100.0),
    ("ee_att_rmse_rad", "EE dir RMSE [deg]", 180.0 / math.pi),
    ("force_normal_rmse_n", "F_n RMSE [N]", 1.0),
    ("rotor_saturation_fraction", "rotor sat. [%]", 100.0),
)


def _float(text: str) -> float:
    try:
        return float(text)
    except ValueError:
        return float("nan")


def load_results(out_dir: str | Path) -> tuple[list[dict[str, str]], list[str], list[str]]:
    """(rows, varied parameter columns, metric columns) of ``out_dir/results.csv``."""
    path = Path(out_dir) / "results.csv"
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no result table (run `dsam-sim study FILE --out {out_dir}` first)")
    meta = json.loads((Path(out_dir) / "study.json").read_text())
    return read_table(path), list(meta["parameters"]), list(meta["metrics"])


def _stats(values: list[float]) -> tuple[float, float, float]:
    a = np.array([v for v in values if math.isfinite(v)])
    if a.size == 0:
        return (math.nan,) * 3
    return float(np.median(a)), float(np.percentile(a, 95)), float(a.max())


def _fmt(v: float, scale: float) -> str:
    return "–" if not math.isfinite(v) else f"{v * scale:.2f}"


def summary_markdown(rows: list[dict[str, str]], metrics: list[str], title: str) -> str:
    groups: dict[tuple[str, str, str], list[dict[str, str]]] = {}
    for r in rows:
        groups.setdefault((r["experiment"], r["case"], r["scheme"]), []).append(r)
    shown = [(k, t, s) for k, t, s in SUMMARY_METRICS if k in metrics]
    head = "| experiment | case | scheme | flights | failure rate [%] | " + " | ".join(
        f"{t} median / p95 / max" for _, t, _ in shown
    )
    lines = [f"# {title}", "", head + " |", "|" + "---|" * (5 + len(shown))]
    for (exp, case, scheme), rs in groups.items():
        ok = [r for r in rs if r["failed"] != "true"]
        cells = []
        for key, _, scale in shown:
            med, p95, mx = _stats([_float(r[key]) for r in ok])
            cells.append(f"{_fmt(med, scale)} / {_fmt(p95, scale)} / {_fmt(mx, scale)}")
        rate = 100.0 * (len(rs) - len(ok)) / len(rs)
        lines.append(
            f"| {exp} | {case or '–'} | {scheme} | {len(rs)} | {rate:.1f} | " + " | ".join(cells) + " |"
        )
    errors = [r for r in rows if r["status"] != "ok"]
    if errors:
        lines += ["", "## Failed tasks", ""]
        lines += [f"- task {r['index']} ({r['scheme']}, sample {r['sample']}): {r['error']}" for r in errors]
    return "\n".join(lines) + "\n"


def write_report(out_dir: str | Path, *, plots: bool = True) -> Path:
    """``out_dir/summary.md`` (and the figures); returns the summary's path."""
    out = Path(out_dir)
    rows, params, metrics = load_results(out)
    marker = out / "study.json"
    meta = json.loads(marker.read_text()) if marker.is_file() else {}
    title = meta.get("name", out.name)
    path = out / "summary.md"
    path.write_text(summary_markdown(rows, metrics, title))
    if plots:
        from .plots import plot_study

        plot_study(rows, params, metrics, out / "figures", scaled=set(meta.get("scaled", ())))
    return path


__all__ = ["load_results", "summary_markdown", "write_report"]
