"""The report's first page (issue 40.3): sentences built from the numbers — the budget
beside the paper's, which claims hold and by how much, why not (the onsets), what the
policy does alone — and what every caption says of its horizon and evidence; the
numbers a reader sees (no interval from one seed, gains as signed percentages, no IQM
column where it is the mean). Pure: hand-made per-run frames shaped like the quick
grid's (200 episodes × 30 steps, 3 seeds), no store."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd

from reports import aggregates, paper_claims, story
from reports.horizon import Horizon, horizon, signed_pct, span
from reports.tables import METRICS, aggregate, fmt_ci, table4

QUICK = {"episodes": "200", "max_steps": "30", "eval_episodes": "3", "eval_every": "20"}


def quick_runs(seeds: int = 3) -> tuple[pd.DataFrame, dict[str, dict[str, str]]]:
    """Table 4's configurations, the dynamic ones collapsed and guide-led successes only,
    with the onsets and the guide/rest baselines of :func:`reports.mechanism.run_frame`."""
    rows = []
    for a, k in (("ddpg", 0), ("td3", 1), ("sac", 2)):
        for strategy in ("random", "dynamic"):
            for s in range(seeds):
                dyn = strategy == "dynamic"
                rows.append({
                    **dict.fromkeys(METRICS, math.nan), "run_id": f"{a}-{strategy}-{s}",
                    "run_name": f"{a}-{strategy}-all-s{s}", "algo": a,
                    "strategy": strategy, "reward": "all", "seed": s, "episodes": 200,
                    "success_pct": 5.0 + k + s if dyn else 0.0,
                    "mean_return": -29.0 - k if dyn else -31.0 - s,
                    "reached_pct": 60.0 if dyn else 0.0,
                    "conv_status": "collapsed" if dyn else "flat",
                    "collapse_episode": 70.0 + 10 * k if dyn else math.nan,
                    "collapse_level": -30.0 - k if dyn else math.nan,
                    "success_guide_pct": 10.0 + k if dyn else math.nan,
                    "success_policy_pct": 0.0, "guide_share_pct": 50.0 if dyn else 0.0,
                    "eval_reached_last_pct": 100 / 3 if dyn and s == 0 else 0.0,
                    "eval_success_last_pct": 0.0, "eval_return_last": -28.0,
                    "final_episodes": math.nan, "saturation": 9.0 + s if dyn else math.nan,
                    "q_over_cap": math.nan, "last_success": 11.0 + s if dyn else math.nan,
                    "last_success_rate": 0.05 if dyn else math.nan,
                    "guide_reached_pct": 100.0, "guide_success_pct": 100.0,
                    "rest_return": -4.3, "n_evals": 10})
    frame = pd.DataFrame(rows)
    return frame, {r: dict(QUICK) for r in frame["run_id"]}


def test_the_horizon_is_read_from_the_runs_and_said_beside_the_papers() -> None:
    frame, params = quick_runs()
    h = horizon(frame, params)
    assert (h.episodes, h.steps, h.seeds, h.eval_episodes) == ((200,), (30,), (3,), (3,))
    assert h.budget() == "200 episodes × 30 steps"
    assert h.caption() == ("200 episodes × 30 steps a run (the paper: 5000 × 300); "
                           "3 seeds a configuration")
    # the greedy numbers: 3 episodes a seed, so a seed's % moves in steps of 33.3
    assert h.caption(greedy=True).endswith(
        "a greedy evaluation: 3 episodes a seed every 20 training episodes (a seed's % "
        "moves in steps of 33.3)")
    prefix = {r: {**p, "episodes": "1000", "max_steps": "300", "schedule_episodes": "5000"}
              for r, p in params.items()}
    assert horizon(frame.assign(episodes=1000), prefix).budget() == (
        "1000 episodes (of a 5000-episode schedule) × 300 steps")
    assert horizon(frame.iloc[:4], params).seeds_text() == "1–3 seeds a configuration"
    assert span([-565.0, -175.0]) == "-565 to -175" and span([2.0, 4.0]) == "2–4"
    assert signed_pct(0.07) == "+7 %" and signed_pct(-0.94) == "-94 %"


def test_the_budget_says_the_episode_length_when_it_is_not_the_papers() -> None:
    frame, params = quick_runs()
    text = story.budget_text(horizon(frame, params), 18, 6, 36)
    assert text.startswith("Each run trained 200 episodes × 30 steps (6,000 env steps, "
                           "0.4 % of the paper's 5000 × 300 = 1,500,000).")
    assert "An episode here has 30 steps, the paper's 300: a return sums 10 times fewer" \
        in text
    assert "ours over our 200" in text and "rest on 18 runs, 3 seeds a configuration" in text
    assert text.endswith("the report holds 36 runs in all.")
    paper = {r: {**p, "episodes": "5000", "max_steps": "300"} for r, p in params.items()}
    same = story.budget_text(horizon(frame.assign(episodes=5000), paper), 18, 6, 18)
    assert "An episode here" not in same and "100.0 % of the paper's" in same


def test_the_claims_sentences_carry_the_tables_numbers() -> None:
    frame, _ = quick_runs()
    claims = paper_claims.claims_table(frame)
    agg = aggregate(frame)
    lines = story.claims_text(claims.data, agg)
    holding = int((claims.data.query("scope == 'overall'")["verdict"] == "holds").sum())
    assert holding == 0 and lines[0] == "None of the paper's 4 headline claims hold."
    conv, success, gain, std = lines[1:]
    assert "does not hold: no speed-up to time, the dynamic curves collapse" in conv
    assert "DDPG at ~70 to -30 (3/3 seeds), TD3 at ~80 to -31" in conv
    d = claims.data.set_index(["claim", "scope"])
    ddpg = d.loc[("success_gain", "ddpg"), "ours"]
    assert f"DDPG {ddpg:+.1f}" in success and "against the paper's +72.72 to +82.62" in success
    assert "succeed in 10.0–12.0 % of their guide-led training episodes" in success
    ratio = d.loc[("reward_gain", "ddpg"), "ours"]  # (-29 - -32) / 32
    assert ratio == (-29 + 32) / 32 and f"DDPG {100 * ratio:+.0f} %" in gain
    assert "against the paper's +147 % to +270 %" in gain and "x" not in gain.split(":")[1]
    assert "not measurable" in std  # no Table 5 configuration among these runs


def test_why_and_alone_are_the_onsets_and_the_evaluations() -> None:
    frame, params = quick_runs()
    why = story.why_text(frame)
    assert why.startswith("In the dynamic runs the actor saturates (share of its action "
                          "components at ±1 above 0.9) at episode 9–11 (DDPG), 9–11 (TD3), "
                          "9–11 (SAC) (9 of 9 runs); Q passes the return cap never (0 of 9 "
                          "runs); the last successful training episode comes at episode "
                          "11–13 (DDPG)")
    assert "when the guide still carries 95 % of the action (blend rate 0.05)" in why
    assert "9 of 9 dynamic curves collapse" in why and "to levels -32 to -30" in why
    assert why.endswith("Of the 9 random-strategy runs, 0 saturate and 0 pass the Q cap.")
    alone = story.alone_text(frame, horizon(frame, params))
    assert alone.startswith("At the last greedy evaluation (3 episodes a seed, no guide, no "
                            "noise) the dynamic-strategy policies reach the target in 11.1 % "
                            "of episodes and succeed in 0.0 % (3 of 9 runs reach it at all)")
    assert "The guide alone, on the same scenarios, reaches it in 100.0 %" in alone
    assert ("The greedy return is below an arm at rest's in 9 of 9 dynamic runs (mean -28.0 "
            "against -4.3)") in alone
    # a final evaluation, where the runs have one, comes first
    final = frame.assign(final_reached_pct=0.0, final_success_pct=0.0, final_return=-20.0,
                         final_guide_success_pct=100.0, final_rest_return=-4.0,
                         final_episodes=20.0)
    text = story.alone_text(final, horizon(final, params))
    assert text.startswith("In the final evaluation (20 scenarios a run, 18 runs) the "
                           "policy alone reaches the target in 0.0 % of episodes")
    assert "the guide alone succeeds in 100.0 %" in text


def test_what_a_reader_sees_no_one_seed_interval_and_gains_in_percent() -> None:
    assert fmt_ci(174.0, 174.0, 174.0, 0, n=1) == "174"
    assert fmt_ci(0.0, 0.0, 0.0, 1, n=3) == "0.0 [0.0, 0.0]"  # three seeds, no spread
    frame, _ = quick_runs()
    one = frame.copy()
    one.loc[one["run_id"] == "ddpg-random-0", ["conv_status", "conv_episode"]] = (
        "converged", 174.0)
    t4 = table4(aggregate(one)).display.set_index(["Algorithm", "Strategy"])
    assert t4.loc[("DDPG", "random"), "Conv. episode (ours, conv./seeds)"] == "174 (1/3)"
    claims = paper_claims.claims_table(frame).display
    gains = claims[claims["Paper"].str.startswith("+")]
    assert list(gains["Paper"]) == ["+173 %", "+147 %", "+270 %", "+147 to +270 %"]
    assert gains["Ours [95% CI]"].iloc[0].startswith("+9 % [")  # (−29 − −32) / 32
    # the success note's terms are in the caption once, the notes say the numbers only
    assert "guide-led / policy-led" in claims_caption()
    notes = claims["Note"][claims["Scope"].isin(["DDPG", "TD3", "SAC"])]
    assert not any("1 - rate" in n for n in notes)
    assert "dynamic 10.0 / 0.0 % (50 % guide-led), greedy 0.0 %" in " ".join(notes)
    # the CSV keeps its note whole (machine-readable)
    assert paper_claims.claims_table(frame).data["note"].str.startswith(
        paper_claims.SPLIT_HEAD).sum() == 3


def claims_caption() -> str:
    return paper_claims.claims_table(quick_runs()[0]).caption


def test_no_iqm_column_where_every_configuration_has_at_most_three_runs() -> None:
    frame, _ = quick_runs()
    few = aggregates.few_seeds_table(frame)
    assert not any("IQM" in c for c in few.display.columns)
    assert "no IQM column: with at most 3 runs a configuration the IQM is the mean" in \
        few.caption
    assert "success_pct_iqm" in few.data.columns  # the CSV keeps it
    five, _ = quick_runs(seeds=5)
    mixed = pd.concat([five[five["algo"] != "sac"], frame[frame["algo"] == "sac"]])
    shown = aggregates.few_seeds_table(mixed).display.set_index(["Algorithm", "Strategy",
                                                                 "Reward"])
    assert "IQM" in " ".join(shown.columns)
    assert shown.loc[("SAC", "dynamic", "R_all"), "Avg reward IQM"] == aggregates.SAME_AS_MEAN
    assert shown.loc[("DDPG", "dynamic", "R_all"), "Avg reward IQM"].startswith("-29.0 [")


def test_the_story_is_keyed_paragraphs() -> None:
    frame, params = quick_runs()
    claims = paper_claims.claims_table(frame)
    told = story.story(claims, aggregate(frame), frame, horizon(frame, params), 18,
                       (5, 18, 5, 0), False)
    keys = [k for k, _ in told]
    assert keys == ["budget", "claims", "", "", "", "", "why", "policy alone", "health",
                    "completeness"]
    assert told[-1][1] == "Not checked: no grid was given to check the runs against."
    assert told[-2][1] == ("5 of 18 runs are unhealthy by the learner rules (5 "
                           "dynamic-strategy, 0 random-strategy; Figure H, Appendix), "
                           "included in every number above.")
    assert all(isinstance(v, str) and v for _, v in told)
    assert not np.isnan(Horizon((200,), (30,), (), (3,), (3,), (20,), ()).env_steps)


def test_an_incomplete_grid_says_so_on_the_first_page() -> None:
    from reports.completeness import Completeness, Missing

    gone = [Missing("ddpg-random-all-s1", "abc", "no run")] * 2
    assert story.completeness_text(Completeness(4, 2, gone)) == (
        "2 of 4 configurations finished, INCOMPLETE: 2 missing (named below); every "
        "number above rests on what finished.")
    assert story.completeness_text(Completeness(84, 84)) == (
        "84 of 84 configurations finished, complete.")
