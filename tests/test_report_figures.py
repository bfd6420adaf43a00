"""What the report's figures show and where (issue 26): legends outside the data, one
y-range per quantity, the paper's levels and convergence episodes marked, a health
figure with one line per reading and full labels; the readings table naming each
reading once, and appendix letters that run on. Pure: hand-made curves, no store."""

from __future__ import annotations

import numpy as np
import pandas as pd

from reports.figures import Curve, SeedSeries, curves_figure, health_figure
from reports.pdf_report import appendices
from reports.tables import Table, blank_repeats, split_groups, to_markdown


def ramp(a: float, b: float, n: int = 60) -> np.ndarray:
    return np.linspace(a, b, n)


def panels() -> dict[str, list[Curve]]:
    return {"ddpg": [Curve("random", [ramp(-400, -100)] * 3),
                     Curve("dynamic", [ramp(200, -500), ramp(200, -450)])],
            "sac": [Curve("random", [ramp(-50, 0)] * 2),
                    Curve("dynamic", [ramp(0, 20)] * 2)]}


def data_axes(fig) -> list:
    return [ax for ax in fig.axes if ax.get_title()]


def test_panels_share_one_y_range_and_no_legend_sits_on_the_data() -> None:
    fig = curves_figure("t", panels())
    axes = data_axes(fig)
    assert [ax.get_title() for ax in axes] == ["DDPG", "SAC"]
    assert axes[0].get_ylim() == axes[1].get_ylim()
    lo, hi = axes[0].get_ylim()
    assert lo < -500 and hi > 200  # every curve of every panel (and the paper's levels)
    assert all(ax.get_legend() is None for ax in axes)
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert len(legends) == 3  # one under each panel, the key under all
    for ax in fig.axes:  # the legends' axes are not data axes: nothing drawn in them
        if ax.get_legend() is not None:
            assert not ax.lines and not ax.axison


def test_the_papers_levels_and_convergence_episodes_are_marked() -> None:
    fig = curves_figure("t", panels())
    ddpg = data_axes(fig)[0]
    levels = sorted(ln.get_ydata()[0] for ln in ddpg.get_lines()
                    if ln.get_label() == "_paper")
    assert levels == [-111.25, 80.70]  # Table 4: DDPG random, dynamic (reward all)
    assert not ddpg.texts  # the paper's values are named in the legend, off the data
    legend = [t.get_text() for t in fig.axes[1].get_legend().get_texts()]  # DDPG's
    # the paper's DDPG converges at ~3000, beyond our 60 episodes: said so; its levels
    # are means over its 5000 episodes, said so
    assert "paper: converged at ~3000, beyond our 60 episodes" in legend
    assert {"paper 81 (mean over 5000 ep.)", "paper -111 (mean over 5000 ep.)"} <= set(legend)
    key = [t.get_text() for t in fig.axes[-1].get_legend().get_texts()]
    assert any("IQM over seeds" in k for k in key)
    # a curve that is not the paper's (the validation page's) gets no paper mark
    other = curves_figure("t", {"ddpg": [Curve("ours", [ramp(0, 1)] * 2)]})
    assert not [ln for ln in data_axes(other)[0].get_lines() if ln.get_label() == "_paper"]
    assert not any("paper" in t.get_text() for ax in other.axes if ax.get_legend()
                   for t in ax.get_legend().get_texts())


def seed(label: str, level: float, unhealthy: bool = False, flagged: float = np.nan
         ) -> SeedSeries:
    n = 40
    cols = {"return": np.full(n, level), "explore": np.linspace(1, 0.05, n),
            "saturation": np.full(n, 0.5), "q_abs": np.full(n, abs(level) + 1)}
    return SeedSeries(label, np.arange(1.0, n + 1), cols, unhealthy, flagged)


def test_health_rows_draw_one_line_per_reading_with_full_labels() -> None:
    bad = " unhealthy: q_above_cap, saturation"
    rows = [("DDPG dynamic R_target+R_obstacle",
             [seed(f"s{k}-r_time_far=equation{bad}", -300.0 - k, True, 5.0) for k in range(5)]
             + [seed(f"s{k}-r_time_far=prose", -100.0) for k in range(3)]),
            ("SAC random R_all", [seed("s0-r_time_far=equation-sac_alpha=fixed", 50.0),
                                  seed("s1-r_time_far=equation-sac_alpha=fixed", 60.0)])]
    fig = health_figure("t", rows)
    titled = [ax for ax in fig.axes if ax.get_legend() is not None]
    assert [ax.get_legend().get_title().get_text() for ax in titled] == [
        "DDPG dynamic R_target+R_obstacle", "SAC random R_all"]  # in full
    entries = [t.get_text() for t in titled[0].get_legend().get_texts()]
    assert entries == ["r_time_far=equation\n5 runs, 5 unhealthy",
                       "r_time_far=prose\n3 runs, 0 unhealthy"]
    assert [t.get_text() for t in titled[1].get_legend().get_texts()] == [
        "r_time_far=equation, sac_alpha=fixed\n2 runs, 0 unhealthy"]
    assert "q_above_cap 5, saturation 5" in " ".join(
        " ".join(t.get_text().split()) for t in titled[0].texts)
    panels_ = [ax for ax in fig.axes if ax.get_legend() is None and ax.axison]
    ret_ddpg, ret_sac = panels_[0], panels_[4]
    # 8 seeds, two readings: two median lines (the all-unhealthy one dashed)
    medians = [ln for ln in ret_ddpg.get_lines()
               if len(ln.get_xdata()) > 2 and ln.get_marker() == "None"]  # not the ▲
    assert len(medians) == 2 and [ln.get_linestyle() for ln in medians] == ["--", "-"]
    assert ret_ddpg.get_ylim() == ret_sac.get_ylim()  # one range for the returns
    # σ from 1 to 0.05: more than a decade, a log axis of its own (α and σ differ)
    assert panels_[1].get_yscale() == "log"


def readings_table() -> Table:
    disp = pd.DataFrame({"Study": ["r", "r", "r", "s"],
                         "Reading": ["r = a", "r = a", "r = b", "s = x"],
                         "Claim": ["c1", "", "c1", "c1"], "Verdict": ["no"] * 4})
    return Table("claims_by_reading", "Claims by reading", disp.copy(), disp)


def test_the_readings_table_names_each_reading_once() -> None:
    t = readings_table()
    shown = blank_repeats(t.display)
    assert list(shown["Study"]) == ["r", "", "", "s"]
    assert list(shown["Reading"]) == ["r = a", "", "r = b", "s = x"]
    md = to_markdown(t)
    assert md.count("r = a") == 1 and md.count("| r |") == 1
    parts = split_groups(t)
    assert [p.caption for p in parts] == [
        "Claims by reading (study r; reading r = a)", "Claims by reading (study r; reading r = b)",
        "Claims by reading (study s; reading s = x)"]
    assert all(list(p.display.columns) == ["Claim", "Verdict"] for p in parts)
    assert [len(p.display) for p in parts] == [2, 1, 1]
    plain = Table("x", "x", pd.DataFrame({"A": [1]}), pd.DataFrame({"A": ["1"]}))
    assert split_groups(plain) == [plain]


def test_appendix_letters_run_on_when_one_is_empty() -> None:
    def table(rows: int) -> Table:
        d = pd.DataFrame({"Run": [f"r{i}" for i in range(rows)]})
        return Table("t", "t", d, d)

    titles = [title for title, _ in appendices(table(2), table(0), table(2))]
    assert titles == ["Runs aggregated", "Learner health per run"]  # → A and B
    assert len(appendices(table(2), table(1), table(2))) == 3
