"""Remedies that say when they acted (docs/remedies.md, *When a remedy acted*).

- Each learner remedy's engagement (``engage_clip``, ``engage_bootstrap``, ``engage_bc``)
  equals a hand computation of its definition on the same parameters, batch and draws,
  for every algorithm; it is recorded only where its remedy is on.
- In real runs (the smoke profile, a real sqlite store), each engagement is a
  ``learner/<name>`` metric and an ``episodes.parquet`` column where its remedy is on,
  and absent (NaN in the table) where it is off; handover's and the warm-up's are pinned.
- The remedies page marks a run that never engaged, or whose returns equal the
  no-remedy run's, as *did not act* (constructed tables), and, from real runs, an arm
  whose clip range nothing leaves, but not one that engages (TD3+BC).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pytest
import torch
from mlflow.tracking import MlflowClient
from test_remedies import REMEDIES, build, feasible_range, reference, setup

from harness.config import make_config
from harness.contract import (
    AXIS_TAG_PREFIX,
    ENGAGE_BC,
    ENGAGE_BOOTSTRAP,
    ENGAGE_CLIP,
    ENGAGE_GUIDE,
    ENGAGE_WARMUP,
    ENGAGEMENT,
    EPISODES_TABLE,
    LEARNER_COLUMNS,
)
from harness.training.algos import Learner
from harness.training.algos.base import Batch, sa
from harness.training.algos.td3 import NOISE_CLIP, POLICY_NOISE
from harness.training.runner import train, train_population
from reports import engagement, remedies
from reports.engagement import DID_NOT_ACT, NEVER_ENGAGED, SAME_CURVE, ArmActed, RunActed
from reports.fetch import fetch_grid
from reports.health_page import grid_health
from reports.mechanism import run_frame
from reports.tables import run_metrics

ALGOS = ["ddpg", "td3", "sac"]
#: the learner remedies and the engagement each records
LEARNER_SIDE = {"target_clip": ENGAGE_CLIP, "bootstrap_guide": ENGAGE_BOOTSTRAP,
                "bc": ENGAGE_BC, "bc_fade": ENGAGE_BC}


def engagement_of(learner: Learner, batch: Batch, noise: torch.Tensor) -> dict[str, torch.Tensor]:
    """The engagement the learner records in one losses call on ``batch``."""
    learner.stats = {}
    learner.losses(batch, noise, ["critic", "actor"])
    return {n: v for n, (_, v) in learner.stats.items() if n in ENGAGEMENT}


# -- 1. the learner's engagement against its definition --------------------------------------

@pytest.mark.parametrize("remedy", [*LEARNER_SIDE, "none"])
@pytest.mark.parametrize("algo", ALGOS)
def test_the_learner_records_only_the_engagement_of_the_remedy_on(algo: str, remedy: str) -> None:
    learner, batch, noise = setup(algo, REMEDIES.get(remedy, {}))
    got = engagement_of(learner, batch, noise)
    assert set(got) == ({LEARNER_SIDE[remedy]} if remedy != "none" else set())
    for share in got.values():
        assert share.shape == (learner.k,) and bool(((share >= 0) & (share <= 1)).all())


@pytest.mark.parametrize("algo", ALGOS)
def test_engage_clip_is_the_share_of_targets_outside_the_range(algo: str) -> None:
    # Rewards large enough that some targets leave the range (SAC: its Q- and V-targets).
    learner, batch, noise = setup(algo, REMEDIES["target_clip"], reward_scale=800.0)
    got = engagement_of(learner, batch, noise)[ENGAGE_CLIP]
    for k in range(learner.k):
        unclipped: list[torch.Tensor] = []
        reference(learner, k, batch, noise, unclipped)
        ys = torch.cat(unclipped)
        lo, hi = feasible_range(learner, k)
        want = float(((ys < lo) | (ys > hi)).float().mean())
        assert want > 0  # the clip acted
        assert float(got[k]) == pytest.approx(want, abs=1e-6)


def proposals(learner: Learner, batch: Batch, noise: torch.Tensor
              ) -> tuple[torch.Tensor, torch.Tensor]:
    """The policy's and the guide's bootstrap proposals ``[K, B]``, written out."""
    o2, g = batch["next_obs"], batch["next_guide"]
    with torch.no_grad():
        if learner.name == "sac":
            v = learner.value.apply_flat(learner.value_target, o2).squeeze(-1)
            q_flat = learner.critic_target if learner.target_q else learner.critic.flat
            q = learner.critic.apply_flat(q_flat, sa(o2, g)).squeeze(-1)
            return v, q.min(dim=1).values
        a2 = learner.actor.apply_flat(learner.actor_target, o2)
        if learner.name == "td3":
            a2 = (a2 + (noise * POLICY_NOISE).clamp(-NOISE_CLIP, NOISE_CLIP)).clamp(-1, 1)
        qp = learner.critic.apply_flat(learner.critic_target, sa(o2, a2)).squeeze(-1)
        qg = learner.critic.apply_flat(learner.critic_target, sa(o2, g)).squeeze(-1)
        if learner.name == "td3":
            qp, qg = qp.min(dim=1).values, qg.min(dim=1).values
        return qp, qg


@pytest.mark.parametrize("algo", ALGOS)
def test_engage_bootstrap_is_the_share_of_targets_the_guide_gave(algo: str) -> None:
    learner, batch, noise = setup(algo, REMEDIES["bootstrap_guide"])
    got = engagement_of(learner, batch, noise)[ENGAGE_BOOTSTRAP]
    policy, guide = proposals(learner, batch, noise)
    want = (guide > policy).float().mean(-1)
    assert bool(((want > 0) & (want < 1)).any())  # taken for some targets, not all
    assert torch.equal(got, want)


def test_a_guide_no_better_than_the_policy_never_engages_the_bootstrap() -> None:
    # DDPG with g(s') = μ'(s'): the two proposals are equal, the guide's is never taken.
    learner, batch, noise = setup("ddpg", REMEDIES["bootstrap_guide"])
    same = dict(batch, next_guide=learner.actor.apply_flat(learner.actor_target,
                                                           batch["next_obs"]).detach())
    assert torch.equal(engagement_of(learner, same, noise)[ENGAGE_BOOTSTRAP],
                       torch.zeros(learner.k))


def bc_share(learner: Learner, batch: Batch, noise: torch.Tensor) -> torch.Tensor:
    """|w bc| / (|λ mean Q| + |w bc|) per member, written out (SAC: Q at its sample, the
    BC term on its mean action)."""
    o, a = batch["obs"], batch["action"]
    with torch.no_grad():
        if learner.name == "sac":
            a_pi, _ = learner.sample(learner.actor.flat, o, noise.chunk(2, dim=-1)[1])
            q = learner.critic.apply_flat(learner.critic.flat, sa(o, a_pi)).squeeze(-1)
            q_pi, mean_action = q.min(dim=1).values, learner.greedy(o)
        else:
            mean_action = learner.actor(o)
            q = learner.critic.apply_flat(learner.critic.flat, sa(o, mean_action)).squeeze(-1)
            q_pi = q if learner.name == "ddpg" else q[:, 0]
        lam = 2.5 / q_pi.abs().mean(-1)
        w = 1.0 - learner.rate if learner.bc_fade else torch.ones(learner.k)
        q_term = (lam * q_pi.mean(-1)).abs()
        bc = w * (mean_action - a).pow(2).mean(dim=(1, 2))
        return bc / (q_term + bc)


@pytest.mark.parametrize("remedy", ["bc", "bc_fade"])
@pytest.mark.parametrize("algo", ALGOS)
def test_engage_bc_is_the_bc_terms_share_of_the_actor_loss(algo: str, remedy: str) -> None:
    learner, batch, noise = setup(algo, REMEDIES[remedy])  # blend rates 0.25, 0.7, 0
    got = engagement_of(learner, batch, noise)[ENGAGE_BC]
    torch.testing.assert_close(got, bc_share(learner, batch, noise), rtol=1e-5, atol=1e-6)
    assert bool(((got > 0) & (got < 1)).all())


def test_faded_bc_does_not_engage_once_the_policy_acts_alone() -> None:
    # bc_fade at rate 1 weighs the term by 0: its share is 0; at rate 0 it is TD3+BC's.
    learner, batch, noise = setup("td3", REMEDIES["bc_fade"])
    learner.rate = torch.tensor([1.0, 0.0, 1.0])
    faded = engagement_of(learner, batch, noise)[ENGAGE_BC]
    full = build("td3", bc_alpha=2.5)
    full.load_state_dict(learner.state_dict())
    plain = engagement_of(full, batch, noise)[ENGAGE_BC]
    assert faded[0] == 0 and faded[2] == 0 and faded[1] == plain[1] > 0


# -- 2. in real runs: a learner/ metric and a column where on, absent where off ------------

RUN_REMEDIES: dict[str, tuple[dict[str, Any], str | None]] = {
    "none": ({}, None),
    "target_clip": (REMEDIES["target_clip"], ENGAGE_CLIP),
    "bootstrap_guide": (REMEDIES["bootstrap_guide"], ENGAGE_BOOTSTRAP),
    "bc_fade": (REMEDIES["bc_fade"], ENGAGE_BC),
    "handover": ({"strategy": "handover"}, ENGAGE_GUIDE),
    "warmup": ({"warmup_steps": 18}, ENGAGE_WARMUP),
}
#: 2 episodes of 12 steps: handover's guide leads round((1 − 1/2) · 12) = 6 steps of the
#: first episode and none of the second (rate 1); the warm-up's 18 uniform steps are the
#: whole first episode and half the second
PINNED = {ENGAGE_GUIDE: [0.5, 0.0], ENGAGE_WARMUP: [1.0, 0.5]}


def episodes_table(uri: str, run_id: str, tmp: Path) -> pd.DataFrame:
    """The run's ``episodes.parquet``, from its artifacts."""
    path = MlflowClient(uri).download_artifacts(run_id, EPISODES_TABLE, str(tmp))
    return pd.read_parquet(path)


@pytest.mark.slow
@pytest.mark.parametrize("remedy", list(RUN_REMEDIES))
@pytest.mark.parametrize("algo", ALGOS)
def test_a_run_logs_the_engagement_of_its_remedy_only(store: str, tmp_path: Path, algo: str,
                                                      remedy: str) -> None:
    overrides, name = RUN_REMEDIES[remedy]
    kw = {"strategy": "dynamic", **overrides}
    result = train(make_config(algo, "smoke", seed=0, episodes=2, **kw), experiment="eng")
    assert result.status == "FINISHED"
    client = MlflowClient(store)
    logged = {n: [m.value for m in sorted(client.get_metric_history(result.run_id,
                                                                    f"learner/{n}"),
                                          key=lambda m: m.step)]
              for n in ENGAGEMENT}
    table = episodes_table(store, result.run_id, tmp_path)
    assert set(LEARNER_COLUMNS) <= set(table.columns)
    for n in ENGAGEMENT:
        if n == name:
            assert logged[n] and all(0 <= v <= 1 for v in logged[n]), n
            assert table[n].dropna().tolist() == logged[n]
        else:
            assert logged[n] == [] and table[n].isna().all(), n
    if name in PINNED:
        assert logged[name] == PINNED[name]
    if name == ENGAGE_BC:
        assert logged[name][0] > 0  # the first episode's rate is 1/2: the term weighs


# -- 3. the "did not act" marking ---------------------------------------------------------

def curves(returns: list[float], evals: list[float] | None = None,
           **engaged: list[float]) -> tuple[pd.DataFrame, pd.DataFrame]:
    """A run's episodes (returns and engagement columns) and evaluations."""
    eps = pd.DataFrame({"episode": range(1, len(returns) + 1), "return": returns,
                        **{c: np.nan for c in ENGAGEMENT}})
    for col, values in engaged.items():
        eps[col] = values
    ev = pd.DataFrame({"episode": [len(returns)], "return": evals or [-20.0]})
    return eps, ev


BASE = curves([-10.0, -12.0, -9.0])


def test_a_run_whose_remedy_never_engaged_did_not_act() -> None:
    # Clipped targets 0 in every episode that updated (NaN before the first update),
    # whatever its returns do.
    run = curves([-1.0, -2.0, -3.0], **{ENGAGE_CLIP: [math.nan, 0.0, 0.0]})
    assert engagement.run_acted(run, "target_clip", None) == RunActed(False, NEVER_ENGAGED)
    assert engagement.run_acted(run, "target_clip", BASE) == RunActed(False, NEVER_ENGAGED)
    # one episode that clipped: it acted
    run = curves([-1.0, -2.0, -3.0], **{ENGAGE_CLIP: [math.nan, 0.0, 0.01]})
    assert engagement.run_acted(run, "target_clip", None) == RunActed(True)


def test_a_run_whose_returns_equal_the_no_remedy_runs_did_not_act() -> None:
    # Recorded before the engagement columns: the returns alone say it.
    same = curves([-10.0, -12.0 + 4e-5, -9.0])
    assert engagement.run_acted(same, "bootstrap_guide", BASE) == RunActed(False, SAME_CURVE,
                                                                          pytest.approx(4e-5))
    apart = curves([-10.0, -12.002, -9.0])
    assert engagement.run_acted(apart, "bootstrap_guide", BASE) == RunActed(True)
    # the greedy returns count too, and so do the episodes each has
    assert engagement.run_acted(curves([-10.0, -12.0, -9.0], [-19.0]), "layernorm",
                                BASE) == RunActed(True)
    assert engagement.run_acted(curves([-10.0, -12.0]), "layernorm", BASE) == RunActed(True)
    # no engagement recorded and nothing to compare with: unknown
    assert engagement.run_acted(same, "bootstrap_guide", None) == RunActed(None)
    # a remedy that engaged but changed no return did not act either
    engaged = curves([-10.0, -12.0, -9.0], **{ENGAGE_BC: [0.0, 0.2, 0.1]})
    assert engagement.run_acted(engaged, "bc", BASE).acted is False


def test_the_arms_cells() -> None:
    same = [RunActed(False, SAME_CURVE, g) for g in (0.0, 3.6e-5, 1.7e-6)]
    assert ArmActed(tuple(same)).cell() == (
        "did not act (3 of 3 seeds: returns within 4e-05 of the no-remedy run's)")
    assert ArmActed((RunActed(True), *same[1:])).cell() == (
        "acted in 1 of 3 seeds (not in 2: returns within 4e-05 of the no-remedy run's)")
    mixed = ArmActed((RunActed(False, NEVER_ENGAGED), same[0], RunActed(None)))
    assert mixed.cell() == ("acted in 0 of 3 seeds (not in 2: engagement 0 in every "
                            "episode in 1; returns equal to the no-remedy run's in 1; "
                            "1 unknown)")
    assert not mixed.none_acted
    assert ArmActed((RunActed(True),) * 3).cell() == "yes (3 of 3 seeds)"
    assert engagement.engagement_columns("layernorm+bc") is None
    assert engagement.engagement_columns("bc(alpha=1)+bc_fade") == [ENGAGE_BC]
    assert engagement.engagement_columns("handover+warmup") == [ENGAGE_GUIDE, ENGAGE_WARMUP]


@pytest.mark.slow
def test_the_remedies_page_marks_an_arm_that_never_engaged(store: str) -> None:
    # DDPG, seed 0: no remedy; clipped targets with a cap nothing reaches (1e9: no target
    # is clipped, and the env's return cap is never hit, so its curve is the no-remedy
    # one); TD3+BC, which engages at every update.
    arms = {"none": {}, "target_clip": {"target_clip": True,
                                        "env_options": {"max_return": 1e9}},
            "bc": {"bc_alpha": 2.5}}
    for arm, overrides in arms.items():  # the arm as an axis tag, as a grid's studies
        config = make_config("ddpg", "smoke", strategy="dynamic", seed=0, **overrides)
        [result] = train_population([config], experiment="arms",
                                    tags=[{f"{AXIS_TAG_PREFIX}arm": arm}])
        assert result.status == "FINISHED"
    data = fetch_grid("arms", store)
    frame = run_frame(data, run_metrics(data))
    verdicts, table, _ = remedies.report_tables(data, frame, grid_health(data))
    rows = table.data.set_index("remedy")
    assert rows.loc["target_clip", "acted"] == (
        "did not act (1 of 1 seeds: engagement 0 in every episode)")
    assert rows.loc["target_clip", "engagement_pct"] == 0
    assert rows.loc["target_clip", "learns"] == DID_NOT_ACT
    assert rows.loc["bc", "acted"] == "yes (1 of 1 seeds)"
    assert rows.loc["bc", "engagement_pct"] > 0 and rows.loc["bc", "learns"] != DID_NOT_ACT
    v = verdicts.data.set_index("remedy")
    assert v.loc["target_clip", "ddpg_learns"] == DID_NOT_ACT
    assert v.loc["target_clip", "learns"] == DID_NOT_ACT  # no algorithm tested it
    assert v.loc["bc", "learns"] in ("yes", "no")
    shown = verdicts.display.set_index("Remedy")
    assert shown.loc["target_clip", "The policy learns to reach the target alone"] == (
        "did not act (DDPG)")
    assert shown.loc["target_clip", "DDPG: greedy reached % (runs)"].endswith(
        "(1): did not act (1 of 1 seeds: engagement 0 in every episode)")
