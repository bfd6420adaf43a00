"""Health rules (harness/health/monitor.py): each rule on synthetic rows; a healthy smoke run is
not flagged; a run made to diverge is flagged by the right rule at the episode its own
recorded rows say, and the report lists it (and leaves it out with --exclude-unhealthy)."""

from __future__ import annotations

import dataclasses
import math
import os
import re
import signal
from pathlib import Path

import pandas as pd
import pytest
import yaml
from mlflow.artifacts import download_artifacts
from mlflow.tracking import MlflowClient
from pypdf import PdfReader

from harness.config import make_config
from harness.health.monitor import (
    DIAGNOSTICS,
    RULES,
    HealthMonitor,
    Rule,
    Violation,
    check_rules,
    q_bounds,
    scan,
    step_reward_floor,
    worst_return,
)
from harness.training.runner import train, train_population
from harness_cli.main import main as cli_main
from reports.build import build_report

NAN = math.nan
SQRT6 = math.sqrt(6.0)


def row(episode: int, **values: float) -> dict[str, float]:
    """An episodes.parquet row: every diagnostic NaN unless given (before any update)."""
    base = {"episode": episode, "return": -10.0, "explore": 0.5, "rate": 0.1,
            "loss_actor": NAN, "loss_critic": NAN, "buffer_fill": 0.1,
            **dict.fromkeys(DIAGNOSTICS[:-1], NAN)}
    return base | values


def updated(episode: int, **values: float) -> dict[str, float]:
    """A row of an episode in which both groups stepped (every diagnostic finite)."""
    return row(episode, **({"loss_actor": 1.0, "loss_critic": 1.0, "q_batch": -5.0,
                            "q_policy": -5.0, "td_error": 1.0, "grad_actor": 0.1,
                            "grad_critic": 1.0, "saturation": 0.1, "entropy": 1.0} | values))


def only(violations: list[Violation]) -> Violation:
    assert len(violations) == 1, violations
    return violations[0]


# -- the bounds ---------------------------------------------------------------------


def test_step_reward_floor_is_each_terms_minimum_summed() -> None:
    energy, time = -math.tanh(SQRT6), math.exp(-SQRT6) - 1.0  # ‖a‖ = √6, a ∈ [−1, 1]^6
    assert step_reward_floor("target_obstacle") == pytest.approx(-1.0)  # R_target > 0
    assert step_reward_floor("energy_time") == pytest.approx(energy + time)
    assert step_reward_floor("all") == pytest.approx(-1.0 + energy + time)
    assert step_reward_floor("all") == pytest.approx(-2.898864, abs=1e-6)
    with pytest.raises(ValueError, match="unknown reward subset 'nope'"):
        step_reward_floor("nope")


def test_q_bounds_follow_gamma_reward_and_the_cap() -> None:
    low, high = q_bounds(make_config("td3", "smoke", gamma=0.9, reward="target_obstacle"))
    assert (low, high) == (pytest.approx(-10.0), 200.0)
    cfg = make_config("td3", "smoke", gamma=1.0, env_options={"max_return": 150.0})
    assert q_bounds(cfg) == (-math.inf, 150.0)


def test_rules_are_checked_against_their_schema() -> None:
    assert check_rules(RULES) == RULES
    bad = dataclasses.replace(RULES[0], check="sideways")
    with pytest.raises(ValueError, match="health rule 'alpha_above_bound': check 'sideways'"):
        check_rules([bad])
    with pytest.raises(ValueError, match="'saturation': episodes must be >= 1, got 0"):
        check_rules([dataclasses.replace(RULES[4], episodes=0)])
    with pytest.raises(ValueError, match="name used twice"):
        check_rules([RULES[0], RULES[0]])


# -- one test per rule, synthetic rows -----------------------------------------------


def test_alpha_above_bound() -> None:
    m = HealthMonitor(make_config("sac", "smoke", alpha_init=0.5))  # bound 10 × 0.5
    assert m.observe(updated(1, explore=0.5)) == []
    assert m.observe(updated(2, explore=4.9)) == []
    v = only(m.observe(updated(3, explore=5.1)))
    assert (v.rule, v.episode, v.value, v.threshold) == ("alpha_above_bound", 3, 5.1, 5.0)
    assert "explore = 5.1 > 5" in v.message
    assert m.observe(updated(4, explore=6.0)) == []  # each rule once
    assert m.tags() == {"health": "unhealthy", "health_rules": "alpha_above_bound"}
    assert m.stop_reason is None  # action "tag": the run goes on


def test_alpha_growth_is_relative_to_the_first_alpha() -> None:
    m = HealthMonitor(make_config("sac", "smoke", alpha_init=0.9))  # bound 9, not reached
    m.observe(updated(2, explore=0.04))  # the first α recorded (its episode is 2)
    assert m.observe(updated(3, explore=3.99)) == []
    v = only(m.observe(updated(4, explore=4.0)))  # ≥ 100 × 0.04
    assert (v.rule, v.episode, v.value) == ("alpha_growth", 4, 4.0)
    assert v.threshold == pytest.approx(4.0) and "first explore, 0.04" in v.message


def test_alpha_rules_are_for_sac_only() -> None:
    _, found = scan(make_config("ddpg", "smoke"), [updated(e, explore=50.0) for e in (1, 2)])
    assert found == []  # DDPG/TD3's explore is the noise σ


@pytest.mark.parametrize("algo, family", [
    ("torchrl-ddpg", "ddpg"), ("torchrl-td3", "td3"), ("torchrl-sac", "sac"),
    ("torchrl-redq", "sac"),
    ("torchrl-crossq", "sac")])
def test_every_algorithm_is_judged_by_its_familys_rules_and_q_cap(algo: str, family: str
                                                                   ) -> None:
    """TorchRL's DDPG/TD3/SAC are ours; REDQ and CrossQ are SAC with α
    always tuned: a soft Q, its cap raised by the entropy bonus of 10 × alpha_init."""
    cfg = make_config(algo, "smoke", strategy="random")
    assert cfg.family == family
    tuned = algo in ("torchrl-redq", "torchrl-crossq")
    ref = make_config(family, "smoke", strategy="random",
                      **({"sac_alpha": "tuned"} if tuned else {}))
    assert q_bounds(cfg) == q_bounds(ref)
    if family == "sac":
        low, high = q_bounds(cfg)
        alpha = (10 if tuned else 1) * cfg.alpha_init
        bonus = alpha * 6 * math.log(2.0) / (1 - cfg.gamma)
        assert (low, high) == (-math.inf, pytest.approx(200.0 + bonus))
    rows = [updated(1, q_batch=1e9), updated(2, explore=1e6, grad_critic=math.inf)]
    found = {v.rule for v in scan(cfg, rows)[1]}
    assert found == {v.rule for v in scan(ref, rows)[1]}
    assert {"q_above_cap", "non_finite"} <= found
    assert ("alpha_above_bound" in found) == (family == "sac")


def test_a_peer_is_judged_by_no_rule() -> None:
    """SB3's rows carry its losses and no Q diagnostics: non_finite would read the
    missing Q as a NaN where the update computed one and stop every peer run."""
    cfg = make_config("sb3-sac", "smoke", strategy="random")
    assert cfg.family == "sb3-sac"
    assert scan(cfg, [updated(1, q_batch=NAN, q_policy=1e9, explore=1e6)])[1] == []


def test_q_above_cap_takes_either_q() -> None:
    m = HealthMonitor(make_config("td3", "smoke"))
    assert m.observe(updated(1, q_batch=199.0, q_policy=10.0)) == []
    v = only(m.observe(updated(2, q_batch=150.0, q_policy=250.0)))
    assert (v.rule, v.episode, v.value, v.threshold) == ("q_above_cap", 2, 250.0, 200.0)
    assert v.message.startswith("q_policy = 250 > 200")


def test_q_below_floor() -> None:
    cfg = make_config("ddpg", "smoke", gamma=0.9, reward="target_obstacle")  # floor −10
    m = HealthMonitor(cfg)
    assert m.observe(updated(1, q_batch=-9.9, q_policy=-9.0)) == []
    v = only(m.observe(updated(2, q_batch=-11.0, q_policy=-12.5)))
    assert (v.rule, v.episode, v.value) == ("q_below_floor", 2, -12.5)
    assert v.threshold == pytest.approx(-10.0)


def test_saturation_needs_twenty_episodes_in_a_row() -> None:
    rows = ([updated(e, saturation=0.95) for e in range(1, 20)]   # 19 in a row
            + [updated(20, saturation=0.5)]                        # resets the streak
            + [updated(e, saturation=0.95) for e in range(21, 30)]
            + [updated(30, loss_actor=NAN, grad_actor=NAN, q_policy=NAN,
                       saturation=NAN)]                            # no actor step: skipped
            + [updated(e, saturation=1.0) for e in range(31, 45)])
    _, found = scan(make_config("td3", "smoke"), rows)
    v = only(found)  # 9 (21-29) + 11 (31-41) = 20 at episode 41
    assert (v.rule, v.episode, v.value, v.threshold) == ("saturation", 41, 1.0, 0.9)
    assert "20 episodes 21-41" in v.message


def evaluation(episode: int, ret: float, rest: float = -88.0) -> dict[str, float]:
    """An eval.parquet row: the greedy return and the at-rest baseline's."""
    return {"episode": episode, "reached_rate": 0.0, "success_rate": 0.0, "return": ret,
            "rest_return": rest}


def test_worse_than_rest_needs_three_evaluations_below_the_margin() -> None:
    rows = [updated(e) for e in range(1, 351)]
    # Threshold -88 - |-88| = -176: -150 is worse than rest but within the margin (an
    # untrained policy), -450 beyond it; evaluations after 250, 300, 350 break the rule.
    evals = [evaluation(50, -450.0), evaluation(100, -450.0), evaluation(150, -150.0),
             evaluation(200, NAN, NAN),  # no baseline (an older run): neither counts
             evaluation(250, -470.0), evaluation(300, -460.0), evaluation(350, -500.0)]
    monitor, found = scan(make_config("td3", "smoke"), rows, evals)
    v = only(found)
    assert (v.rule, v.episode, v.value, v.threshold) == ("worse_than_rest", 350, -500.0,
                                                         -176.0)
    assert "evaluations after episodes 250-350" in v.message
    assert monitor.tags() == {"health": "unhealthy", "health_rules": "worse_than_rest"}
    # A positive rest return (energy_time: resting earns +150): the threshold is 0.
    _, found = scan(make_config("td3", "smoke"), rows[:3],
                    [evaluation(e, -1.0, 150.0) for e in (1, 2, 3)])
    assert only(found).threshold == 0.0
    _, found = scan(make_config("td3", "smoke"), rows[:3],
                    [evaluation(e, 10.0, 150.0) for e in (1, 2, 3)])
    assert found == []


def test_an_improving_policy_below_rest_is_not_flagged_at_the_quick_budget() -> None:
    """Issue 26: a random-strategy quick run (30-step episodes, rest ≈ −4) climbing from
    −45 to −18 was flagged by the margin |rest| alone (threshold −8)."""
    config = make_config("td3", "quick", strategy="random")
    assert worst_return(config) == pytest.approx(30 * abs(step_reward_floor("all")))
    rows = [updated(e) for e in range(1, 201)]
    climbing = [-45.0, -40.0, -36.0, -30.0, -27.0, -24.0, -22.0, -20.0, -19.0, -18.0]
    _, found = scan(config, rows, [evaluation(20 * (i + 1), r, -4.0)
                                   for i, r in enumerate(climbing)])
    assert found == []
    # Within noise of rest (below −8 but inside a quarter of the worst return), flat.
    noisy = [-12.0, -15.0, -11.0, -16.0, -14.0, -13.0, -17.0, -12.0, -15.0, -16.0]
    _, found = scan(config, rows, [evaluation(20 * (i + 1), r, -4.0)
                                   for i, r in enumerate(noisy)])
    assert found == []


def test_a_policy_far_below_rest_and_falling_is_flagged_at_every_budget() -> None:
    quick = make_config("td3", "quick", strategy="random")
    rows = [updated(e) for e in range(1, 201)]
    falling = [-20.0, -30.0, -40.0, -45.0, -50.0, -55.0]
    _, found = scan(quick, rows, [evaluation(20 * (i + 1), r, -4.0)
                                  for i, r in enumerate(falling)])
    v = only(found)
    threshold = -4.0 - 0.25 * worst_return(quick)  # ≈ −25.7: the worst return's quarter
    assert (v.rule, v.episode, v.threshold) == ("worse_than_rest", 80, threshold)
    assert "evaluations after episodes 40-80, not improving" in v.message
    # The standard profile (300 steps, rest −88): threshold −88 − 217 ≈ −305.
    standard = make_config("td3", "standard")
    rows = [updated(e) for e in range(1, 501)]
    _, found = scan(standard, rows, [evaluation(e, r) for e, r in
                                     ((50, -600.0), (100, -500.0), (150, -400.0),  # climbs
                                      (200, -420.0), (250, -450.0))])
    v = only(found)
    assert (v.episode, v.value) == (250, -450.0)
    assert v.threshold == pytest.approx(-88.0 - 0.25 * worst_return(standard))
    assert "evaluations after episodes 150-250" in v.message


def test_the_rest_baseline_is_the_action_zero_and_leaves_evaluations_alone() -> None:
    import numpy as np

    from harness.training.evaluation import Evaluator, at_rest

    cfg = make_config("td3", "smoke", seed=3)
    def swing(obs, members):
        return np.full((len(obs), 6), 0.7, dtype=np.float32)

    first = Evaluator([cfg])
    before = first.evaluate(swing, [0])[0]  # computes the baseline after the greedy play
    fresh = Evaluator([cfg])
    rest = fresh._play(lambda o, m: at_rest(o, m, 6), [0], {0: fresh._env(0)})[0]["return"]
    assert before["rest_return"] == rest and math.isfinite(rest)
    again = first.evaluate(swing, [0])[0]
    assert again == before  # the baseline's own env: evaluations are unchanged
    first.close()
    fresh.close()


def test_non_finite_stops_and_nan_before_updates_is_absent() -> None:
    m = HealthMonitor(make_config("td3", "smoke"))
    assert m.observe(row(1)) == []  # before the first update: every diagnostic NaN
    assert m.observe(updated(2, grad_actor=NAN, q_policy=NAN, saturation=NAN,
                             loss_actor=NAN)) == []  # TD3: no actor step this episode
    assert m.observe(updated(3)) == []  # entropy NaN is fine outside SAC
    v = only(m.observe(updated(4, grad_critic=math.inf)))
    assert (v.rule, v.episode, v.value) == ("non_finite", 4, math.inf)
    assert math.isnan(v.threshold)
    assert m.stop_reason == "health rule non_finite: grad_critic = inf at episode 4"
    assert m.tags()["health_rules"] == "non_finite"


@pytest.mark.parametrize(("algo", "values", "column"), [
    ("td3", {"q_policy": NAN}, "q_policy"),      # the actor stepped, its Q is missing
    ("sac", {"entropy": NAN}, "entropy"),
    ("ddpg", {"explore": NAN}, "explore"),
    ("ddpg", {"loss_critic": -math.inf}, "loss_critic"),
])
def test_non_finite_where_the_update_computed_it(algo: str, values: dict, column: str
                                                 ) -> None:
    v = only(HealthMonitor(make_config(algo, "smoke")).observe(updated(7, **values)))
    assert (v.rule, v.episode) == ("non_finite", 7)
    assert v.message.startswith(f"{column} = ")


def test_report_md_names_rule_episode_values_and_meaning() -> None:
    m = HealthMonitor(make_config("sac", "smoke", alpha_init=0.5))
    assert m.tags() == {"health": "healthy"}
    assert "healthy" in m.report_md() and "## Rules checked" in m.report_md()
    m.observe(updated(1))
    m.observe(updated(2, explore=7.0, q_batch=1000.0))
    md = m.report_md()
    assert md.startswith("# Health of sac-dynamic-all-s0: unhealthy")
    assert "## alpha_above_bound (episode 2, action: tag)" in md
    assert "## q_above_cap (episode 2, action: tag)" in md
    assert "| q_batch | 1000 |" in md and "threshold 407.9" in md
    assert "what it means: the critic values a state-action above the return cap" in md
    assert m.tags()["health_rules"] == "alpha_above_bound,q_above_cap"


# -- real runs ------------------------------------------------------------------------


def episodes(uri: str, run_id: str, tmp: Path) -> pd.DataFrame:
    client = MlflowClient(tracking_uri=uri)
    path = download_artifacts(
        artifact_uri=f"{client.get_run(run_id).info.artifact_uri}/episodes.parquet",
        dst_path=str(tmp), tracking_uri=uri)
    return pd.read_parquet(path)


@pytest.mark.slow
@pytest.mark.slow
def test_a_resumed_run_is_tagged_by_todays_rules_at_its_next_episode(
        store: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """The run was trained up to its checkpoint under rules that did not flag it (here:
    none); resumed under rules its restored rows break, it is tagged unhealthy at its
    next episode, not only at its end."""
    import harness.health.monitor as monitor_module

    configs = [make_config("ddpg", "smoke", seed=s, episodes=5, checkpoint_every=2)
               for s in (0, 1)]
    monkeypatch.setattr(monitor_module, "RULES", ())

    def stop(member: int, episode: int, _row: dict) -> None:
        if member == 1 and episode == 3:
            os.kill(os.getpid(), signal.SIGTERM)

    first = train_population(configs, experiment="retag", on_episode=stop)
    assert [r.status for r in first] == ["KILLED"] * 2
    client = MlflowClient(store)
    assert all("health" not in client.get_run(r.run_id).data.tags for r in first)
    always = Rule("always", ("return",), "below", "const", 1e9, meaning="any return")
    monkeypatch.setattr(monitor_module, "RULES", (always,))
    seen = {}

    def look(member: int, episode: int, _row: dict) -> None:
        if episode == 4:  # the first episode after the checkpoint (episode 3)
            seen[member] = client.get_run(first[member].run_id).data.tags.get("health")

    second = train_population(configs, experiment="retag", on_episode=look)
    assert [r.status for r in second] == ["FINISHED"] * 2
    assert seen == {0: "unhealthy", 1: "unhealthy"}


def test_healthy_smoke_run_is_not_flagged(store: str, tmp_path: Path) -> None:
    cfg = make_config("td3", "smoke")
    result = train(cfg, experiment="health-ok")
    assert result.status == "FINISHED"
    eps = episodes(store, result.run_id, tmp_path)
    assert set(DIAGNOSTICS) <= set(eps.columns)
    assert eps["q_batch"].notna().any()  # the learner did update
    monitor, found = scan(cfg, eps.to_dict("records"))
    assert found == [] and monitor.tags() == {"health": "healthy"}
    assert monitor.stop_reason is None


@pytest.mark.slow
def test_diverging_run_is_flagged_and_the_report_lists_it(
        store: str, tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    ok_cfg = make_config("ddpg", "smoke", strategy="random")
    bad_cfg = make_config("ddpg", "smoke", lr=5.0, episodes=6)  # strategy dynamic
    ok, bad = (train(c, experiment="health-grid") for c in (ok_cfg, bad_cfg))
    rows = episodes(store, bad.run_id, tmp_path / "bad")
    # Expected from the recorded rows: the first episode whose Q leaves the bounds.
    low, high = q_bounds(bad_cfg)
    q_min = rows[["q_batch", "q_policy"]].min(axis=1)
    q_max = rows[["q_batch", "q_policy"]].max(axis=1)
    below = rows.loc[q_min < low, "episode"]
    above = rows.loc[q_max > high, "episode"]
    assert len(below) or len(above), "lr=5 did not take Q out of its bounds"
    monitor, found = scan(bad_cfg, rows.to_dict("records"))
    got = {v.rule: v for v in found}
    if len(below):
        v = got["q_below_floor"]
        assert v.episode == int(below.iloc[0])
        assert v.value == float(q_min[rows["episode"] == v.episode].iloc[0])
        assert v.threshold == pytest.approx(-2.898864 / 0.01, abs=1e-3)
    if len(above):
        assert got["q_above_cap"].episode == int(above.iloc[0])
    assert monitor.tags()["health"] == "unhealthy"
    first = min(found, key=lambda v: v.episode)

    # The report: the healthy run's verdict from its tag (the loop sets it), the other
    # recomputed from its rows once its tags are gone (as for a run recorded before them).
    client = MlflowClient(tracking_uri=store)
    assert client.get_run(ok.run_id).data.tags["health"] == "healthy"
    assert client.get_run(bad.run_id).data.tags["health"] == "unhealthy"
    for tag in ("health", "health_rules"):
        client.delete_tag(bad.run_id, tag)
    out = tmp_path / "report"
    build_report("health-grid", store, out)
    table = pd.read_csv(out / "health_runs.csv").set_index("run_id")
    assert table.loc[ok.run_id, "health"] == "healthy"
    assert table.loc[ok.run_id, "source"] == "tag"
    mine = table.loc[[bad.run_id]].set_index("rule")
    assert set(mine["health"]) == {"unhealthy"} and set(mine["source"]) == {"recomputed"}
    assert mine.loc[first.rule, "episode"] == first.episode
    assert mine.loc[first.rule, "value"] == pytest.approx(first.value)
    assert (out / "health.png").stat().st_size > 0 and (out / "health.pdf").exists()
    claims = pd.read_csv(out / "claims.csv").set_index(["claim", "scope"])
    assert claims.loc[("success_gain", "ddpg"), "n_runs"] == 2
    assert claims.loc[("success_gain", "ddpg"), "n_unhealthy"] == 1
    pages = [p.extract_text() for p in PdfReader(out / "report.pdf").pages]
    first_page = " ".join(pages[0].split())  # the PDF's line breaks as spaces
    assert re.search(r"1 of 2 runs are unhealthy by the learner rules \(.*\), included in "
                     r"every number above", first_page), first_page
    assert any("Learner health" in p and first.rule in p for p in pages)
    assert "2 (1 unhealthy)" in (out / "claims.md").read_text()

    # harness report FILE --exclude-unhealthy: tables and claims without it.
    grid = tmp_path / "g.yaml"
    grid.write_text(yaml.safe_dump({"name": "health-grid", "profile": "smoke",
                                    "axes": {"algo": ["ddpg"], "strategy": ["random"],
                                             "reward": ["all"], "seed": [0]}}))
    out2 = tmp_path / "report2"
    assert cli_main(["report", str(grid), "--out", str(out2), "--exclude-unhealthy"]) == 0
    assert f"report written: {out2 / 'report.pdf'}" in capsys.readouterr().out
    assert list(pd.read_csv(out2 / "runs.csv")["run_id"]) == [ok.run_id]
    left = pd.read_csv(out2 / "excluded_runs.csv").set_index("run_id")
    assert left.loc[bad.run_id, "note"].startswith(f"unhealthy ({first.rule}")
    claims = pd.read_csv(out2 / "claims.csv").set_index(["claim", "scope"])
    assert claims.loc[("success_gain", "ddpg"), "n_runs"] == 1
    assert claims.loc[("success_gain", "ddpg"), "n_unhealthy"] == 1
    assert "1 (1 unhealthy left out)" in (out2 / "claims.md").read_text()
    assert len(pd.read_csv(out2 / "health_runs.csv")["run_id"].unique()) == 2
    title = " ".join(PdfReader(out2 / "report.pdf").pages[0].extract_text().split())
    assert re.search(r"1 of 2 runs are unhealthy by the learner rules \(.*\), left out of "
                     r"the tables and claims \(--exclude-unhealthy\)", title), title


def test_the_report_rebuilds_a_tuned_sac_config_from_its_params() -> None:
    """MLflow holds an unset alpha_max as the text 'None': it once made the rebuilt
    config fall back to the defaults (α fixed), and the report recomputed SAC's Q cap as
    574 where the run's own monitor had used 3943."""
    from reports.health_page import run_config

    cfg = make_config("sac", "standard", sac_alpha="tuned", episodes=300)
    params = {k: str(v) for k, v in cfg.flat_params().items()}
    assert params["alpha_max"] == "None"
    rebuilt = run_config(params, pd.Series({"algo": "sac", "reward": "all"}))
    assert rebuilt.config_hash() == cfg.config_hash()
    assert q_bounds(rebuilt)[1] == pytest.approx(q_bounds(cfg)[1]) and \
        q_bounds(cfg)[1] > 3900
