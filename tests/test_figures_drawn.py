"""Figures that draw what their titles say (issue 37.5): Figure 9 only where a
configuration has random and dynamic runs, Figure 10 only where there is more than one
reward subset, else a line saying why; the remedies figure with one colour per arm,
fixed by its name, the same in the health figure; coinciding lines both visible; and no
text on another or on the data (read back from the drawn figure's text boxes). Pure:
hand-made runs and curves, no store."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import to_rgba
from matplotlib.figure import Figure
from matplotlib.text import Text
from matplotlib.transforms import Bbox

from reports import report_figures
from reports.fetch import GridData
from reports.figure_style import ARM_COLORS, arm_color, coincide, name_colors
from reports.figures import Curve, SeedSeries, curves_figure, curves_height, health_figure
from reports.pdf import LANDSCAPE
from reports.pdf_report import CURVES_PAD
from reports.remedies_figure import ArmCurve, remedies_figure, remedies_height

N = 60
ARMS = {"none": {}, "layernorm+bc": {"critic_norm": "layernorm", "bc_alpha": "2.5"},
        "bootstrap_guide": {"bootstrap_guide": "True"}}


def grid(configs: list[tuple[str, str, str, str]], seeds: int = 2) -> tuple[GridData,
                                                                              pd.DataFrame]:
    """A GridData and its per-run frame: per (algo, strategy, reward, arm), ``seeds``
    runs with a return curve, periodic evaluations and no final evaluation."""
    rows, episodes, evals, params = [], {}, {}, {}
    for algo, strategy, reward, arm in configs:
        for seed in range(seeds):
            rid = f"{algo}-{strategy}-{reward}-{arm}-{seed}"
            rows.append({"run_id": rid, "run_name": f"{algo}-{strategy}-{reward}-s{seed}-{arm}",
                         "algo": algo, "strategy": strategy, "reward": reward, "seed": seed,
                         "final_reached_pct": np.nan, "note": ""})
            level = -100.0 * (1 + list(ARMS).index(arm)) if arm != "bootstrap_guide" else -100
            episodes[rid] = pd.DataFrame({"episode": np.arange(1, N + 1),
                                          "return": np.linspace(0, level, N) + seed})
            evals[rid] = pd.DataFrame({"episode": [20, 40, 60],
                                       "reached_rate": [0.0, 0.5 * seed, 1.0]})
            params[rid] = {"strategy": strategy, **ARMS[arm]}
    runs = pd.DataFrame(rows)
    return GridData("g", runs, episodes, evals, params), runs


def test_a_remedies_grid_draws_neither_paper_figure_and_says_why() -> None:
    data, runs = grid([(a, "dynamic", "all", arm) for a in ("ddpg", "sac") for arm in ARMS])
    paper = runs[runs["run_id"].str.contains("-none-")]
    curves, notes = report_figures.paper_curves(data, paper, pd.DataFrame())
    assert curves == {}
    assert notes == [report_figures.NO_FIG9,
                     report_figures.NO_FIG10.format(only="R_all")]
    fp = report_figures.plan(data, runs, paper, pd.DataFrame(), [])
    assert fp.absent == ["fig9", "fig10"]  # an earlier build's files are removed
    md = "".join(fp.markdown())
    assert "fig9.png" not in md and "fig10.png" not in md and "not drawn" in md
    assert "(fig_remedies.png)" in md
    assert [c.arm for c in fp.arms["ddpg"]] == ["none", "bootstrap_guide", "layernorm+bc"]


def test_figure_9_needs_both_strategies_and_figure_10_several_subsets() -> None:
    prefix = [(a, s, "all", "none") for a in ("ddpg", "td3") for s in ("random", "dynamic")]
    data, runs = grid(prefix)
    curves, notes = report_figures.paper_curves(data, runs, pd.DataFrame())
    assert list(curves) == ["fig9"] and notes == [report_figures.NO_FIG10.format(
        only="R_all")]
    assert curves["fig9"][0] == "Figure 9: random vs dynamic action selection (reward all)"
    standard = prefix + [("ddpg", "dynamic", r, "none") for r in ("target_obstacle",
                                                                  "energy_time")]
    data, runs = grid(standard)
    curves, notes = report_figures.paper_curves(data, runs, pd.DataFrame())
    assert list(curves) == ["fig9", "fig10"] and notes == []
    title, panels = curves["fig10"]
    assert title == ("Figure 10: reward subsets R_target+R_obstacle, R_energy+R_time, "
                     "R_all (strategy dynamic)")
    assert [c.label for c in panels["ddpg"]] == ["R_target+R_obstacle", "R_energy+R_time",
                                                 "R_all"]
    # a grid whose every run has one remedy: the figure names its arm
    data, runs = grid([("ddpg", s, "all", "layernorm+bc") for s in ("random", "dynamic")])
    curves, _ = report_figures.paper_curves(data, runs, pd.DataFrame())
    assert curves["fig9"][0].endswith("(reward all; arm layernorm+bc)")


def colour_of(line) -> tuple:
    return to_rgba(line.get_color())


def test_one_colour_per_arm_in_every_panel_and_in_the_health_figure() -> None:
    data, runs = grid([(a, "dynamic", "all", arm) for a in ("ddpg", "sac") for arm in ARMS])
    fp = report_figures.plan(data, runs, runs[runs["run_id"].str.contains("-none-")],
                             pd.DataFrame(), [])
    fig = remedies_figure("t", fp.arms)
    panels = [ax for ax in fig.axes if ax.axison]
    assert len(panels) == 4  # return and reach, per algorithm
    for ax in panels:
        got = [colour_of(ln) for ln in ax.get_lines() if len(ln.get_xdata()) > 1]
        assert got == [to_rgba(arm_color(a)) for a in ("none", "bootstrap_guide",
                                                       "layernorm+bc")]
    assert to_rgba(arm_color("none")) != to_rgba(arm_color("layernorm+bc"))
    assert arm_color("something+new") == arm_color("something+new")  # stable fallback
    # the health figure: the same colours, by name, whatever the order of the seeds
    ep = np.arange(1.0, N + 1)
    cols = {"return": np.linspace(0, -1, N), "explore": np.linspace(1, 0.1, N),
            "saturation": np.full(N, 0.3), "q_abs": np.linspace(1, 9, N)}
    def seeds(order: list[str]) -> list[SeedSeries]:
        return [SeedSeries(f"s0-{a}", ep, {k: v * (1 + i) for k, v in cols.items()},
                           arm=a) for i, a in enumerate(order)]
    rows = [("DDPG dynamic R_all", seeds(["layernorm+bc", "none"])),
            ("SAC dynamic R_all", seeds(["none", "bootstrap_guide", "layernorm+bc"]))]
    health = health_figure("t", rows)
    legends = [ax.get_legend() for ax in health.axes if ax.get_legend() is not None]
    for leg in legends:
        names = [t.get_text().split(":")[0].split("\n")[0] for t in leg.get_texts()]
        assert names == [a for a in ARM_COLORS if a in names]  # the arms' order
        assert [to_rgba(h.get_facecolor(), 1) for h in leg.legend_handles] == [
            to_rgba(arm_color(n)) for n in names]
    assert name_colors(["r=a", "none", "r=b"]) == {"none": "black", "r=a": "tab:blue",
                                                  "r=b": "tab:orange"}


def test_a_panel_of_six_curves_draws_all_six_each_in_its_own_colour() -> None:
    # The validation page's SAC panel has six sides (ours, TorchRL, REDQ, CrossQ, SB3,
    # sb3-contrib's CrossQ): zipped with the five base colours, the sixth was dropped.
    x = np.linspace(0.0, 1.0, N)
    curves = [Curve(f"side {i}", [-100.0 * i + 10 * x, -100.0 * i + 12 * x]) for i in range(6)]
    fig = curves_figure("six", {"sac": curves})
    ax = fig.axes[0]
    labels = [line.get_label() for line in ax.get_lines() if not line.get_label().startswith("_")]
    assert [lab.split(" (")[0] for lab in labels] == [c.label for c in curves]
    assert len({line.get_color() for line in ax.get_lines()
                if not line.get_label().startswith("_")}) == 6


def test_lines_that_coincide_take_turns_so_both_show() -> None:
    y = np.linspace(0, -500, 40)
    assert coincide([y, y + 0.1, y + 100]) == [(0, 2), (1, 2), (0, 1)]
    arm = lambda a, ys: ArmCurve(a, "dynamic", [ys, ys], [(np.array([20.0, 40]),  # noqa: E731
                                                           np.array([0.0, 0]))] * 2)
    fig = remedies_figure("t", {"ddpg": [arm("none", y), arm("bootstrap_guide", y),
                                         arm("layernorm+bc", y + 300)]})
    ret = next(ax for ax in fig.axes if ax.get_title() == "DDPG")
    styles = [ln.get_linestyle() for ln in ret.get_lines()]
    dashes = [ln._unscaled_dash_pattern for ln in ret.get_lines()]
    assert styles[2] == "-" and styles[0] == styles[1] == "--"  # drawn as dash patterns
    assert dashes[0][0] != dashes[1][0]  # offset: each shows where the other does not


def boxes(fig) -> list[tuple[str, Bbox]]:
    """Every text drawn on ``fig`` with its box in pixels: titles, axis and tick labels
    (the ticks within the view), texts, legend entries and titles."""
    canvas = FigureCanvasAgg(fig)  # the report's backend (Agg)
    canvas.draw()
    renderer = canvas.get_renderer()
    texts: list[Text] = [*fig.texts]  # the title among them
    for ax in fig.axes:
        texts += [ax.title, ax._left_title, ax._right_title, *ax.texts]
        if ax.axison:
            texts += [ax.xaxis.label, ax.yaxis.label]
            for axis, (lo, hi) in ((ax.xaxis, ax.get_xlim()), (ax.yaxis, ax.get_ylim())):
                lo, hi = min(lo, hi), max(lo, hi)
                texts += [t.label1 for t in axis.get_major_ticks()
                          if lo <= t.get_loc() <= hi]
        leg = ax.get_legend()
        if leg is not None:
            texts += [*leg.get_texts(), leg.get_title()]
    out = []
    for t in texts:
        if t.get_visible() and t.get_text().strip():
            box = t.get_window_extent(renderer)
            if box.width > 0 and box.height > 0:
                out.append((t.get_text(), box.expanded(1, 1).padded(-1)))
    return out


def assert_nothing_overlaps(fig) -> list[tuple[str, Bbox]]:
    found = boxes(fig)
    for i, (a, box_a) in enumerate(found):
        for b, box_b in found[i + 1:]:
            assert not box_a.overlaps(box_b), f"{a!r} overlaps {b!r}"
    return found


def page_rect(height_in: float) -> tuple[float, float, float, float]:
    """A figure's area on a landscape page: the text width less the PDF's pads, and
    ``height_in`` inches, as :meth:`reports.pdf.Document.figure` gives it."""
    w, h = LANDSCAPE
    left, right = (0.7 + CURVES_PAD[0]) / w, 1 - (0.7 + CURVES_PAD[2]) / w
    return left, 0.2, right, 0.2 + height_in / h


def standard_panels() -> dict[str, list[Curve]]:
    """Figure 10 of the standard study: three subsets a panel, the paper's levels close
    together (SAC: 87 and 67; DDPG: 54, 19 and 81)."""
    ramp = lambda a, b: np.linspace(a, b, 500)  # noqa: E731
    return {a: [Curve("R_target+R_obstacle", [ramp(200, -250)] * 5, 212.0, 5),
                Curve("R_energy+R_time", [ramp(-20, -260) + 20 * np.sin(np.arange(500) / 9)] * 5),
                Curve("R_all", [ramp(200, -540), ramp(200, -500)] * 2 + [ramp(0, 90)])]
            for a in ("ddpg", "td3", "sac")}


@pytest.mark.parametrize("alone", [True, False])
def test_no_text_overlaps_another_and_the_papers_labels_lie_off_the_data(alone: bool
                                                                        ) -> None:
    if alone:
        fig = curves_figure("Figure 10: reward subsets", standard_panels())
    else:  # drawn into the area a PDF page gives it (curves_height)
        fig = Figure(figsize=LANDSCAPE)
        curves_figure("", standard_panels(), fig=fig,
                      rect=page_rect(curves_height(standard_panels())))
    found = assert_nothing_overlaps(fig)
    paper = [box for text, box in found if text.startswith("paper")]
    assert len(paper) >= 9  # three levels a panel, and the convergence episodes
    data = [ax.get_window_extent() for ax in fig.axes if ax.get_title()]
    assert len(data) == 3
    for box in paper:
        assert not any(box.overlaps(d) for d in data)  # not on the data area


def test_the_remedies_and_health_figures_have_no_text_on_another() -> None:
    data, runs = grid([(a, s, "all", arm) for a in ("ddpg", "td3", "sac")
                       for s in ("dynamic", "random") for arm in ARMS])
    fp = report_figures.plan(data, runs, runs[runs["run_id"].str.contains("-none-")],
                             pd.DataFrame(), [])
    assert_nothing_overlaps(remedies_figure(fp.arms_title, fp.arms))
    page = Figure(figsize=LANDSCAPE)
    remedies_figure("", fp.arms, fig=page,
                    rect=page_rect(remedies_height(fp.arms, alone=False)))
    assert_nothing_overlaps(page)
    ep = np.arange(1.0, N + 1)
    cols = {"return": np.linspace(0, -1, N), "explore": np.linspace(1, 0.01, N),
            "saturation": np.full(N, 0.3), "q_abs": np.geomspace(1, 1e6, N)}
    rows = [(f"{a} dynamic R_all", [SeedSeries(f"s{k}-x", ep, cols, arm=arm)
                                    for arm in ARMS for k in range(3)])
            for a in ("DDPG", "SAC")]
    assert_nothing_overlaps(health_figure("t", rows))


def quick_panels() -> dict[str, list[Curve]]:
    """Figure 9 of the quick grid: returns of 30-step episodes (-40 to +15), the paper's
    levels of 300-step ones (DDPG 81 and -111, TD3 93 and -197, SAC 133 and -78)."""
    ramp = lambda a, b: np.linspace(a, b, 200)  # noqa: E731
    return {a: [Curve("random", [ramp(-35, -30) + k for k in range(3)], 174.0, 1),
                Curve("dynamic", [ramp(12, -31) + k for k in range(3)], math.nan, 0,
                      71.0, -30.7, 3)] for a in ("ddpg", "td3", "sac")}


@pytest.mark.parametrize("alone", [True, False])
def test_the_axis_is_scaled_to_our_data_and_the_papers_levels_marked_at_its_edge(
        alone: bool) -> None:
    if alone:
        fig = curves_figure("Figure 9: random vs dynamic\n200 episodes × 30 steps a run",
                            quick_panels())
    else:
        fig = Figure(figsize=LANDSCAPE)
        curves_figure("", quick_panels(), fig=fig,
                      rect=page_rect(curves_height(quick_panels())))
    found = assert_nothing_overlaps(fig)  # the paper's labels off each other and the data
    axes = [ax for ax in fig.axes if ax.get_title()]
    for ax in axes:
        lo, hi = ax.get_ylim()
        assert -45 < lo < -35 and 15 < hi < 25  # our curves, not stretched to ±200
        edge = [ln for ln in ax.get_lines() if ln.get_label() == "_paper_edge"]
        assert {(ln.get_marker(), float(ln.get_ydata()[0])) for ln in edge} == {
            ("^", 1.0), ("v", 0.0)}  # one above the top edge, one below the bottom
        assert not [ln for ln in ax.get_lines() if ln.get_label() == "_paper"]
    texts = [t for t, _ in found]
    assert "paper 81 (mean over 5000 ep.), above the axis" in texts
    assert "paper -111 (mean over 5000 ep.), below the axis" in texts
    assert "paper 133 (mean over 5000 ep.), above the axis" in texts
    # a level near our data is drawn on the axis, which takes it in
    near = {"ddpg": [Curve("dynamic", [np.linspace(60, -31, 200)] * 3)]}
    ax = next(a for a in curves_figure("t", near).axes if a.get_title())
    assert ax.get_ylim()[1] > 80.7 and [ln for ln in ax.get_lines()
                                        if ln.get_label() == "_paper"]


def test_the_health_key_is_read_at_the_figures_font_size() -> None:
    from reports.health_figure import KEY, KEY_FONT
    from reports.health_legend import FONT

    ep = np.arange(1.0, N + 1)
    cols = {"return": np.linspace(0, -1, N), "explore": np.linspace(1, 0.1, N),
            "saturation": np.full(N, 0.3), "q_abs": np.linspace(1, 9, N)}
    fig = health_figure("t", [("DDPG dynamic R_all", [SeedSeries("s0-x", ep, cols)])])
    key = next(t for t in fig.texts if t.get_text() == KEY)
    assert key.get_fontsize() == KEY_FONT >= 8 and FONT >= 7.5
    assert_nothing_overlaps(fig)
    canvas = FigureCanvasAgg(fig)
    canvas.draw()
    box = key.get_window_extent(canvas.get_renderer())
    assert box.x0 >= 0 and box.y0 >= 0 and box.x1 <= fig.bbox.width  # inside the figure
