"""The mechanism page (onsets; greedy policy vs guide alone vs rest) and the remedies
page: designed runs in a real MLflow sqlite store, built into a report, against numbers
worked out by hand below (two seeds per configuration: the bootstrap interval of two
distinct values is their range, docs/report.md)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from mlflow.tracking import MlflowClient
from pypdf import PdfReader

from harness.config import RunConfig
from reports import remedies
from reports.build import build_report
from reports.mechanism import NO_GUIDE, variant

N = 20  # episodes per run; rate = episode / N, so episodes 1-10 are guide-led
EVAL_AT = [5, 10, 15, 20]


def write_run(client: MlflowClient, exp: str, work: Path, *, algo: str, seed: int,
              strategy: str = "dynamic", config: dict | None = None,
              axes: dict | None = None, sat_from: float | None = math.inf,
              q_from: float = math.inf, q_low: float = 0.0, successes: int = 0,
              reached: list[float] | None = None, guide: tuple[float, float] | None = None,
              rest: float = -5.0, health: str = "healthy", rules: str = "",
              succeeded: list[float] | None = None, last_return: float | None = None
              ) -> str:
    """One FINISHED run as the recorder leaves it: tags, params (the run's config),
    ``episodes.parquet`` and ``eval.parquet``; no ``onset/*`` metric, so the report has
    to compute the onsets from the tables. Saturation 1 from ``sat_from`` (else 0), Q on
    the batch ``1e6`` from ``q_from`` (``sat_from=None``: no saturation logged, NaN, as a
    TorchRL learner leaves it) (else ``q_low``; Q at π(s) stays at ``q_low``),
    episodes 1..``successes`` succeed (return +10, else −10), evaluation reached rates
    ``reached`` at :data:`EVAL_AT` (success rates ``succeeded``, else the same; greedy
    return 10 × reached − 20, or ``last_return`` at the last), the guide alone (reached
    rate, return) or NaN."""
    cfg = RunConfig(algo=algo, strategy=strategy, reward="all", seed=seed, episodes=N,
                    **(config or {}))
    axes = axes or {}
    tags = {"algo": algo, "strategy": strategy, "reward": "all", "seed": str(seed),
            "profile": "quick", "config_hash": f"{cfg.config_hash()}",
            "mlflow.runName": cfg.name_with(tuple(axes)), "health": health,
            "health_rules": rules, **{f"axis.{k}": v for k, v in axes.items()}}
    run_id = client.create_run(exp, tags=tags).info.run_id
    for key, value in cfg.flat_params().items():
        client.log_param(run_id, key, value)
    e = np.arange(1, N + 1)
    ok = e <= successes
    eps = pd.DataFrame({
        "episode": e, "return": np.where(ok, 10.0, -10.0), "success": ok.astype(int),
        "reached": ok.astype(int), "collided": 0, "d_target": 0.1, "rate": e / N,
        "explore": 0.1, "loss_actor": 0.0, "loss_critic": 0.0,
        "q_batch": np.where(e >= q_from, 1e6, q_low), "q_policy": q_low,
        "saturation": np.full(N, math.nan) if sat_from is None
        else np.where(e >= sat_from, 1.0, 0.0)})
    reach = np.asarray(reached or [0.0] * 4, dtype=float)
    g_reach, g_ret = guide if guide else (math.nan, math.nan)
    won = reach if succeeded is None else np.asarray(succeeded, dtype=float)
    ev = pd.DataFrame({"episode": EVAL_AT, "reached_rate": reach, "success_rate": won,
                       "return": np.r_[10 * reach[:-1] - 20,
                                       10 * reach[-1] - 20 if last_return is None
                                       else last_return],
                       "rest_return": rest,
                       "guide_return": g_ret, "guide_reached_rate": g_reach,
                       "guide_success_rate": g_reach})
    d = work / run_id
    d.mkdir(parents=True)
    for name, df in (("episodes.parquet", eps), ("eval.parquet", ev)):
        df.to_parquet(d / name, index=False)
        client.log_artifact(run_id, str(d / name))
    client.set_terminated(run_id, status="FINISHED")
    return run_id


@pytest.fixture(scope="module")
def built(tmp_path_factory) -> dict[str, Path]:
    """Two experiments, each built into a report:

    - ``remedies`` (a misleading name): no remedy anywhere. DDPG dynamic, seeds 0/1:
      saturated from episodes 3/5, Q on the batch over the cap from episode 10 in seed 0
      only, 4/6 successes, greedy reach only in seed 0 at the last evaluation, no guide
      baseline (recorded before it). SAC dynamic: Q = 300 throughout (above the return
      cap 200, below SAC's cap with its entropy bonus, ≈ 574), in seed 1 the batch Q at
      1e6 from episode 12.
    - ``g1``: remedies none / layernorm / handover × DDPG, TD3 × seeds 0/1, plus a DDPG
      random run (not a guided run: not on the remedies page). DDPG layernorm reaches
      (0.6, 0.8 at the last evaluation) but succeeds less (0.0, 0.2); DDPG handover
      seed 1 is tagged unhealthy and ends above rest (greedy return 0 against −6). SAC
      none (0.0, 0.2 at the last evaluation) and torchrl-redq (0.6, 0.8): REDQ is SAC's
      arm ``redq`` (``remedies.ALGO_ARMS``), not an algorithm of its own."""
    root = tmp_path_factory.mktemp("mech")
    uri = f"sqlite:///{root}/mlflow.db"
    client = MlflowClient(tracking_uri=uri)
    work = root / "work"
    plain = client.create_experiment("remedies", artifact_location=str(root / "a1"))
    for seed, sat, q, k, last in ((0, 3, 10, 4, 1.0), (1, 5, math.inf, 6, 0.0)):
        write_run(client, plain, work, algo="ddpg", seed=seed, sat_from=sat, q_from=q,
                  successes=k, reached=[0, 0, 0, last], rest=-4.0 - 2 * seed)
    for seed, q in ((0, math.inf), (1, 12)):
        write_run(client, plain, work, algo="sac", seed=seed, q_low=300.0, q_from=q)
    exp = client.create_experiment("g1", artifact_location=str(root / "a2"))
    arms = {"none": ({}, "dynamic"), "layernorm": ({"critic_norm": "layernorm"}, "dynamic"),
            "handover": ({}, "handover"), "redq": ({}, "dynamic")}
    last = {("none", "ddpg"): (1.0, 0.0), ("none", "td3"): (0.4, 0.5),
            ("layernorm", "ddpg"): (0.6, 0.8), ("layernorm", "td3"): (0.2, 0.0),
            ("handover", "ddpg"): (0.0, 0.0), ("handover", "td3"): (0.5, 0.4),
            ("none", "sac"): (0.0, 0.2), ("redq", "torchrl-redq"): (0.6, 0.8)}
    for (arm, algo), finals in last.items():
        config, strategy = arms[arm]
        for seed, final in enumerate(finals):
            unhealthy = arm == "handover" and algo == "ddpg" and seed == 1
            write_run(client, exp, work, algo=algo, seed=seed, strategy=strategy,
                      config=config, axes={"critic_norm": config.get("critic_norm", "none")},
                      successes=4 + 2 * seed, reached=[0, 0, 0, final],
                      succeeded=([0, 0, 0, 0.2 * seed] if (arm, algo) == ("layernorm", "ddpg")
                                 else None),
                      guide=None if (arm, algo) == ("layernorm", "td3")
                      else (1.0, 14.0 + 2 * seed), rest=-4.0 - 2 * seed,
                      health="unhealthy" if unhealthy else "healthy",
                      rules="q_out_of_bounds" if unhealthy else "",
                      last_return=0.0 if unhealthy else None,  # recovers: above rest −6
                      sat_from=None if algo == "torchrl-redq" else math.inf)
    write_run(client, exp, work, algo="ddpg", seed=0, strategy="random",
              axes={"critic_norm": "none"}, reached=[1, 1, 1, 1], guide=(1.0, 14.0))
    out = {"plain": root / "plain", "remedies": root / "rem"}
    out["plain_pdf"] = build_report("remedies", uri, out["plain"])
    out["remedies_pdf"] = build_report("g1", uri, out["remedies"])
    return out


def _csv(path: Path, name: str) -> pd.DataFrame:
    return pd.read_csv(path / f"{name}.csv", keep_default_na=False, na_values=[""])


def test_onsets_are_computed_from_the_stored_tables_per_configuration(built) -> None:
    mech = _csv(built["plain"], "mechanism").set_index(["algo", "strategy", "reward"])
    ddpg = mech.loc[("ddpg", "dynamic", "all")]
    assert ddpg["n_runs"] == 2
    # saturation at episodes 3 and 5: mean 4, the two-seed interval their range
    assert (ddpg["saturation"], ddpg["saturation_lo"], ddpg["saturation_hi"]) == (4, 3, 5)
    assert ddpg["n_saturation"] == 2
    # Q over the cap in seed 0 only (the batch Q; Q at pi(s) stays at 0), episode 10
    assert (ddpg["q_over_cap"], ddpg["n_q_over_cap"]) == (10, 1)
    # last successes: episodes 4 and 6 at rates 4/20 and 6/20
    assert (ddpg["last_success"], ddpg["last_success_lo"], ddpg["last_success_hi"]) == (
        5, 4, 6)
    assert ddpg["last_success_rate"] == pytest.approx(0.25)
    # greedy reach: seed 0 at the evaluation of episode 20, seed 1 never
    assert (ddpg["greedy_reached"], ddpg["n_greedy_reached"]) == (20, 1)
    sac = mech.loc[("sac", "dynamic", "all")]
    # Q = 300 is above the return cap but below SAC's cap (entropy bonus): only the
    # 1e6 from episode 12 counts; a report using the plain cap would say episode 1
    assert (sac["q_over_cap"], sac["n_q_over_cap"]) == (12, 1)
    assert sac["n_saturation"] == 0 and math.isnan(sac["saturation"])
    md = (built["plain"] / "mechanism.md").read_text()
    assert "4 [3, 5] (2/2)" in md and "never (0/2)" in md


def test_greedy_policy_beside_the_guide_alone_and_rest(built) -> None:
    att = _csv(built["plain"], "attribution").set_index(["algo", "strategy", "reward"])
    ddpg = att.loc[("ddpg", "dynamic", "all")]
    # last evaluation reached 100 % and 0 %; returns 10 * reached - 20: -10 and -20
    assert (ddpg["eval_reached_last_pct"], ddpg["eval_reached_last_pct_lo"],
            ddpg["eval_reached_last_pct_hi"]) == (50, 0, 100)
    assert ddpg["eval_return_last"] == -15
    assert (ddpg["rest_return"], ddpg["rest_return_lo"], ddpg["rest_return_hi"]) == (
        -5, -6, -4)
    assert math.isnan(ddpg["guide_return"]) and math.isnan(ddpg["guide_reached_pct"])
    shown = (built["plain"] / "attribution.md").read_text()
    assert NO_GUIDE in shown
    rem = _csv(built["remedies"], "attribution")
    none = rem[(rem["algo"] == "ddpg") & (rem["strategy"] == "dynamic")
               & (rem["critic_norm"] == "none")].iloc[0]
    # the guide alone: reached 100 %, returns 14 and 16
    assert (none["guide_reached_pct"], none["guide_return"], none["guide_return_lo"],
            none["guide_return_hi"]) == (100, 15, 14, 16)


def test_no_remedy_no_remedies_page_whatever_the_grid_is_called(built) -> None:
    assert not (built["plain"] / "remedies.csv").exists()
    text = "".join(p.extract_text() for p in PdfReader(built["plain_pdf"]).pages)
    assert "Mechanism: onsets" in text and "Remedies:" not in text
    assert "**Mechanism" in (built["plain"] / "report.md").read_text()


def test_the_remedies_page_per_remedy_and_algorithm(built) -> None:
    t = _csv(built["remedies"], "remedies").set_index(["remedy", "algo"])
    assert list(dict.fromkeys(t.index.get_level_values(0))) == ["none", "layernorm",
                                                               "handover", "redq"]
    none = t.loc[("none", "ddpg")]
    assert none["n_runs"] == 2  # the random run is not a guided run
    assert (none["eval_reached_last_pct"], none["eval_reached_last_pct_lo"],
            none["eval_reached_last_pct_hi"]) == (50, 0, 100)
    assert none["learns"] == "yes"  # exactly half: the rule says at least half
    assert t.loc[("none", "td3"), "eval_reached_last_pct"] == pytest.approx(45)
    assert t.loc[("none", "td3"), "learns"] == "no"
    assert t.loc[("layernorm", "ddpg"), "learns"] == "yes"
    assert t.loc[("layernorm", "td3"), "learns"] == "no"
    # reaching is not succeeding: the second verdict reads the greedy success
    assert t.loc[("layernorm", "ddpg"), "eval_success_last_pct"] == pytest.approx(10)
    assert t.loc[("layernorm", "ddpg"), "succeeds"] == "no"
    assert none["succeeds"] == "yes"
    # training success: 4/20 and 6/20 of all episodes; 4/10 and 6/10 of the guide-led
    # ones (episodes 1-10, 1 - rate >= 0.5), none of the policy-led
    assert (none["success_pct"], none["success_pct_lo"], none["success_pct_hi"]) == (
        25, 20, 30)
    assert none["success_guide_pct"] == 50 and none["success_policy_pct"] == 0
    assert (none["guide_reached_pct"], none["guide_return"], none["rest_return"]) == (
        100, 15, -5)
    assert math.isnan(t.loc[("layernorm", "td3"), "guide_return"])
    assert t.loc[("handover", "ddpg"), "n_unhealthy"] == 1
    # tagged once a rule fired, it ends above rest (0 > −6): the cell says it recovered
    assert t.loc[("handover", "ddpg"), "n_unhealthy_above_rest"] == 1
    assert t.loc[("none", "ddpg"), "n_unhealthy_above_rest"] == 0
    shown = pd.read_csv(built["remedies"] / "remedies.csv")
    assert len(shown) == 8
    md = (built["remedies"] / "remedies.md").read_text()
    assert "1/2 unhealthy (q_out_of_bounds); 1 of them end above rest" in md
    assert NO_GUIDE in md


def test_one_verdict_per_remedy(built) -> None:
    v = _csv(built["remedies"], "remedies_verdicts").set_index("remedy")
    assert list(v.index) == ["none", "layernorm", "handover", "redq"]
    assert list(v["learns"]) == ["yes", "yes", "no", "yes"]
    assert list(v["succeeds"]) == ["yes", "no", "no", "yes"]
    assert v.loc["layernorm", "ddpg_success_pct"] == pytest.approx(10)
    assert v.loc["handover", "td3_reached_pct"] == pytest.approx(45)
    assert not v.loc["none", "ddpg_reached_interval_clears"]  # [0, 100]
    assert v.loc["layernorm", "ddpg_reached_interval_clears"]  # 70 [60, 80]
    shown = (built["remedies"] / "remedies_verdicts.md").read_text()
    assert "| none |" in shown and "yes (DDPG)" in shown
    assert "70.0 [60.0, 80.0] (2): yes (whole interval >= 50 %)" in shown
    onsets = _csv(built["remedies"], "remedies_onsets").set_index(["remedy", "algo"])
    assert onsets.loc[("none", "ddpg"), "last_success"] == 5
    text = "".join(p.extract_text() for p in PdfReader(built["remedies_pdf"]).pages)
    assert "Remedies: does the policy learn to reach the target alone?" in text
    assert "learns to reach the target alone: yes (DDPG)" in text
    assert "layernorm" in text and "it succeeds alone: no" in text
    mech = _csv(built["remedies"], "mechanism")
    assert set(mech["critic_norm"]) == {"none", "layernorm"}


def test_redq_is_an_arm_of_sac_judged_against_sacs_no_remedy_runs(built) -> None:
    t = _csv(built["remedies"], "remedies").set_index(["remedy", "algo"])
    assert "torchrl-redq" not in set(t.index.get_level_values(1))
    redq = t.loc[("redq", "sac")]
    assert (redq["n_runs"], redq["eval_reached_last_pct"], redq["learns"]) == (2, 70, "yes")
    assert t.loc[("none", "sac"), "learns"] == "no"  # 10 %
    # acted: its returns are compared with SAC's no-remedy run of the same seed
    assert redq["acted"] == "yes (2 of 2 seeds)"
    v = _csv(built["remedies"], "remedies_verdicts").set_index("remedy")
    assert v.loc["redq", "sac_acted"] == "yes (2 of 2 seeds)"
    row = [line for line in (built["remedies"] / "remedies_verdicts.md").read_text()
           .splitlines() if line.startswith("| redq |")]
    assert len(row) == 1 and row[0].count("yes (SAC)") == 2  # learns, succeeds
    # a remedy arm: not pooled into Table 4's SAC dynamic row, nor a row of its own
    t4 = _csv(built["remedies"], "table4").set_index(["algo", "strategy"])
    assert t4.loc[("sac", "dynamic"), "n_seeds"] == 2
    assert "torchrl-redq" not in set(t4.index.get_level_values(0))


def test_an_onset_a_learner_does_not_log_reads_not_recorded_not_never(built) -> None:
    mech = _csv(built["remedies"], "mechanism").set_index(["algo", "strategy", "reward"])
    redq, sac = mech.loc[("torchrl-redq", "dynamic", "all")], mech.loc[("sac", "dynamic",
                                                                        "all")]
    # both saturate never; SAC's runs log saturation (0 throughout), REDQ's log NaN
    assert redq["n_saturation"] == 0 and sac["n_saturation"] == 0
    # the markdown's saturation column (the sixth: algorithm, strategy, reward, variant,
    # runs, saturation)
    saturation = {cells[0]: cells[5] for line in
                  (built["remedies"] / "mechanism.md").read_text().splitlines()
                  if line.startswith("| ") and len(cells := [c.strip() for c in
                                                             line.split("|")[1:-1]]) > 5}
    assert saturation["torchrl-redq"] == "not recorded"
    assert saturation["SAC"] == "never (0/2)"


def test_remedy_labels_from_the_config() -> None:
    def of(**kw) -> str:
        return remedies.remedy_of(RunConfig(algo="td3", **kw))

    assert of() == "none"
    assert of(critic_norm="layernorm") == "layernorm"
    assert of(bc_alpha=2.5) == "bc" and of(bc_alpha=2.5, bc_fade=True) == "bc_fade"
    assert of(bc_alpha=1.0) == "bc(alpha=1)"
    assert of(target_clip=True) == "target_clip"
    assert of(bootstrap_guide=True) == "bootstrap_guide"
    assert of(warmup_steps=1000) == "warmup"
    assert of(noise_after_blend=True) == "noise_after_blend"
    assert of(strategy="handover") == "handover"
    assert of(critic_norm="layernorm", target_clip=True) == "layernorm+target_clip"
    assert remedies.remedy_of(RunConfig(algo="torchrl-redq")) == "redq"
    assert remedies.remedy_of(RunConfig(algo="torchrl-crossq")) == "crossq"
    assert remedies.remedy_of(RunConfig(algo="torchrl-sac")) == "none"


def test_verdict_rule_and_variant_text() -> None:
    assert remedies.verdict(50.0) == "yes"
    assert remedies.verdict(49.99) == "no"
    assert remedies.verdict(math.nan) == remedies.NOT_MEASURED
    assert variant([("axis.critic_norm", "none"), ("axis.sac_alpha", "")]) == "-"
    assert variant([("axis.r_time_far", "prose"), ("axis.bc_alpha", "None")]) == (
        "r_time_far=prose")
    assert variant([("axis.env.max_return", "150")]) == "env.max_return=150"


def test_a_remedies_grid_tables_the_paper_method_only(built) -> None:
    """Without studies table4/table5, a grid with remedy arms aggregates only its no-remedy
    runs into Tables 4-5 (the paper's method); the arms are the remedies page's. A grid
    with no remedy anywhere aggregates every run."""
    t4 = _csv(built["remedies"], "table4").set_index(["algo", "strategy"])
    # DDPG dynamic: none (2 seeds) — not layernorm's 2 nor handover's 2 more
    assert t4.loc[("ddpg", "dynamic"), "n_seeds"] == 2
    assert t4.loc[("td3", "dynamic"), "n_seeds"] == 2
    assert t4.loc[("ddpg", "random"), "n_seeds"] == 1
    # the none arm's successes: 4 and 6 of 20 episodes (layernorm's are the same counts,
    # so the reached % of the last evaluation tells the arms apart: none 1.0 and 0.0)
    assert t4.loc[("ddpg", "dynamic"), "eval_success_last_pct"] == pytest.approx(50.0)
    plain = _csv(built["plain"], "table4").set_index(["algo", "strategy"])
    assert plain.loc[("ddpg", "dynamic"), "n_seeds"] == 2
    assert plain.loc[("sac", "dynamic"), "n_seeds"] == 2
