"""The final evaluation: every run's final and best actors on N scenarios of their own,
the guide and the arm at rest beside them; exports carry the actors; ``harness evaluate``
re-scores a run, from an imported export too, to exactly its own final evaluation.

Real env, real MLflow sqlite stores, real training (smoke profile, a few episodes of a
few steps); the CLI in a fresh process.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
from pathlib import Path

import pandas as pd
import pytest
import torch
from mlflow.tracking import MlflowClient

from harness.config import PROFILES, make_config
from harness.contract import (
    FINAL_EVAL_PREFIX,
    FINAL_EVAL_TABLE,
    POLICY_FILES,
)
from harness.store.archive import export_runs, import_runs
from harness.training.env_adapter import EVAL_SEED_OFFSET, FINAL_EVAL_SEED_OFFSET
from harness.training.evaluation import GUIDE_ALONE, Evaluator
from harness.training.final_eval import summarise
from harness.training.policy_replay import find_run
from harness.training.rescore import rescore
from harness.training.runner import train

pytestmark = pytest.mark.slow  # trains runs, spawns the CLI

ALGOS = ["ddpg", "td3", "sac"]
ROOT = Path(__file__).resolve().parents[1]


def _config(algo: str, seed: int = 0, **overrides: object):
    """Evaluations at episodes 2, 4 (two scenarios each); a final evaluation of 3."""
    fields = dict(episodes=4, eval_episodes=2, final_eval_episodes=3, seed=seed)
    return make_config(algo, "smoke", **{**fields, **overrides})


def _table(uri: str, run_id: str, name: str = FINAL_EVAL_TABLE) -> pd.DataFrame:
    path = MlflowClient(uri).download_artifacts(run_id, name, tempfile.mkdtemp())
    return pd.read_parquet(path)


@pytest.mark.parametrize("algo", ALGOS)
def test_every_run_ends_with_a_final_evaluation_of_both_actors_guide_and_rest(
        store: str, algo: str) -> None:
    result = train(_config(algo), experiment="final")
    assert result.status == "FINISHED", result.reason
    table = _table(store, result.run_id)
    assert list(table["policy"]) == ["final"] * 3 + ["best"] * 3 + ["guide"] * 3 + ["rest"] * 3
    assert list(table["scenario"]) == [0, 1, 2] * 4
    assert set(table["steps"]) <= set(range(1, 13))
    # The logged means are the table's, recomputed here per policy.
    metrics = MlflowClient(store).get_run(result.run_id).data.metrics
    for who in ("final", "best", "guide", "rest"):
        rows = table[table["policy"] == who]
        assert metrics[f"{FINAL_EVAL_PREFIX}{who}_return"] == pytest.approx(rows["return"].mean())
        assert metrics[f"{FINAL_EVAL_PREFIX}{who}_reached_rate"] == rows["reached"].mean()
        assert metrics[f"{FINAL_EVAL_PREFIX}{who}_success_rate"] == rows["success"].mean()
        # the paper's success: a positive return
        assert list(rows["success"]) == [float(r > 0) for r in rows["return"]]
    assert metrics[f"{FINAL_EVAL_PREFIX}episodes"] == 3
    # The arm at rest spends no energy; the guide reaches the target in every scenario
    # of this short episode budget or not, but its own actions are what it played.
    assert (table[table["policy"] == "rest"]["r_energy"] == 0.0).all()


def test_the_final_scenarios_are_apart_from_the_periodic_evaluations() -> None:
    """The guide alone on scenario 0 of each stream: another start, another return."""
    cfg = _config("td3")
    evaluator = Evaluator([cfg])
    try:
        periodic = evaluator.play(GUIDE_ALONE, [0], 2, offset=EVAL_SEED_OFFSET)[0].rows
        final = evaluator.play(GUIDE_ALONE, [0], 2, offset=FINAL_EVAL_SEED_OFFSET)[0].rows
        again = evaluator.play(GUIDE_ALONE, [0], 2, offset=FINAL_EVAL_SEED_OFFSET)[0].rows
    finally:
        evaluator.close()
    assert final == again  # fixed scenarios: the same at every evaluation
    assert [r["return"] for r in final] != [r["return"] for r in periodic]


def test_the_field_moves_no_config_hash() -> None:
    cfg = make_config("td3", "standard")
    assert cfg.final_eval_episodes == 50
    for n in (0, 1, 20, 1000):
        assert make_config("td3", "standard", final_eval_episodes=n).config_hash() == \
            cfg.config_hash()
    assert PROFILES["smoke"]["final_eval_episodes"] == 1
    assert PROFILES["quick"]["final_eval_episodes"] == 20
    with pytest.raises(ValueError, match="final_eval_episodes"):
        make_config("td3", "smoke", final_eval_episodes=-1)


def test_no_final_evaluation_when_the_field_is_0(store: str) -> None:
    result = train(_config("ddpg", final_eval_episodes=0), experiment="final")
    assert result.status == "FINISHED", result.reason
    client = MlflowClient(store)
    names = {a.path for a in client.list_artifacts(result.run_id)}
    assert FINAL_EVAL_TABLE not in names
    assert not any(k.startswith(FINAL_EVAL_PREFIX)
                   for k in client.get_run(result.run_id).data.metrics)


@pytest.mark.parametrize("algo", ALGOS)
def test_export_import_evaluate_gives_exactly_the_runs_own_final_evaluation(
        store: str, algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    cfg = _config(algo, seed=3)
    result = train(cfg, experiment="final")
    own = _table(store, result.run_id)
    out = tmp_path / "export"
    export_runs("final", out, [cfg.config_hash()], store, source="test")
    files = {p.name for p in (out / cfg.config_hash() / "artifacts").iterdir()}
    assert {*POLICY_FILES["final"], *POLICY_FILES["best"], FINAL_EVAL_TABLE} <= files
    other = f"sqlite:///{tmp_path / 'other' / 'mlflow.db'}"
    monkeypatch.setenv("HARNESS_HOME", str(tmp_path / "other"))
    import_runs(out, other)
    client = MlflowClient(other)
    run = find_run(client, cfg.config_hash())
    assert run.info.run_id != result.run_id
    for which in ("final", "best"):
        done = rescore(client, run, which)
        assert done.label == f"{which}-s3-n3"
        mine = own[own["policy"].isin([which, "guide", "rest"])].reset_index(drop=True)
        pd.testing.assert_frame_equal(done.table, mine)  # row for row, bit for bit
        recorded = client.get_run(run.info.run_id).data.metrics
        for name, value in summarise(mine).items():
            assert recorded[f"evaluate/{done.label}/{name}"] == value
        assert _table(other, run.info.run_id, f"evaluate/{done.label}.parquet").equals(
            done.table)
    # Other scenarios, other numbers; fewer episodes, a prefix of the same scenarios.
    shifted = rescore(client, run, "final", episodes=2, scenarios=4, record=False)
    assert shifted.label == "final-s4-n2"
    prefix = rescore(client, run, "final", episodes=2, record=False).table
    pd.testing.assert_frame_equal(
        prefix[prefix["policy"] == "final"].reset_index(drop=True),
        own[(own["policy"] == "final") & (own["scenario"] < 2)].reset_index(drop=True))


def test_a_resumed_run_plays_the_best_actor_it_picked_before_the_stop(store: str) -> None:
    """The best actors are in the population's checkpoint: restored, they are the rows
    kept before the stop, bit for bit."""
    from harness.training.trainer import Trainer

    cfgs = [_config("td3", seed=s) for s in (0, 1)]
    trainer = Trainer.fresh(cfgs, [None, None])
    row = torch.arange(trainer.learner.actor.flat.shape[1], dtype=torch.float32)
    from harness.training.policy_io import ActorSnapshot

    trainer.best.keep(1, ActorSnapshot({"actor": row}, 12, 6))
    state = trainer.state_dict()
    restored = Trainer.from_checkpoint(cfgs, [None, None], state)
    assert restored.best.get(0) is None
    got = restored.best.get(1)
    assert got is not None and torch.equal(got.tensors["actor"], row)


def test_the_cli_evaluates_a_grid_and_a_run_in_a_fresh_process(
        store: str, tmp_path: Path) -> None:
    grid = tmp_path / "g.yaml"
    grid.write_text("name: fe\nprofile: smoke\naxes:\n  algo: [ddpg]\n  strategy: [dynamic]\n"
                    "  reward: [all]\n  seed: [0, 1]\noverrides:\n  episodes: 2\n")
    env = {**os.environ, "HARNESS_HOME": os.environ["HARNESS_HOME"]}
    run = [sys.executable, "-m", "harness_cli"]
    done = subprocess.run([*run, "grid", str(grid), "--workers", "1"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    done = subprocess.run([*run, "evaluate", str(grid)], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    lines = [ln for ln in done.stdout.splitlines() if "final-s" in ln]
    assert len(lines) == 2 and all(ln.endswith("recorded") for ln in lines)
    assert {"final-s0-n1", "final-s1-n1"} == {ln.split(": ")[1].split()[0] for ln in lines}
    done = subprocess.run([*run, "evaluate", "nosuchrun"], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines()[-1].startswith("error: run 'nosuchrun'")


def test_the_report_reads_the_final_evaluation_and_names_its_episode_count(
        store: str, tmp_path: Path) -> None:
    """Tables 4's greedy column and the greedy-evaluation table come from the final
    evaluation, each seed's mean over its scenarios, recomputed here from the tables."""
    from reports.fetch import fetch_grid
    from reports.tables import aggregate, eval_table, run_metrics, table4

    for seed in (0, 1):
        for strategy in ("random", "dynamic"):
            result = train(_config("ddpg", seed=seed, strategy=strategy), experiment="rep")
            assert result.status == "FINISHED"
    data = fetch_grid("rep", store, tmp_path / "cache")
    assert len(data.finals) == 4
    per_run = run_metrics(data)
    for _, row in per_run.iterrows():
        table = data.finals[row["run_id"]]
        final = table[table["policy"] == "final"]
        assert row["final_success_pct"] == 100 * final["success"].mean()
        assert row["final_return"] == final["return"].mean()
        assert row["final_episodes"] == 3
    agg = aggregate(per_run)
    t4 = table4(agg)
    label = "Greedy success % (final eval, 3 ep./seed)"
    assert label in t4.display.columns
    greedy = eval_table(agg)
    assert list(greedy.display["Final eval episodes / seed"]) == ["3 (2 seeds)"] * 2
    key = ("ddpg", "dynamic", "all")
    want = per_run[per_run["strategy"] == "dynamic"]["final_return"].mean()
    assert agg.loc[key, "final_return"] == pytest.approx(want)


def test_a_grid_where_every_run_has_a_remedy_gets_table4_per_arm(
        store: str, tmp_path: Path) -> None:
    """The sound-learner grid's shape: Table 4 (random vs dynamic) under each remedy arm,
    the main arm's (most runs) as the report's own, the other's as table4_<arm>."""
    from harness.grids.launch import run_grid
    from reports.build import make_report

    grid = {"name": "soundish", "profile": "smoke",
            "axes": {"algo": ["ddpg"], "strategy": ["random", "dynamic"], "reward": ["all"],
                     "seed": [0, 1], "critic_norm": ["layernorm"], "bc_alpha": [None, 2.5]},
            "studies": {"layernorm_bc": {"bc_alpha": [2.5]},
                        "layernorm": {"bc_alpha": [None], "seed": [0]}},
            "overrides": {"episodes": 2}}
    assert run_grid(grid, workers=1, progress=False) == 0
    out = tmp_path / "report"
    make_report("soundish", store, out)
    main = (out / "table4.md").read_text()
    assert "| DDPG | random | 2 |" in main and "| DDPG | dynamic | 2 |" in main
    other = (out / "table4_layernorm.md").read_text()
    assert "arm layernorm" in other.splitlines()[0]
    assert "| DDPG | random | 1 |" in other and "| DDPG | dynamic | 1 |" in other
    assert (out / "claims_layernorm.md").exists()
    assert "Greedy success % (final eval, 1 ep./seed)" in main
