"""The figures a reader trusts (:mod:`experiments.plots`), checked on the matplotlib objects they
draw: distinguishable rotor lines and labelled bounds, joints solid vs commands dashed, 3-D
paths with equal axis scales, the metric window shaded and the flight phases marked, and in a
writing flight the surface and the reference's offset into it."""

from __future__ import annotations

import math

import matplotlib.pyplot as plt
import numpy as np
import pytest
from matplotlib.patches import Polygon, Rectangle

from dsam_companion.runtime.statemachine import State
from dsam_companion.runtime.telemetry import STATE_CODE
from experiments import plots

N = 1000
DT = 0.01


def _record(*, wall_y_m: float | None = None, ref_behind_m: float = 0.01, states: bool = True) -> dict:
    """A synthetic flight: an eight 1 m wide at 1 m height with a 2 cm height error; with
    ``wall_y_m`` the EE writes on a wall y = wall_y_m (normal -y) and the reference sits
    ``ref_behind_m`` behind it; phases take-off 1-2 s, trajectory 2-8 s, landing 8-9 s."""
    t = np.arange(N) * DT
    s = np.sin(2 * np.pi * t / 10)
    ref = np.column_stack([0.5 * s, 0.25 * np.sin(4 * np.pi * t / 10), np.ones(N)])
    p = ref + [0.0, 0.0, 0.02]
    fn = np.zeros((N, 3))
    ic = np.zeros(N)
    if wall_y_m is not None:
        ref = np.column_stack([0.5 * s, np.full(N, wall_y_m + ref_behind_m), 1 + 0.2 * s])
        p = ref.copy()
        p[:, 1] = wall_y_m
        fn[:, 1] = -1.0  # the wall pushes the vehicle back (-y)
        ic[:] = 1.0
    state = np.full(N, float(STATE_CODE[State.READY]))
    for name, t0, t1 in (("TAKEOFF", 1, 2), ("TRAJECTORY", 2, 8), ("LAND", 8, 9), ("DISARMED", 9, 99)):
        state[(t >= t0) & (t < t1)] = float(STATE_CODE[State[name]])
    rec = {
        "t_s": t,
        "p_e_world_m": p,
        "p_e_ref_world_m": ref,
        "n_e_world": np.tile([1.0, 0, 0], (N, 1)),
        "n_e_ref_world": np.tile([1.0, 0, 0], (N, 1)),
        "f_n_ref_n": ic * 1.0,
        "contact_indicator_ref": ic,
        "f_normal_world_n": fn,
        "f_friction_world_n": np.zeros((N, 3)),
        "rotor_cmd_rad_s": np.column_stack([np.full(N, 1100.0), np.full(N, 850.0)] * 2),
        "eta_rad": np.column_stack([0.3 * s, np.zeros(N)]),
        "joint_cmd_rad": np.column_stack([0.3 * s + 0.01, np.zeros(N)]),
    }
    if states:
        rec["state"] = state
    return rec


@pytest.fixture
def figures(monkeypatch):
    """Keep each figure open instead of saving it: ``{file name: figure}``."""
    kept = {}

    def keep(fig, path):
        kept[path.name] = fig
        return path

    monkeypatch.setattr(plots, "_save", keep)
    yield kept
    plt.close("all")


def _span_x(ax) -> tuple[float, float]:
    """The x extent of the one shaded span (axvspan: a Rectangle, or a Polygon before 3.9)."""
    (span,) = [p for p in ax.patches if isinstance(p, (Polygon, Rectangle))]
    if isinstance(span, Rectangle):
        return span.get_x(), span.get_x() + span.get_width()
    xs = span.get_xy()[:, 0]
    return xs.min(), xs.max()


def _lines(ax, label_part: str):
    return [ln for ln in ax.get_lines() if label_part in str(ln.get_label())]


def test_rotor_lines_are_distinguishable_and_the_bounds_labelled(figures, tmp_path):
    plots.plot_rotor_speeds(_record(), tmp_path / "r.png", speed_max_rad_s=2000.0, speed_min_rad_s=0.0)
    ax, dax = figures["r.png"].axes
    rotors = [_lines(ax, f"rotor {i}")[0] for i in range(1, 5)]
    styles = {(ln.get_color(), str(ln.get_linestyle()), ln.get_linewidth()) for ln in rotors}
    assert len(styles) == 4
    # rotors 1 and 3 fly the same speed: the one drawn on top is thinner, so both show
    assert rotors[2].get_linewidth() < rotors[0].get_linewidth()
    texts = [t.get_text() for t in ax.texts]
    assert "bound: max 2000 rad/s" in texts and "bound: min 0 rad/s" in texts
    assert {ln.get_ydata()[0] for ln in ax.get_lines() if len(ln.get_ydata()) == 2} >= {0.0, 2000.0}
    assert len(_lines(dax, "rotor")) == 4


def test_joints_solid_and_commands_dashed(figures, tmp_path):
    plots.plot_joints(_record(), tmp_path / "j.png")
    for ax in figures["j.png"].axes:
        (angle,) = _lines(ax, "angle")
        (cmd,) = _lines(ax, "command")
        assert angle.get_linestyle() == "-"
        assert cmd.get_linestyle() not in ("-", "None")
        assert angle.get_color() != cmd.get_color()


def test_3d_path_has_equal_axis_scales(figures, tmp_path):
    """A 1 m wide eight with a 2 cm height offset: each axis's box length is in proportion to
    its span, and the spans are the data's (the height stays small)."""
    plots.plot_ee_path_3d(_record(), tmp_path / "p.png")
    ax = figures["p.png"].axes[0]
    spans = np.array([np.ptp(ax.get_xlim()), np.ptp(ax.get_ylim()), np.ptp(ax.get_zlim())])
    box = np.asarray(ax.get_box_aspect())
    np.testing.assert_allclose(box / box[0], spans / spans[0], rtol=1e-6)
    assert spans[0] == pytest.approx(1.0 * 1.05, rel=0.01)
    assert spans[2] < 0.1 * spans[0]  # the z axis is not stretched to the box
    assert "equal axis scales" in ax.get_title()


@pytest.mark.parametrize("name", ["e.png", "a.png"])
def test_error_plots_shade_the_metric_window_and_mark_the_phases(figures, tmp_path, name):
    draw = plots.plot_position_errors if name == "e.png" else plots.plot_abs_errors
    draw(_record(), tmp_path / name)
    for ax in figures[name].axes:
        assert _span_x(ax) == pytest.approx((2.0, 7.99))  # the trajectory phase
        starts = sorted({ln.get_xdata()[0] for ln in ax.get_lines() if len(set(ln.get_xdata())) == 1})
        assert starts == pytest.approx([1.0, 2.0, 8.0])
    labels = {t.get_text() for t in figures[name].axes[0].texts}
    assert labels == {"take-off", "trajectory", "landing"}
    assert "metric window" in [h.get_label() for h in figures[name].axes[0].get_legend().legend_handles]


def test_a_record_without_phases_shades_the_given_window(figures, tmp_path):
    plots.plot_abs_errors(_record(states=False), tmp_path / "a.png", metric_window_s=(3.0, 5.0))
    assert _span_x(figures["a.png"].axes[0]) == pytest.approx((3.0, 5.0))
    assert len(figures["a.png"].axes[0].texts) == 0  # no phases known: none marked


def test_writing_plots_draw_the_surface_and_the_reference_offset(figures, tmp_path):
    rec = _record(wall_y_m=0.95, ref_behind_m=0.01)
    p, n = plots.contact_surface(rec)
    assert p[1] == pytest.approx(0.95) and n == pytest.approx([0.0, -1.0, 0.0])
    assert plots.reference_offset_m(rec, (p, n)) == pytest.approx(-0.01)
    paths = plots.plot_all(rec, tmp_path)
    assert "surface_distance.png" in [q.name for q in paths]
    ax3 = figures["ee_path_3d.png"].axes[0]
    assert "reference 1.0 cm behind the surface" in ax3.get_title()
    assert ax3.collections and "surface" in [h.get_label() for h in ax3.get_legend().legend_handles]
    fig = figures["surface_distance.png"]
    for ax in fig.axes:
        surface = [ln for ln in ax.get_lines() if ln.get_label() == "surface"]
        assert surface and surface[0].get_ydata()[0] == 0.0
        (ref,) = [ln for ln in ax.get_lines() if ln.get_label() == "reference"]
        assert np.nanmean(ref.get_ydata()) == pytest.approx(-1.0)  # cm
    notes = [t.get_text() for t in fig.axes[1].texts]
    assert any(t.startswith("reference 1.0 cm behind the surface") for t in notes)
    for name in ("ee_position_errors.png", "ee_abs_errors.png"):
        assert "reference sits 1.0 cm behind the surface" in figures[name]._suptitle.get_text()


def test_no_surface_without_contact(tmp_path):
    rec = _record()
    assert plots.contact_surface(rec) is None
    names = [q.name for q in plots.plot_all(rec, tmp_path, speed_max_rad_s=2000.0)]
    assert "surface_distance.png" not in names and "contact_forces.png" not in names
    assert all((tmp_path / q).stat().st_size > 5000 for q in names)


def test_overlaid_flights_stay_distinguishable(figures, tmp_path):
    rec = _record()
    plots.plot_abs_errors([("a", rec), ("b", rec), ("c", rec)], tmp_path / "o.png")
    ax = figures["o.png"].axes[0]
    lines = [_lines(ax, x)[0] for x in "abc"]
    assert len({(str(ln.get_linestyle()), ln.get_linewidth()) for ln in lines}) == 3
    assert lines[0].get_linewidth() > lines[1].get_linewidth() > lines[2].get_linewidth()
    assert not math.isclose(lines[0].get_alpha() or 1.0, 1.0)
