"""Convergence means an improvement, and training success is split by who acted
(issue 28; definitions in docs/report.md): designed curves (rising, falling, flat, a
rise that falls back) through the real detector, run metrics, tables, claims and the
figure, and the success split on the paper's rate schedule. Numbers worked out by hand
in the comments."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest

from reports import metrics, paper_claims, tables
from reports.fetch import GridData
from reports.figures import Curve, curves_figure

N = 100  # episodes per designed curve; default window 5, tail 10 smoothed points


def step(before: float, after: float, jump: int = 40, n: int = N) -> np.ndarray:
    """``before`` for ``jump`` episodes, then ``after`` ± 1 alternating (noise)."""
    r = np.full(n, float(before))
    r[jump:] = after + np.where(np.arange(n - jump) % 2 == 0, -1.0, 1.0)
    return r


def test_a_rising_curve_converges():
    c = metrics.convergence(step(-200, 100))
    # smoothed s[40] (episodes 41-45) is the first at the plateau: episode 45
    assert (c.status, c.direction, c.episode) == ("converged", "up", 45.0)
    assert c.level == pytest.approx(100.0, abs=0.3) and c.start == -200.0


def test_a_falling_curve_collapses_at_the_episode_it_settles():
    # the dynamic strategy's shape: the guide alone at the cap, then down as it fades
    c = metrics.convergence(step(200, -300))
    assert (c.status, c.direction, c.episode) == ("collapsed", "down", 45.0)
    assert c.level == pytest.approx(-300.0, abs=0.3) and c.start == 200.0


def test_a_flat_curve_is_neither():
    flat = metrics.convergence(np.random.default_rng(3).normal(-50.0, 5.0, 1000))
    assert flat.status == "flat" and math.isnan(flat.episode)


def test_a_rise_that_falls_back_near_its_start_is_flat_by_the_margin():
    # 0, then 100 for 40 episodes, then 5 (no noise): L - L0 = 5 is beyond the noise
    # test (std 0) but within 10 % of the smoothed range (100): no improvement to settle
    # at. Without the margin it would "converge" at episode 75 on the way down.
    r = np.zeros(N)
    r[30:70], r[70:] = 100.0, 5.0
    c = metrics.convergence(r)
    assert c.status == "flat" and math.isnan(c.episode)
    assert metrics.convergence(r, margin=0.0).status == "converged"
    # 15 above the start is more than 10 % of the range: an improvement that settled
    r[70:] = 15.0
    assert metrics.convergence(r).status == "converged"


def test_success_split_on_the_papers_rate_schedule():
    # rate = e / 200 (SPEC §4): guide weight 1 - rate >= 0.5 for e <= 100 (100 episodes,
    # e = 100 exactly at 0.5 counts as guide-led); success on e = 91..110:
    # guide-led 10 of 100, policy-led 10 of 100
    e = np.arange(1, 201)
    ret = np.where((e > 90) & (e <= 110), 5.0, -5.0)
    guide, policy, share = metrics.success_split(ret, e / 200)
    assert (guide, policy, share) == (0.10, 0.10, 0.5)
    # the paper's success rate pools both: 20 of 200
    assert metrics.success_rate(ret) == 0.10
    # random strategy (rate = 1): the guide never acts; a missing rate is in neither group
    g, p, s = metrics.success_split(ret, np.ones(200))
    assert math.isnan(g) and p == 0.10 and s == 0.0
    rate = e / 200
    rate[:100] = np.nan
    g, p, s = metrics.success_split(ret, rate)
    assert math.isnan(g) and p == 0.10 and s == 0.0


def grid(curves: dict[tuple[str, str, str], list[np.ndarray]]) -> GridData:
    """A GridData of the given (algo, strategy, reward) → per-seed return curves, rate
    e / n for the dynamic strategy and 1 for random, one greedy evaluation each."""
    runs, eps, evs = [], {}, {}
    for (algo, strategy, reward), seeds in curves.items():
        for seed, ret in enumerate(seeds):
            rid = f"{algo}-{strategy}-{reward}-s{seed}"
            runs.append({"run_id": rid, "run_name": rid, "algo": algo, "strategy": strategy,
                         "reward": reward, "seed": seed, "note": ""})
            n = ret.size
            rate = np.arange(1, n + 1) / n if strategy == "dynamic" else np.ones(n)
            eps[rid] = pd.DataFrame({"episode": np.arange(1, n + 1), "return": ret,
                                     "reached": (ret > 0).astype(float), "rate": rate})
            evs[rid] = pd.DataFrame({"episode": [n], "reached_rate": [0.0],
                                     "success_rate": [0.0], "return": [-1.0]})
    return GridData("designed", pd.DataFrame(runs), eps, evs)


@pytest.fixture(scope="module")
def collapsed_dynamic() -> pd.DataFrame:
    """SAC: dynamic collapses (R_all and energy_time), random and target_obstacle rise."""
    return tables.run_metrics(grid({
        ("sac", "dynamic", "all"): [step(200, -300), step(200, -300, jump=50)],
        ("sac", "random", "all"): [step(-400, -100, jump=60)] * 2,
        ("sac", "dynamic", "target_obstacle"): [step(-400, -100)],
        ("sac", "dynamic", "energy_time"): [step(200, -300)]}))


def test_run_metrics_name_the_collapse_and_take_no_std_after_it(collapsed_dynamic):
    d = collapsed_dynamic.set_index("run_id")
    col = d.loc["sac-dynamic-all-s0"]
    assert col["conv_status"] == "collapsed" and math.isnan(col["conv_episode"])
    assert col["collapse_episode"] == 45 and col["collapse_level"] == pytest.approx(-300, abs=1)
    assert math.isnan(col["std_after"]) and col["conv_start"] == 200
    up = d.loc["sac-random-all-s0"]
    assert up["conv_status"] == "converged" and up["conv_episode"] == 65
    assert math.isnan(up["collapse_episode"]) and up["std_after"] == pytest.approx(1.0)
    # dynamic, rate e/100: the 40 successes (+200) are guide-led, none is policy-led
    assert (col["success_guide_pct"], col["success_policy_pct"], col["guide_share_pct"]) == (
        80, 0, 50)
    assert col["success_pct"] == 40


def test_tables_show_collapsed_at_episode_with_its_level(collapsed_dynamic):
    agg = tables.aggregate(collapsed_dynamic)
    t4 = tables.table4(agg)
    row = t4.data.set_index(["algo", "strategy"]).loc[("sac", "dynamic")]
    assert (row["n_converged"], row["n_collapsed"], row["collapse_episode"]) == (0, 2, 50)
    assert math.isnan(row["conv_episode"])
    disp = t4.display[t4.display["Algorithm"] == "SAC"]
    conv = disp["Conv. episode (ours, conv./seeds)"].tolist()
    assert conv == ["65 [65, 65] (2/2)", "collapsed at ~50 to -300.0 (2/2)"]
    # guide-led success: seed 0 40 of 50, seed 1 (jump at 50) 50 of 50
    assert disp["Success % guide-led (1-rate >= 0.5)"].tolist() == ["n/a", "90.0 [80.0, 100.0]"]
    sources = pd.DataFrame({"run_id": collapsed_dynamic["run_id"], "source": "artifact"})
    runs = tables.runs_table(GridData("designed", sources), collapsed_dynamic).display
    assert "45 (collapsed to -300.0)" in runs["Conv. episode"].tolist()


def test_claims_from_a_collapse_do_not_hold_and_take_no_ratio(collapsed_dynamic):
    c = paper_claims.claims_table(collapsed_dynamic).data.set_index(["claim", "scope"])
    conv = c.loc[("convergence_speedup", "sac")]
    assert conv["verdict"] == paper_claims.COLLAPSED == "does not hold: collapsed"
    assert math.isnan(conv["ours"])  # no speed-up ratio from a collapse
    assert conv["note"] == ("dynamic collapsed in 2/2 seeds (at ~50, to -300.0): a collapse "
                            "is no convergence")
    overall = c.loc[("convergence_speedup", "overall")]
    assert overall["verdict"] == "does not hold" and "(1 collapsed," in overall["note"]
    for other in ("target_obstacle", "energy_time"):  # R_all collapsed on both rows
        std = c.loc[("std_reduction", f"sac vs {other}")]
        assert std["verdict"] == "does not hold: collapsed" and math.isnan(std["ours"])
    assert "R_energy+R_time collapsed in 1/1" in c.loc[("std_reduction",
                                                        "sac vs energy_time"), "note"]
    gain = c.loc[("success_gain", "sac")]
    assert gain["dynamic_success_guide_pct"] == 90 and gain["dynamic_success_policy_pct"] == 0
    assert "dynamic 90.0 / 0.0 % (guide-led 50 % of episodes)" in gain["note"]
    assert "random n/a / 0.0 % (guide-led 0 % of episodes)" in gain["note"]


def test_rising_curves_still_get_the_papers_speed_up():
    per_run = tables.run_metrics(grid({
        ("td3", "dynamic", "all"): [step(-400, 100, jump=20)] * 2,  # converges at 25
        ("td3", "random", "all"): [step(-400, -100, jump=70)] * 2}))  # at 75
    row = paper_claims.claims_table(per_run).data.set_index(["claim", "scope"]).loc[
        ("convergence_speedup", "td3")]
    assert row["ours"] == pytest.approx(3.0) and row["verdict"] == "holds"


def test_the_figure_marks_a_collapse_with_its_own_marker():
    rets = [step(200, -300)]
    fig = curves_figure("t", {"sac": [
        Curve("dynamic", rets, collapse_episode=45.0, collapse_level=-300.0, n_collapsed=1),
        Curve("random", [step(-400, -100)], conv_episode=45.0, n_converged=1)]})
    ax = fig.axes[0]
    markers = {ln.get_marker() for ln in ax.get_lines()}
    assert {"X", "o"} <= markers
    labels = ax.get_legend_handles_labels()[1]
    assert labels == ["dynamic (n=1; collapsed at ~45 to -300, 1/1)",
                      "random (n=1; conv. ~45, 1/1)"]
