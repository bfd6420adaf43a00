"""The paper's tables read the paper's studies only, and the claims are re-checked under
each reading: hand-made frames against hand-computed values, and a real tiny grid with a
readings study through ``harness grid`` and ``build_report``."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from pypdf import PdfReader

from reports import readings
from reports.fetch import GridData
from reports.health_page import HEALTHY, UNHEALTHY, RunHealth


def frames() -> tuple[pd.DataFrame, pd.DataFrame]:
    """TD3, one seed per strategy and reading. Table 4 (equation): success 10 vs 0;
    study ``far``: equation (the same two runs) and prose (success 70 vs 20)."""
    rows = [("e-dyn", "dynamic", "equation", 10.0, "table4,far"),
            ("e-rnd", "random", "equation", 0.0, "table4,far"),
            ("p-dyn", "dynamic", "prose", 70.0, "far"),
            ("p-rnd", "random", "prose", 20.0, "far")]
    runs = pd.DataFrame([{"run_id": rid, "algo": "td3", "strategy": s, "reward": "all",
                          "seed": 0, "studies": st, "axis.r_time_far": far, "note": ""}
                         for rid, s, far, _, st in rows])
    per_run = pd.DataFrame([{"run_id": rid, "algo": "td3", "strategy": s, "reward": "all",
                             "seed": 0, "success_pct": ok, "mean_return": ok - 100.0,
                             "std_after": np.nan, "conv_episode": np.nan,
                             "conv_status": "flat", "collapse_episode": np.nan,
                             "collapse_level": np.nan, "success_guide_pct": np.nan,
                             "success_policy_pct": ok, "guide_share_pct": 0.0,
                             "eval_success_last_pct": np.nan,
                             "episodes": 10} for rid, s, _, ok, _ in rows])
    return per_run, runs


def test_the_paper_tables_read_only_the_runs_of_studies_table4_and_table5() -> None:
    _, runs = frames()
    assert readings.paper_ids(runs) == {"e-dyn", "e-rnd"}
    # a grid without those studies: every run is the paper's
    untagged = runs.assign(studies="full")
    assert readings.paper_ids(untagged) is None


def test_the_claims_are_rechecked_under_each_reading_of_a_study() -> None:
    per_run, runs = frames()
    health = {rid: RunHealth(UNHEALTHY if rid == "p-dyn" else HEALTHY, (), "tag")
              for rid in runs["run_id"]}
    table = readings.claims_by_reading(GridData("g", runs), per_run, health, False)
    assert table is not None and table.name == "claims_by_reading"
    d = table.data
    assert set(d["study"]) == {"far"}  # table4 is the paper's, not a readings study
    assert list(dict.fromkeys(d["reading"])) == ["r_time_far = equation",
                                                 "r_time_far = prose"]
    gain = d[(d["claim"] == "success_gain") & (d["scope"] == "td3")].set_index("reading")
    assert gain.loc["r_time_far = equation", "ours"] == 10.0
    assert gain.loc["r_time_far = prose", "ours"] == 50.0
    assert gain.loc["r_time_far = prose", "n_runs"] == 2
    assert gain.loc["r_time_far = prose", "n_unhealthy"] == 1
    assert gain.loc["r_time_far = equation", "n_unhealthy"] == 0
    # only TD3 ran, and no Table 5 subset: DDPG/SAC rows and the std claim are left out
    assert set(d["scope"]) == {"td3", "overall"}
    assert "std_reduction" not in set(d["claim"])
    overall = d[(d["claim"] == "success_gain") & (d["scope"] == "overall")]
    assert list(overall["note"].str.endswith("(0 collapsed, 0 not measurable)")) == [True, True]
    assert list(table.display.columns[:3]) == ["Study", "Reading", "Claim"]


def test_no_readings_study_gives_no_table() -> None:
    per_run, runs = frames()
    paper_only = runs.assign(studies="table4", **{"axis.r_time_far": "equation"})
    assert readings.claims_by_reading(GridData("g", paper_only), per_run, {}, False) is None


@pytest.mark.slow  # builds a report from trained runs
def test_a_grid_with_a_readings_study_keeps_table4_to_the_default_reading(
        store: str, tmp_path: Path) -> None:
    from harness_cli.main import main as cli_main
    from reports.build import build_report

    grid = tmp_path / "g.yaml"
    grid.write_text(yaml.safe_dump({
        "name": "readgrid", "profile": "smoke",
        "axes": {"algo": ["td3"], "strategy": ["random", "dynamic"], "reward": ["all"],
                 "seed": [0], "r_time_far": ["equation", "prose"]},
        "studies": {"table4": {"r_time_far": ["equation"]},
                    "far": {"r_time_far": ["equation", "prose"]}},
        "overrides": {"episodes": 2}}))
    assert cli_main(["grid", str(grid), "--workers", "1", "--no-progress"]) == 0
    out = tmp_path / "report"
    pdf = build_report("readgrid", store, out)
    agg = pd.read_csv(out / "aggregates.csv").set_index(["algo", "strategy", "reward"])
    assert agg.loc[("td3", "dynamic", "all"), "n_runs"] == 1  # not pooled with prose
    runs = pd.read_csv(out / "runs.csv")
    assert len(runs) == 4
    t4 = pd.read_csv(out / "table4.csv")
    eq = runs[runs["run_name"].str.contains("equation")]
    dyn = eq[eq["strategy"] == "dynamic"].iloc[0]
    row = t4[(t4["algo"] == "td3") & (t4["strategy"] == "dynamic")].iloc[0]
    assert row["success_pct"] == dyn["success_pct"]
    by = pd.read_csv(out / "claims_by_reading.csv")
    assert sorted(set(by["reading"])) == ["r_time_far = equation", "r_time_far = prose"]
    assert set(by["scope"]) == {"td3", "overall"}
    assert "Headline claims under each reading" in (out / "report.md").read_text()
    pages = [p.extract_text() for p in PdfReader(pdf).pages]
    claims_at = next(i for i, t in enumerate(pages) if "Claims and their verdicts" in t)
    assert any("Headline claims under each reading" in t and "prose" in t
               for t in pages[claims_at:claims_at + 3])  # beside the claims


def test_a_readings_study_that_no_claim_compares_gives_no_table() -> None:
    per_run, runs = frames()
    dynamic = runs["strategy"] == "dynamic"  # no random run: no claim is measurable
    table = readings.claims_by_reading(GridData("g", runs[dynamic]),
                                       per_run[dynamic.to_numpy()], {}, False)
    assert table is None
