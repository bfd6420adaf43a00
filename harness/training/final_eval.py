"""The final evaluation: what a run's trained actors do alone, on enough scenarios to
carry a verdict.

At a run's last episode the recorder plays its final actor and its best actor (the one
of the periodic evaluation with the highest greedy return) greedily on
``final_eval_episodes`` fixed scenarios, and the env's guide alone and an arm at rest on
the same scenarios. The scenarios are episode e of the stream
``default_rng([seed + FINAL_EVAL_SEED_OFFSET, e])``: apart from training's and from the
periodic evaluations' (on which the best actor was picked, so it is not scored where it
was chosen). Each actor is rebuilt from its saved tensors into a population of one on the
CPU (``harness.training.policy_replay.build_policy``, the recorder's ``policy_of`` hook),
the same path ``harness evaluate`` takes from a store or an imported export, so
re-scoring a run gives its own final evaluation exactly.

The result is a table (one row per policy and scenario: reached, success, return,
collided, steps, closest approach in cm, each reward term's sum) and its means per
policy (:data:`~harness.contract.FINAL_EVAL_STATS`). None of it changes what a run learns:
``final_eval_episodes`` is an execution field, outside the config hash.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping

import numpy as np
import pandas as pd

from harness.config import RunConfig
from harness.contract import FINAL_EVAL_POLICIES, FINAL_EVAL_STATS
from harness.training.env_adapter import FINAL_EVAL_SEED_OFFSET, make_gym_env
from harness.training.evaluation import GUIDE_ALONE, Evaluator, Policy, at_rest

#: the table's leading columns; the outcome columns follow (``Evaluator.play``'s rows)
KEY_COLUMNS = ("policy", "scenario")


def _act_dim(config: RunConfig) -> int:
    env = make_gym_env(config)
    try:
        return int(np.prod(env.action_space.shape))
    finally:
        env.close()


def play_final(config: RunConfig, policies: Mapping[str, Policy | None], episodes: int,
               on_episode: Callable[[], None] | None = None) -> pd.DataFrame:
    """Play each of ``policies`` (name → greedy policy; :data:`GUIDE_ALONE` plays the
    env's guide) on the first ``episodes`` final-evaluation scenarios of ``config.seed``;
    one row per policy and scenario. ``on_episode()`` is called after every episode (the
    recorder keeps the population's runs alive with it)."""
    evaluator = Evaluator([config])
    rows: list[dict[str, float | str | int]] = []
    beat = (lambda _e: on_episode()) if on_episode is not None else None
    try:
        for name, policy in policies.items():
            played = evaluator.play(policy, [0], episodes, offset=FINAL_EVAL_SEED_OFFSET,
                                    on_episode=beat)[0]
            rows += [{"policy": name, "scenario": e, **row} for e, row in enumerate(played.rows)]
    finally:
        evaluator.close()
    return pd.DataFrame(rows)


def final_evaluation(config: RunConfig, actors: Mapping[str, Policy], episodes: int,
                     on_episode: Callable[[], None] | None = None) -> pd.DataFrame:
    """The run's final evaluation: ``actors`` (``final``, ``best``: greedy policies
    rebuilt from the saved actors) beside the guide alone and the arm at rest, on
    ``episodes`` scenarios (:func:`play_final`). The guide's rows are absent on an env
    with no guide."""
    policies: dict[str, Policy | None] = dict(actors)
    policies["guide"] = GUIDE_ALONE
    dim = _act_dim(config)
    policies["rest"] = lambda obs, members: at_rest(obs, members, dim)
    table = play_final(config, policies, episodes, on_episode)
    if "return" in table and not table.empty:  # an env with no guide gives no guide rows
        table = table[~((table["policy"] == "guide") & table["return"].isna())]
    return table.reset_index(drop=True)


def summarise(table: pd.DataFrame) -> dict[str, float]:
    """The means of a final-evaluation table per policy, ``<policy>_<stat>``
    (:data:`~harness.contract.FINAL_EVAL_STATS`; ``closest_cm`` only on the UR5 env), and
    ``episodes``, the scenarios per policy. A policy absent from the table is absent here."""
    out: dict[str, float] = {}
    if table.empty:
        return out
    for name in FINAL_EVAL_POLICIES:
        rows = table[table["policy"] == name]
        if rows.empty:
            continue
        for stat, column in zip(FINAL_EVAL_STATS, ("reached", "success", "return",
                                                    "closest_cm"), strict=True):
            if column in rows:
                value = float(rows[column].mean())
                if math.isfinite(value):
                    out[f"{name}_{stat}"] = value
    out["episodes"] = float(table.groupby("policy").size().max())
    return out
