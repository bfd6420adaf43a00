"""What the MLflow UI shows of a run at a glance: its key numbers and a short description.

MLflow's runs table and chart view list metrics alphabetically, and a grid's members are
folded under their parent run, whose row would be empty. So a member run gets, when it
ends, the numbers a reader looks for first under :data:`~harness.contract.KEY_PREFIX`
(``a_summary/``, which sorts before ``episode/`` and ``eval/``) and a Markdown
description (``mlflow.note.content``, the run page's *Description*); the parent run of a
``harness grid`` gets the same for the grid: how many runs, finished, failed, unhealthy,
their mean success and return. None of this is read by the report, and none of it is
part of a config hash (tags and metrics only).

MLflow's runs table shows no metric or tag column until one is picked by hand; the links
``harness ui`` prints open a *shared view* (:func:`shared_view`: an experiment tag
``mlflow.sharedViewState.<key>`` holding the columns, and ``viewStateShareKey=<key>`` in
the URL) with the key numbers and the configuration's tags as columns.
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from harness.contract import (
    EVAL_RETURN_KEY,
    KEY_PREFIX,
    SHARED_VIEW_PREFIX,
    SUMMARY_PREFIX,
    SUMMARY_RETURN,
    SUMMARY_SUCCESS,
    TAG_ALGO,
    TAG_HEALTH,
    TAG_NOTE,
    TAG_REWARD,
    TAG_SEED,
    TAG_STRATEGY,
    UNHEALTHY,
)

if TYPE_CHECKING:
    from mlflow.entities import Experiment
    from mlflow.tracking import MlflowClient

    from harness.config import RunConfig


def _mean(values: Sequence[float]) -> float:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else math.nan


def member_summary(rows: Sequence[dict[str, float]], evals: Sequence[dict[str, float]],
                   health: str) -> dict[str, float]:
    """A member's key numbers (``a_summary/<name>``; NaN ones are not logged): the last
    greedy evaluation's return and success rate, the best evaluation return, the training
    success rate and mean return, and 1 if it is unhealthy (docs/health.md) else 0."""
    last = evals[-1] if evals else {}
    return {"eval_return": last.get("return", math.nan),
            "eval_success_rate": last.get("success_rate", math.nan),
            "best_eval_return": max((e["return"] for e in evals
                                     if math.isfinite(e["return"])), default=math.nan),
            "train_success_rate": _mean([r["success"] for r in rows]),
            "train_return": _mean([r["return"] for r in rows]),
            "unhealthy": float(health == UNHEALTHY)}


def _num(value: float, digits: int = 2) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def _pct(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{100 * value:.1f} %"


def member_note(config: RunConfig, status: str, reason: str, episodes: int,
                key: dict[str, float], health_rules: str) -> str:
    """The run page's description: what the run is, how it ended, its key numbers."""
    head = (f"**{config.run_name}**: {config.algo}, strategy `{config.strategy}`, reward "
            f"`{config.reward}`, seed {config.seed}, profile `{config.profile}` "
            f"(config hash `{config.config_hash()}`).")
    end = f"{status} at episode {episodes} of {config.episodes}"
    end += f" ({reason})." if reason else "."
    numbers = (f"Greedy evaluation at the end: return {_num(key['eval_return'])}, success "
               f"{_pct(key['eval_success_rate'])} (best return "
               f"{_num(key['best_eval_return'])}). Training: success "
               f"{_pct(key['train_success_rate'])}, mean return {_num(key['train_return'])}.")
    health = ("Health: **unhealthy** (" + health_rules + ", see `health.md`)."
              if key["unhealthy"] else "Health: healthy.")
    # the run name: a form ``harness replay`` accepts (as do an 8+ character prefix of
    # the run id and a config-hash prefix), not a placeholder to fill in
    replay = (f"Replay its saved actor: `harness replay {config.run_name} [--policy best]` "
              "(docs/training.md).")
    return "\n\n".join([head, end + " " + numbers, health, replay]) + "\n"


# -- a grid's parent run ---------------------------------------------------------------------
def grid_summary(client: MlflowClient, run_ids: Sequence[str]
                 ) -> tuple[dict[str, float], str]:
    """The key numbers (``a_summary/<name>``) and Markdown description of a grid's parent
    run, from its member runs ``run_ids``: counts by status, unhealthy runs, and the
    mean training success rate, mean return and last greedy return of the FINISHED ones,
    overall and per algorithm and strategy."""
    runs = [client.get_run(i) for i in dict.fromkeys(i for i in run_ids if i)]
    groups: dict[str, list] = {}
    for run in runs:
        tags = run.data.tags
        name = f"{tags.get(TAG_ALGO, '?')} {tags.get(TAG_STRATEGY, '?')}"
        groups.setdefault(name, []).append(run)

    def numbers(members: list) -> dict[str, float]:
        done = [r for r in members if r.info.status == "FINISHED"]
        metric = lambda r, k: r.data.metrics.get(k, math.nan)  # noqa: E731
        # Named as the members' key numbers where the meaning is theirs (their mean).
        return {"runs": float(len(members)), "finished": float(len(done)),
                "failed": float(sum(r.info.status == "FAILED" for r in members)),
                "unhealthy": float(sum(r.data.tags.get(TAG_HEALTH) == UNHEALTHY
                                       for r in members)),
                "train_success_rate": _mean([metric(r, SUMMARY_PREFIX + SUMMARY_SUCCESS)
                                             for r in done]),
                "train_return": _mean([metric(r, SUMMARY_PREFIX + SUMMARY_RETURN)
                                       for r in done]),
                "eval_return": _mean([metric(r, EVAL_RETURN_KEY) for r in done])}

    total = numbers(runs)
    lines = [f"**{int(total['runs'])} runs**: {int(total['finished'])} finished, "
             f"{int(total['failed'])} failed, {int(total['unhealthy'])} unhealthy; finished "
             f"runs' training success {_pct(total['train_success_rate'])}, mean return "
             f"{_num(total['train_return'])}, last greedy return "
             f"{_num(total['eval_return'])}.", "",
             "| algo strategy | runs | finished | unhealthy | success | mean return | "
             "greedy return |", "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, members in sorted(groups.items()):
        g = numbers(members)
        lines.append(f"| {name} | {int(g['runs'])} | {int(g['finished'])} | "
                     f"{int(g['unhealthy'])} | {_pct(g['train_success_rate'])} | "
                     f"{_num(g['train_return'])} | {_num(g['eval_return'])} |")
    return {k: v for k, v in total.items() if math.isfinite(v)}, "\n".join(lines) + "\n"


def log_grid_summary(client: MlflowClient, parent_run_id: str, run_ids: Sequence[str]) -> None:
    """Write :func:`grid_summary` onto the grid's parent run (metrics at step 0, the
    description as ``mlflow.note.content``)."""
    import time

    from mlflow.entities import Metric, RunTag

    metrics, note = grid_summary(client, run_ids)
    ts = int(time.time() * 1000)
    client.log_batch(parent_run_id,
                     metrics=[Metric(KEY_PREFIX + k, v, ts, 0) for k, v in metrics.items()],
                     tags=[RunTag(TAG_NOTE, note)])


# -- the runs table's columns ------------------------------------------------------------
SHARED_VIEW_KEY = "harness"
#: the columns of the shared view: the configuration's tags, then the key numbers of
#: members and grid runs alike
VIEW_COLUMNS = (
    *(f"tags.`{t}`" for t in (TAG_ALGO, TAG_STRATEGY, TAG_REWARD, TAG_SEED, TAG_HEALTH)),
    *(f"metrics.`{KEY_PREFIX}{m}`" for m in (
        "eval_return", "best_eval_return", "eval_success_rate", "train_success_rate",
        "train_return", "unhealthy", "runs", "finished", "failed")))


def shared_view(client: MlflowClient, experiment: Experiment) -> str:
    """The URL query that opens ``experiment``'s runs table on the harness's columns
    (``&viewStateShareKey=harness``), its shared-view tag written first when missing or
    stale (checked in headless Chromium against MLflow 3.18, docs/mlflow_schema.md)."""
    state = json.dumps({"selectedColumns": list(VIEW_COLUMNS)}, separators=(",", ":"))
    tag = SHARED_VIEW_PREFIX + SHARED_VIEW_KEY
    if experiment.tags.get(tag) != state:
        client.set_experiment_tag(experiment.experiment_id, tag, state)
    return f"&viewStateShareKey={SHARED_VIEW_KEY}"
