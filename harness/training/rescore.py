"""Re-score a finished run from its saved actor (``harness evaluate``).

The run's ``policy_final.pt`` or ``policy_best.pt`` is played on the final-evaluation
scenarios of a seed (the run's own by default), beside the guide alone and the arm at
rest, by the code the run's own final evaluation used (``harness.training.final_eval``):
with the run's seed, its ``final_eval_episodes`` and ``--policy final``, the table is the
run's ``final_eval.parquet`` row for row. The result is recorded on the run: the table as
``evaluate/<label>.parquet`` (and its CSV) and its means as metrics
``evaluate/<label>/<policy>_<stat>``, ``<label>`` = ``<policy>-s<seed>-n<episodes>``.
Works on an imported export as on the store the run was trained in.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd

from harness.contract import EVALUATE_PREFIX
from harness.training.final_eval import final_evaluation, summarise
from harness.training.policy_replay import build_policy, load_actor

if TYPE_CHECKING:
    from mlflow.entities import Run
    from mlflow.tracking import MlflowClient

DEFAULT_EPISODES = 50  # when the run's config has no final evaluation (0)


@dataclass(frozen=True)
class Rescored:
    """One run re-scored: what was played (``label``), the table and its means."""

    run_id: str
    run_name: str
    label: str
    table: pd.DataFrame
    means: dict[str, float]


def rescore(client: MlflowClient, run: Run, which: str = "final", episodes: int | None = None,
            scenarios: int | None = None, record: bool = True) -> Rescored:
    """Play ``run``'s ``which`` actor on ``episodes`` final-evaluation scenarios (default:
    the run's ``final_eval_episodes``) of seed ``scenarios`` (default: the run's seed), the
    guide and the arm at rest beside it; recorded on the run when ``record``.
    :class:`~harness.training.policy_io.PolicyError` when the run has no such actor."""
    config, _meta, snap = load_actor(client, run, which)
    policy = build_policy(config, snap.tensors, snap.obs_dim, snap.act_dim)
    n = episodes or config.final_eval_episodes or DEFAULT_EPISODES
    if scenarios is not None:
        config = config.model_copy(update={"seed": scenarios})
    table = final_evaluation(config, {which: policy}, n)
    means = summarise(table)
    label = f"{which}-s{config.seed}-n{n}"
    if record:
        _record(client, run.info.run_id, label, table, means)
    return Rescored(run.info.run_id, run.info.run_name or "", label, table, means)


def _record(client: MlflowClient, run_id: str, label: str, table: pd.DataFrame,
            means: dict[str, float]) -> None:
    from mlflow.entities import Metric

    ts = int(time.time() * 1000)
    client.log_batch(run_id, metrics=[Metric(f"{EVALUATE_PREFIX}{label}/{name}", value, ts, 0)
                                      for name, value in means.items()])
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / label
        table.to_parquet(base.with_suffix(".parquet"), index=False)
        table.to_csv(base.with_suffix(".csv"), index=False)
        for path in (base.with_suffix(".parquet"), base.with_suffix(".csv")):
            client.log_artifact(run_id, str(path), EVALUATE_PREFIX.rstrip("/"))
