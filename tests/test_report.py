"""The report end to end, on a real sqlite MLflow store with synthetic runs written per
``docs/mlflow_schema.md`` (by ``benchmarks/report_speed.write_run``). Curves are tiny
and designed so that every number asserted below is worked out by hand."""

from __future__ import annotations

import importlib.util
import shutil
from pathlib import Path

import mlflow
import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from pypdf import PdfReader

from harness_cli.main import main as harness
from reports.build import build_report
from reports.fetch import fetch_grid

pytestmark = pytest.mark.slow  # trains runs and builds PDFs

_spec = importlib.util.spec_from_file_location(
    "report_speed", Path(__file__).resolve().parents[1] / "benchmarks" / "report_speed.py")
report_speed = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(report_speed)
write_run = report_speed.write_run


def plateau(jump: int, lo: float, hi: float, n: int = 100) -> np.ndarray:
    """0 for ``jump`` episodes, then lo, hi, lo, hi, ... (see test_report_metrics)."""
    r = np.zeros(n)
    r[jump:] = np.where(np.arange(n - jump) % 2 == 0, lo, hi)
    return r


@pytest.fixture(scope="module")
def store(tmp_path_factory) -> tuple[Path, str, MlflowClient]:
    """One sqlite MLflow store for the module (creating one costs a schema migration)."""
    root = tmp_path_factory.mktemp("mlflow")
    uri = f"sqlite:///{root}/mlflow.db"
    mlflow.set_tracking_uri(uri)
    return root, uri, MlflowClient(tracking_uri=uri)


def new_experiment(store, name: str) -> tuple[str, MlflowClient, str, Path]:
    root, uri, client = store
    exp = client.create_experiment(name, artifact_location=str(root / name / "artifacts"))
    return uri, client, exp, root / name


@pytest.fixture(scope="module")
def grid(store):
    """SAC only: dynamic/all (2 seeds), random/all (2), dynamic/target_obstacle (1),
    plus a FAILED, a RUNNING and a superseded run. Reports built twice."""
    uri, client, exp, root = new_experiment(store, "tiny")
    w = root / "work"
    kw = {"algo": "sac", "grid": "tiny"}
    for seed, jump in ((0, 40), (1, 50)):
        r = plateau(jump, 9.0, 11.0)
        ev = pd.DataFrame({"episode": [50, 100], "reached_rate": [0.2, 0.8],
                           "success_rate": [0.5, 1.0], "return": [3.0, 10.0]})
        write_run(client, exp, w, strategy="dynamic", reward="all", seed=seed, returns=r,
                  reached=(r == 11.0), evals=ev, **kw)
    write_run(client, exp, w, strategy="random", reward="all", seed=0,  # superseded
              returns=np.full(100, 50.0), **kw)
    for seed in (0, 1):
        write_run(client, exp, w, strategy="random", reward="all", seed=seed,
                  returns=np.full(100, -5.0), **kw)
    write_run(client, exp, w, strategy="dynamic", reward="target_obstacle", seed=0,
              returns=plateau(40, 7.0, 13.0), **kw)
    write_run(client, exp, w, strategy="dynamic", reward="energy_time", seed=0,
              returns=np.ones(10), status="FAILED", failure_reason="nan_loss", **kw)
    write_run(client, exp, w, strategy="dynamic", reward="energy_time", seed=1,
              status="RUNNING", heartbeat=86400.0, **kw)
    out1, out2 = root / "out1", root / "out2"
    pdf1 = build_report("tiny", uri, out1, commit="c0ffee", profile="smoke")
    shutil.rmtree(root / "artifacts")  # the second report must come from the cache alone
    pdf2 = build_report("tiny", uri, out2, cache_dir=out1 / ".cache", commit="c0ffee",
                        profile="smoke")
    return {"uri": uri, "out1": out1, "out2": out2, "pdf1": pdf1, "pdf2": pdf2}


def csv(grid, name: str) -> pd.DataFrame:
    return pd.read_csv(grid["out1"] / f"{name}.csv")


def test_designed_curves_give_the_expected_numbers(grid):
    t4 = csv(grid, "table4").set_index(["algo", "strategy"])
    dyn = t4.loc[("sac", "dynamic")]
    # seeds: success 60 % and 50 %; two-seed bootstrap interval is their range
    assert (dyn["success_pct"], dyn["success_pct_lo"], dyn["success_pct_hi"]) == (55, 50, 60)
    assert dyn["success_rate_paper"] == 93.22
    # reached on the 11-episodes: 30 % and 25 %
    assert (dyn["reached_pct"], dyn["reached_pct_lo"], dyn["reached_pct_hi"]) == (
        27.5, 25, 30)
    assert (dyn["mean_return"], dyn["mean_return_lo"], dyn["mean_return_hi"]) == (5.5, 5, 6)
    # convergence episodes 45 and 55
    assert (dyn["conv_episode"], dyn["conv_episode_lo"], dyn["conv_episode_hi"]) == (
        50, 45, 55)
    assert dyn["n_seeds"] == 2 and dyn["n_converged"] == 2 and dyn["n_collapsed"] == 0
    # rate = e / 100: episodes 1-50 are guide-led (1 - rate >= 0.5), 51-100 policy-led;
    # seed 0 succeeds from episode 41 (10 of 50 guide-led), seed 1 from 51 (0 of 50)
    assert (dyn["success_guide_pct"], dyn["success_guide_pct_lo"],
            dyn["success_guide_pct_hi"]) == (10, 0, 20)
    assert dyn["success_policy_pct"] == 100 and dyn["eval_success_last_pct"] == 100
    rnd = t4.loc[("sac", "random")]
    assert rnd["n_seeds"] == 2 and rnd["mean_return"] == -5  # the +50 run is superseded
    assert rnd["n_converged"] == 0 and np.isnan(rnd["conv_episode"])
    assert t4.loc[("ddpg", "dynamic"), "n_seeds"] == 0
    assert np.isnan(t4.loc[("ddpg", "dynamic"), "success_pct"])

    t5 = csv(grid, "table5").set_index(["algo", "reward"])
    assert t5.loc[("sac", "all"), "std_after"] == pytest.approx(1.0)
    assert t5.loc[("sac", "all"), "std_all"] == pytest.approx(
        (np.sqrt(24.6) + np.sqrt(25.5)) / 2, abs=1e-5)
    assert t5.loc[("sac", "target_obstacle"), "std_after"] == pytest.approx(3.0)
    assert t5.loc[("sac", "energy_time"), "n_seeds"] == 0
    md = (grid["out1"] / "table4.md").read_text()
    assert "55.0 [50.0, 60.0]" in md and "n/a" in md

    ev = csv(grid, "greedy_eval").set_index(["algo", "strategy", "reward"])
    row = ev.loc[("sac", "dynamic", "all")]
    assert row["eval_reached_last_pct"] == 80 and row["eval_reached_mean_pct"] == 50
    assert row["eval_return_last"] == 10 and row["n_evals"] == 4


def test_claims(grid):
    c = csv(grid, "claims").set_index(["claim", "scope"])
    conv = c.loc[("convergence_speedup", "sac")]
    assert conv["verdict"] == "not measurable"
    assert "random converged in 0/2 seeds" in conv["note"] and ">= 2.00x" in conv["note"]
    gain = c.loc[("success_gain", "sac")]  # 55 - 0 points < 72.72
    assert (gain["ours"], gain["ours_lo"], gain["ours_hi"]) == (55, 50, 60)
    assert gain["verdict"] == "does not hold"
    assert (gain["dynamic_success_guide_pct"], gain["dynamic_success_policy_pct"],
            gain["dynamic_guide_share_pct"], gain["random_success_policy_pct"]) == (
        10, 100, 50, 0)
    assert gain["note"].startswith("success guide-led / policy-led (1 - rate >= / < 0.5): "
                                   "dynamic 10.0 / 100.0 % (guide-led 50 % of episodes), "
                                   "greedy 100.0 %; random 0.0 / 0.0 %")
    rew = c.loc[("reward_gain", "sac")]  # (5.5 - (-5)) / 5
    assert rew["ours"] == pytest.approx(2.1) and rew["verdict"] == "holds"
    assert (rew["ours_lo"], rew["ours_hi"]) == pytest.approx((2.0, 2.2))
    assert rew["paper_value"] == pytest.approx(2.7015, abs=1e-4)
    std = c.loc[("std_reduction", "sac vs target_obstacle")]  # (3 - 1) / 3
    assert std["ours"] == pytest.approx(200 / 3) and std["verdict"] == "holds"
    assert c.loc[("std_reduction", "sac vs energy_time"), "verdict"] == "not measurable"
    assert c.loc[("success_gain", "ddpg"), "note"] == "configuration missing"
    assert c.loc[("success_gain", "overall"), "verdict"] == "does not hold"
    assert c.loc[("reward_gain", "overall"), "verdict"] == "holds"
    assert c.loc[("convergence_speedup", "overall"), "verdict"] == "not measurable"


def test_excluded_runs_are_listed(grid):
    ex = csv(grid, "excluded_runs").fillna("")
    got = {(r.run_name, r.status, r.failure_reason) for r in ex.itertuples()}
    assert got == {("sac-dynamic-energy_time-s0", "FAILED", "nan_loss"),
                   ("sac-dynamic-energy_time-s1", "RUNNING", ""),
                   ("sac-random-all-s0", "FINISHED", "")}
    assert "superseded" in " ".join(ex["note"])
    assert "last heartbeat 1970-01-02 00:00:00 UTC" in " ".join(ex["note"])
    assert len(csv(grid, "runs")) == 5


def test_two_reports_are_byte_identical(grid):
    names = sorted(p.name for p in grid["out1"].iterdir() if p.is_file())
    assert names == sorted(p.name for p in grid["out2"].iterdir() if p.is_file())
    assert {"table4.md", "table4.tex", "table4.csv", "table5.csv", "claims.csv",
            "fig9.png", "fig10.pdf", "report.md", "report.pdf"} <= set(names)
    for name in names:
        a = (grid["out1"] / name).read_bytes()
        assert a == (grid["out2"] / name).read_bytes(), name


def text_reach(page) -> float:
    """How far down its text area (0 to 1, margins 0.7 in) a page's lowest text lies."""
    ys: list[float] = []
    page.extract_text(visitor_text=lambda text, cm, tm, *_: ys.append(
        tm[5] * cm[3] + cm[5]) if text.strip() else None)
    height = float(page.mediabox.height)
    return (height - 50.4 - min(ys)) / (height - 100.8) if ys else 0.0


def test_pdf_pages(grid):
    reader = PdfReader(grid["pdf1"])
    text = [p.extract_text() for p in reader.pages]
    # the story and verdicts (page 1); provenance and Table 4; Table 5 and Figure 9;
    # Figure 10 and the claims; their rest, the mechanism's onsets and who reaches the
    # target; the greedy evaluation and the aggregates; the health figure; appendices A-C
    assert len(reader.pages) == 8
    assert all(p.mediabox.width > p.mediabox.height for p in reader.pages)  # one orientation
    assert all(text_reach(p) >= 0.3 for p in reader.pages[:-1])  # no near-empty page
    first = " ".join(text[0].split())
    assert first.index("What the runs say") < first.index("Claims: overall verdicts")
    assert "Each run trained 100 episodes" in first and "the paper: 5000 × 300" in first
    assert "2 of the paper's 4 headline claims hold" in first  # claims.csv: 2 overall holds
    assert "SAC +55.0 points against the paper's +72.72 to +82.62" in first
    assert "SAC +210 % against the paper's +147 % to +270 %: holds" in first
    assert "does not hold success rate +72.72-82.62 points" in first  # verdicts
    assert "completeness Not checked: no grid was given" in first  # the story's line
    assert "completeness not checked (no grid given" in text[1]  # provenance, page 2
    assert "tiny" in text[1] and "c0ffee" in text[1] and "smoke" in text[1]
    assert "1 failed" in text[1] and "1 unfinished" in text[1]
    assert "Table 4: action-selection" in text[1] and "93.22" in text[1]
    assert "Table 5: reward subsets" in text[2] and "Figure 9: random vs dynamic" in text[2]
    assert "Figure 10: reward" in text[3] and "Headline claims: the paper beside" in text[3]
    # the success notes' terms said once, in the caption; the notes are short
    assert text[3].count("guide-led / policy-led") == 1
    assert "Mechanism: onsets" in text[4] and "Who reaches the target" in text[4]
    assert "Greedy evaluation" in text[5] and "Aggregates for few seeds" in text[5]
    assert "IQM" in text[5]  # said why there is no IQM column (at most 2 runs)
    assert "Figure H: Learner health" in text[6]
    assert "Remedies" not in "".join(text)  # no run has a remedy on
    assert "Appendix A: Runs aggregated" in text[7] and "nan_loss" in text[7]
    assert "Appendix B: Runs left out" in text[7] and "RUNNING" in text[7]
    assert "Appendix C: Learner health per run" in text[7]
    # every table and figure says what it rests on
    for name in ("table4", "table5", "claims", "greedy_eval", "aggregates", "mechanism",
                 "attribution"):
        md = (grid["out1"] / f"{name}.md").read_text()
        assert "100 episodes (steps per episode not recorded) a run (the paper: " \
               "5000 × 300)" in md.splitlines()[0], name
    assert "greedy evaluation" in (grid["out1"] / "greedy_eval.md").read_text().lower()
    assert "Figure 9:" in text[2] and "a run (the paper: 5000 × 300)" in " ".join(
        text[2].split())


def test_history_fallback_and_cache(store, tmp_path):
    uri, client, exp, _ = new_experiment(store, "hist")
    r = plateau(40, 9.0, 11.0)
    ev = pd.DataFrame({"episode": [50, 100], "reached_rate": [0.2, 0.8],
                       "success_rate": [0.5, 1.0], "return": [3.0, 10.0]})
    a = write_run(client, exp, tmp_path / "w", algo="td3", strategy="dynamic",
                  reward="all", seed=0, returns=r, evals=ev)
    h = write_run(client, exp, tmp_path / "w", algo="td3", strategy="dynamic",
                  reward="all", seed=1, returns=r, evals=ev, artifact=False, history=True)
    data = fetch_grid("hist", uri, tmp_path / "cache")
    assert dict(zip(data.runs["run_id"], data.runs["source"], strict=True)) == {
        a: "artifact", h: "history"}
    pd.testing.assert_series_equal(data.episodes[a]["return"], data.episodes[h]["return"])
    pd.testing.assert_frame_equal(data.evals[a], data.evals[h])
    assert len(list((tmp_path / "cache").glob("*.episodes.parquet"))) == 2


def test_no_finished_run_is_an_error(store, tmp_path, capsys, monkeypatch):
    uri, client, exp, _ = new_experiment(store, "empty")
    write_run(client, exp, tmp_path / "w", algo="sac", strategy="dynamic", reward="all",
              seed=0, status="RUNNING")
    with pytest.raises(ValueError, match="no FINISHED run"):
        build_report("empty", uri, tmp_path / "out")
    monkeypatch.setenv("MLFLOW_TRACKING_URI", uri)
    out = ["--out", str(tmp_path / "out")]
    assert harness(["report", "--experiment", "empty", *out]) == 2
    assert "'empty' has no FINISHED run" in capsys.readouterr().err
    assert harness(["report", "--experiment", "nope", *out]) == 2
    assert "no MLflow experiment" in capsys.readouterr().err
    grid_yaml = tmp_path / "g.yaml"
    grid_yaml.write_text("name: empty\nprofile: smoke\n")  # a grid: validated in full
    assert harness(["report", str(grid_yaml), *out]) == 2
    assert "axes: required key is missing" in capsys.readouterr().err
    grid_yaml.write_text("name: empty\nprofile: smoke\naxes: {algo: [sac], strategy: "
                         "[dynamic], reward: [all], seed: [0]}\n")
    assert harness(["report", str(grid_yaml), *out]) == 2
    assert "'empty' has no FINISHED run" in capsys.readouterr().err
    # one source, not two and not none; a window of at least one episode
    assert harness(["report", str(grid_yaml), "--experiment", "empty", *out]) == 2
    assert "give a grid FILE or --experiment NAME" in capsys.readouterr().err
    assert harness(["report", *out]) == 2
    assert "give a grid FILE or --experiment NAME" in capsys.readouterr().err
    assert harness(["report", "--experiment", "empty", "--window", "0", *out]) == 2
    assert "--window: must be at least 1 (got 0)" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()
