"""Play a run's saved actor back (``harness replay``): find the run, rebuild its config
and greedy policy, and play it on the run's evaluation scenarios.

The run is named by its id, its name or a config-hash prefix (:func:`find_run`); its
config comes from its ``config.yaml``, its actor from ``policy_<which>.pt``
(``harness.training.policy_io``: plain tensors, read without unpickling code), loaded
into a population of one of the run's algorithm (or stable-baselines3's model, for a
peer); :func:`replay` plays it with ``harness.training.evaluation.Evaluator``, the
evaluation the run logged, so its numbers are the run's ``eval/*``.
"""

from __future__ import annotations

import json
import re
import tempfile
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import torch
import yaml
from pydantic import ValidationError

from harness.config import PEER_PREFIX, RunConfig, error_line
from harness.contract import (
    CONFIG_FILE,
    POLICY_FILES,
    TAG_CONFIG_HASH,
    TAG_RUN_NAME,
    is_grid_run,
    short,
)
from harness.training.evaluation import Evaluator, Policy
from harness.training.policy_io import ActorSnapshot, PolicyError, decode, learner_policy

if TYPE_CHECKING:
    from mlflow.entities import Run
    from mlflow.tracking import MlflowClient


def build_policy(config: RunConfig, tensors: dict[str, torch.Tensor], obs_dim: int,
                 act_dim: int, device: str = "cpu") -> Policy:
    """The greedy policy of ``tensors`` for ``config`` (clamped to [-1, 1], as in training):
    a stable-baselines3 peer's (``peers.peer_policy``) or one of ours
    (``policy_io.learner_policy``)."""
    if config.algo.startswith(PEER_PREFIX):
        from harness.training.peers import peer_policy

        return peer_policy(config, tensors)
    return learner_policy(config, tensors, obs_dim, act_dim, device)


# -- the store side: which run, its config and policy --------------------------------------
_REF = re.compile(r"[A-Za-z0-9_.,=+-]{1,250}")
_RUN_ID = re.compile(r"[0-9a-f]{32}")
_HASH_PREFIX = re.compile(r"[0-9a-f]{1,12}")
_RUN_ID_PREFIX = re.compile(r"[0-9a-f]{8,31}")


def find_run(client: MlflowClient, ref: str, experiment: str | None = None) -> Run:
    """The one training run that ``ref`` names: its run id or a prefix of it of 8
    characters or more (the form reports and summaries print), its name or a prefix of
    its config hash (in ``experiment`` only, when given); else :class:`PolicyError`.

    ``harness_cli.lookup.resolve_run`` answers the same from a local sqlite store without
    MLflow (the CLI's fast refusals): a change of these rules is a change of both."""
    from mlflow.exceptions import MlflowException

    if not _REF.fullmatch(ref):
        raise PolicyError(f"run {short(ref)}: not a run id, run name or config-hash prefix")
    if experiment is not None:
        exp = client.get_experiment_by_name(experiment)
        if exp is None:
            raise PolicyError(f"--experiment {short(experiment)}: no such experiment")
        names = {exp.experiment_id: exp.name}
    else:
        names = {e.experiment_id: e.name for e in client.search_experiments()}
    ids = list(names)
    if _RUN_ID.fullmatch(ref):
        try:
            run = client.get_run(ref)
        except MlflowException:
            run = None
        if run is not None and run.info.experiment_id in ids:
            return run
    queries = [f"tags.`{TAG_RUN_NAME}` = '{ref}'"]
    if _HASH_PREFIX.fullmatch(ref):
        queries.append(f"tags.`{TAG_CONFIG_HASH}` LIKE '{ref}%'")
    found: dict[str, Run] = {}
    for query in queries:
        for run in client.search_runs(ids, filter_string=query, max_results=50):
            if not is_grid_run(run.data.tags):
                found[run.info.run_id] = run
    if _RUN_ID_PREFIX.fullmatch(ref):  # the 8-character ids the report and summaries print
        from harness.contract import iter_runs

        for exp_id in ids:
            found |= {r.info.run_id: r for r in iter_runs(client, exp_id)
                      if r.info.run_id.startswith(ref)}
    if not found:
        raise PolicyError(f"run {short(ref)}: no training run has this id (or id prefix), "
                          "name or config-hash prefix")
    if len(found) > 1:  # sorted: the words of harness_cli.lookup's refusal, run for run
        named = sorted((names.get(r.info.experiment_id, "?"), r.info.run_name or "",
                        r.info.run_id) for r in found.values())
        which = ", ".join(f"{i[:8]} ({n} in {e})" for e, n, i in named)
        raise PolicyError(f"run {short(ref)}: ambiguous, {len(found)} runs match ({which}); "
                          "give a run id, a longer prefix or --experiment")
    return next(iter(found.values()))


@dataclass(frozen=True)
class SavedPolicy:
    """A run's saved policy, its config (rebuilt from ``config.yaml``) and description."""

    run: Run
    config: RunConfig
    meta: dict[str, Any]
    policy: Policy


def load_policy(client: MlflowClient, run: Run, which: str = "final",
                device: str = "cpu") -> SavedPolicy:
    """Load ``policy_<which>.pt`` of ``run`` (``which``: ``final`` or ``best``)."""
    config, meta, snap = load_actor(client, run, which)
    try:
        policy = build_policy(config, snap.tensors, snap.obs_dim, snap.act_dim, device=device)
    except PolicyError as exc:
        raise PolicyError(f"run {run.info.run_id} ({run.info.run_name}): "
                          f"{POLICY_FILES[which][0]}: {exc}") from None
    return SavedPolicy(run, config, meta, policy)


def load_actor(client: MlflowClient, run: Run, which: str = "final"
               ) -> tuple[RunConfig, dict[str, Any], ActorSnapshot]:
    """The config (from ``config.yaml``), the description and the saved actor of ``run``'s
    ``policy_<which>.pt``, read without unpickling code; else :class:`PolicyError`."""
    pt, meta_name = POLICY_FILES[which]
    have = {a.path for a in client.list_artifacts(run.info.run_id)}
    label = f"run {run.info.run_id} ({run.info.run_name})"
    if pt not in have or meta_name not in have:
        hint = ("it was recorded before policies were saved" if not have & {
            p for pair in POLICY_FILES.values() for p in pair} else "it did not get that far")
        raise PolicyError(f"{label} has no saved {which} policy ({pt}): {hint}")
    with tempfile.TemporaryDirectory() as tmp:
        def read(name: str) -> bytes:
            return Path(client.download_artifacts(run.info.run_id, name, tmp)).read_bytes()
        data, meta_text, config_text = read(pt), read(meta_name), read(CONFIG_FILE)
    try:
        config = RunConfig(**yaml.safe_load(config_text))
    except ValidationError as exc:
        raise PolicyError(f"{label}: its {CONFIG_FILE} is not a config of this code: "
                          f"{error_line(exc)}") from None
    try:
        meta = json.loads(meta_text)
        dims = int(meta["obs_dim"]), int(meta["act_dim"])
    except (ValueError, KeyError, TypeError):
        raise PolicyError(f"{label}: {meta_name} cannot be read") from None
    try:
        tensors = decode(data)
    except PolicyError as exc:
        raise PolicyError(f"{label}: {pt}: {exc}") from None
    return config, meta, ActorSnapshot(tensors, *dims)


def replay(saved: SavedPolicy, episodes: int | None = None, seed: int | None = None
           ) -> tuple[list[dict[str, float]], dict[str, float]]:
    """Greedy episodes of ``saved`` on its run's evaluation scenarios: one row per episode
    (return, reached, collided, steps, success) and their means (``return``,
    ``reached_rate``, ``success_rate`` as an evaluation logs them; ``collided_rate``,
    ``steps``).

    ``episodes`` defaults to the run's ``eval_episodes`` and ``seed`` (whose evaluation
    scenarios are played) to the run's seed: then the means are the run's ``eval/*`` at
    the evaluation the policy came from.
    """
    config = saved.config
    if seed is not None:
        config = config.model_copy(update={"seed": seed})
    evaluator = Evaluator([config])
    try:
        played = evaluator.play(saved.policy, [0], episodes)[0]
    finally:
        evaluator.close()
    extra = {"collided_rate": float(np.mean([r["collided"] for r in played.rows])),
             "steps": float(np.mean([r["steps"] for r in played.rows]))}
    return played.rows, {**played.means, **extra}
