"""Aggregates for few seeds (IQM, probability of improvement) and the axis tables:
pure functions against hand-computed values, tables on hand-made per-run frames, and a
real tiny grid with an extra axis through ``harness grid`` and ``build_report``."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from pypdf import PdfReader

from reports import aggregates as A
from reports.build import build_report


def test_iqm_pinned() -> None:
    assert A.iqm([1, 2, 3, 4, 100]) == 3.0  # n = 5: mean of the middle three
    assert A.iqm([4, 1, 3, 2]) == 2.5  # n = 4: middle two, order does not matter
    assert A.iqm(np.arange(1, 9)) == 4.5  # n = 8: mean of 3, 4, 5, 6
    assert A.iqm([2, 7, 9]) == 6.0  # n < 4: nothing cut, the plain mean
    assert A.iqm([5.0]) == 5.0
    assert A.iqm([np.nan, 2, 4]) == 3.0  # NaN left out
    assert math.isnan(A.iqm([])) and math.isnan(A.iqm([np.nan]))


def test_prob_improvement_pinned() -> None:
    assert A.prob_improvement([1, 2, 3], [2, 2]) == 0.5  # 0 + 0 + ½ + ½ + 1 + 1 over 6
    assert A.prob_improvement([3, 4], [1, 3, 5]) == pytest.approx(3.5 / 6)
    assert A.prob_improvement([10, 20, 30, 40, 100], [0, 0, 0, 0, 25]) == 0.92  # 23/25
    assert A.prob_improvement([1, 1], [1]) == 0.5  # all ties
    assert A.prob_improvement([2], [1]) == 1.0 and A.prob_improvement([1], [2]) == 0.0
    assert math.isnan(A.prob_improvement([], [1])) and math.isnan(A.prob_improvement([1], []))
    # averaged over pairs (one per algorithm): (7/12 + 0) / 2
    assert A.poi_ci([([3, 4], [1, 3, 5]), ([1], [2])])[0] == pytest.approx(7 / 24)
    assert all(math.isnan(v) for v in A.poi_ci([]))


def test_bootstrap_is_deterministic_and_contains_the_estimate() -> None:
    rng = np.random.default_rng(3)
    for x in (rng.normal(size=5), [1, 2, 3, 4, 100], rng.integers(0, 5, size=7)):
        est, lo, hi = A.iqm_ci(x)
        assert (est, lo, hi) == A.iqm_ci(x)
        assert lo <= est <= hi and est == A.iqm(x)
    x, y = [10, 20, 30, 40, 100], [0, 0, 0, 0, 25]
    est, lo, hi = A.poi_ci([(x, y)])
    assert (est, lo, hi) == A.poi_ci([(x, y)]) and lo <= est <= hi <= 1.0
    # two runs: the resampled IQM (= mean) spans exactly their range
    assert A.iqm_ci([50, 60]) == (55.0, 50.0, 60.0)
    assert A.poi_ci([([2], [1])]) == (1.0, 1.0, 1.0)


def per_run(rows: list[dict]) -> pd.DataFrame:
    """A per-run frame as ``tables.run_metrics`` makes it (only the columns used)."""
    base = {"std_after": 1.0, "std_all": 2.0, "conv_episode": np.nan,
            "conv_status": "flat", "reached_pct": 0.0, "mean_return": 0.0,
            "eval_reached_last_pct": 0.0, "eval_return_last": -50.0}
    df = pd.DataFrame([{**base, **r} for r in rows])
    df["run_id"] = [f"r{i}" for i in range(len(df))]
    return df


def td3_table4() -> pd.DataFrame:
    dyn = [{"algo": "td3", "strategy": "dynamic", "reward": "all", "success_pct": s,
            "mean_return": float(s), "conv_episode": c,
            "conv_status": "converged" if c == c else "flat"}
           for s, c in zip([10, 20, 30, 40, 100], [50, 60, 70, 80, np.nan], strict=True)]
    rnd = [{"algo": "td3", "strategy": "random", "reward": "all", "success_pct": s,
            "mean_return": -1.0} for s in (0, 0, 0, 0, 25)]
    return per_run(dyn + rnd)


def test_few_seeds_table() -> None:
    t = A.few_seeds_table(td3_table4())
    assert len(t.data) == 12  # every configuration of Tables 4 and 5, n/a where missing
    d = t.data.set_index(["algo", "strategy", "reward"])
    dyn = d.loc[("td3", "dynamic", "all")]
    assert dyn["n_runs"] == 5 and dyn["n_converged"] == 4
    assert dyn["success_pct"] == 40.0 and dyn["success_pct_iqm"] == 30.0
    assert dyn["conv_episode"] == 65.0 and dyn["conv_episode_iqm"] == 65.0  # 4 converged
    assert d.loc[("td3", "random", "all"), "success_pct_iqm"] == 0.0
    assert d.loc[("ddpg", "random", "all"), "n_runs"] == 0
    assert math.isnan(d.loc[("ddpg", "random", "all"), "success_pct_iqm"])
    row = t.display.iloc[list(d.index).index(("td3", "dynamic", "all"))]
    assert row["Success % IQM"].startswith("30.0 [") and row["Conv. episode mean"].endswith(
        "(4/5)")
    assert A.few_seeds_table(td3_table4()).data.equals(t.data)  # byte for byte again


def test_improvement_table() -> None:
    t = A.improvement_table(td3_table4())
    d = t.data.set_index("scope")
    assert d.loc["td3", "success_pct_poi"] == 0.92
    assert d.loc["td3", "mean_return_poi"] == 1.0
    assert d.loc["td3", "reached_pct_poi"] == 0.5  # all 0: ties
    lo, hi = d.loc["td3", "success_pct_poi_lo"], d.loc["td3", "success_pct_poi_hi"]
    assert lo <= 0.92 <= hi
    assert math.isnan(d.loc["sac", "success_pct_poi"])
    assert d.loc["overall", "success_pct_poi"] == 0.92  # only TD3 has both strategies
    assert d.loc["overall", "n_dynamic"] == 5 and d.loc["overall", "n_random"] == 5
    assert t.display.set_index("Algorithm").loc["TD3", "Runs (dynamic/random)"] == "5/5"


def tagged_runs() -> pd.DataFrame:
    """Study ``readings``: r_time_far (td3, sac) × sac_alpha (sac only), 2 seeds each;
    study ``other``: one value of each axis."""
    rows = []
    for algo in ("td3", "sac"):
        alphas = ("fixed", "tuned") if algo == "sac" else ("",)
        for far in ("prose", "equation"):
            for alpha in alphas:
                for seed in (0, 1):
                    ok = 10.0 * seed + (50 if far == "prose" else 0)
                    rows.append({"algo": algo, "strategy": "dynamic", "reward": "all",
                                 "success_pct": ok, "studies": "table4,readings",
                                 "axis.r_time_far": far, "axis.sac_alpha": alpha})
    rows.append({"algo": "td3", "strategy": "random", "reward": "all", "success_pct": 0.0,
                 "studies": "other", "axis.r_time_far": "equation", "axis.sac_alpha": ""})
    return per_run(rows)


def test_axis_detection_and_table() -> None:
    tagged = tagged_runs()
    assert A.study_axes(tagged) == [
        ("readings", "axis.r_time_far"), ("readings", "axis.sac_alpha"),
        ("table4", "axis.r_time_far"), ("table4", "axis.sac_alpha")]
    t = A.axis_table(tagged, "readings", "axis.r_time_far")
    assert t.name == "axis_readings_r_time_far"
    assert list(t.data.columns[:4]) == ["study", "algo", "sac_alpha", "r_time_far"]
    got = [(r.algo, r.sac_alpha, r.r_time_far, r.n_runs, r.success_pct)
           for r in t.data.itertuples()]
    assert got == [("td3", "", "equation", 2, 5.0), ("td3", "", "prose", 2, 55.0),
                   ("sac", "fixed", "equation", 2, 5.0), ("sac", "fixed", "prose", 2, 55.0),
                   ("sac", "tuned", "equation", 2, 5.0), ("sac", "tuned", "prose", 2, 55.0)]
    assert (t.data["success_pct_lo"] <= t.data["success_pct"]).all()
    assert (t.data["success_pct"] <= t.data["success_pct_hi"]).all()
    assert t.data.loc[1, "success_pct_lo"] == 50.0 and t.data.loc[1, "success_pct_hi"] == 60.0
    assert list(t.display.columns[:4]) == ["Algorithm", "sac_alpha", "r_time_far", "Runs"]
    assert t.display.loc[0, "sac_alpha"] == "-"  # the axis does not apply to TD3
    assert {"Std after conv.", "Std whole run", "Conv. episode", "Greedy reached %",
            "Greedy return"} <= set(t.display.columns)


@pytest.mark.slow  # builds a report from trained runs
def test_tiny_grid_with_an_extra_axis(store: str, tmp_path: Path) -> None:
    from harness_cli.main import main as cli_main

    grid = tmp_path / "g.yaml"
    grid.write_text(yaml.safe_dump({
        "name": "axisgrid", "profile": "smoke",
        "axes": {"algo": ["td3"], "strategy": ["dynamic"], "reward": ["all"], "seed": [0],
                 "r_time_far": ["equation", "prose"]},
        "studies": {"readings": {"r_time_far": ["equation", "prose"]}},
        "overrides": {"episodes": 2}}))
    assert cli_main(["grid", str(grid), "--workers", "1", "--no-progress"]) == 0
    out = tmp_path / "report"
    pdf = build_report("axisgrid", store, out)
    assert len(pd.read_csv(out / "runs.csv")) == 2  # neither value supersedes the other
    ax = pd.read_csv(out / "axis_readings_r_time_far.csv")
    assert list(ax["r_time_far"]) == ["equation", "prose"]
    assert list(ax["algo"]) == ["td3", "td3"] and list(ax["n_runs"]) == [1, 1]
    assert {"success_pct", "reached_pct", "mean_return", "std_after", "std_all",
            "conv_episode", "mean_return_lo", "mean_return_hi", "eval_return_last",
            "eval_reached_last_pct"} <= set(ax.columns)
    for name in ("aggregates", "improvement", "axis_readings_r_time_far"):
        assert all((out / f"{name}.{ext}").stat().st_size for ext in ("md", "tex", "csv"))
    agg = pd.read_csv(out / "aggregates.csv").set_index(["algo", "strategy", "reward"])
    assert agg.loc[("td3", "dynamic", "all"), "n_runs"] == 2
    md = (out / "report.md").read_text()
    assert "Aggregates for few seeds" in md and "Effect of r_time_far" in md
    text = [p.extract_text() for p in PdfReader(pdf).pages]
    assert any("Aggregates for few seeds" in t and "IQM" in t for t in text)
    assert any("Effect of r_time_far" in t and "prose" in t for t in text)
