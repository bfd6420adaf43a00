"""MLflow → tidy data (the only reader of MLflow; contract: ``docs/mlflow_schema.md``).

:func:`fetch_grid` lists every run of an experiment, keeps the latest FINISHED run per
(algo, strategy, reward, seed, extra axes: the ``axis.<name>`` tags; given the grid, per
config hash, with studies and axes from the grid), and loads its
per-episode curve (``episodes.parquet``, else the ``episode/*`` metric history) and its
greedy evaluations (``eval.parquet``, else the ``eval/*`` metric history). Curves of
FINISHED runs are cached on disk as parquet, keyed by run id + end time + status, so a
second report of a grid is fast.
"""

from __future__ import annotations

import tempfile
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

import pandas as pd
from mlflow.artifacts import download_artifacts
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from harness.contract import (  # the names the writer uses
    AXIS_TAG_PREFIX,
    EPISODE_METRIC_NAMES,
    EPISODES_TABLE,
    EVAL_COLUMNS,
    EVAL_PREFIX,
    EVAL_TABLE,
    FINAL_EVAL_TABLE,
    LEARNER_COLUMNS,
    TAG_ALGO,
    TAG_CONFIG_HASH,
    TAG_FAILURE_REASON,
    TAG_GIT_COMMIT,
    TAG_GRID,
    TAG_HEALTH,
    TAG_HEALTH_RULES,
    TAG_HEARTBEAT,
    TAG_HOST,
    TAG_POPULATION_SIZE,
    TAG_PROFILE,
    TAG_RESUME_MISMATCH,
    TAG_RESUMED,
    TAG_REWARD,
    TAG_RUN_NAME,
    TAG_SEED,
    TAG_STRATEGY,
    TAG_STUDIES,
    code_label,
    iter_runs,
)
from harness.store.patient import patient

if TYPE_CHECKING:
    from reports.expected import Expected

CONFIG_KEYS = ("algo", "strategy", "reward")
#: the per-episode columns a report reads (the learner's: the health page's)
EPISODE_COLUMNS = ("episode", "return", "success", "reached", "collided", "d_target",
                   "rate", "explore", "loss_actor", "loss_critic", *LEARNER_COLUMNS)
#: metric key → column, for the fallback when an artifact is missing
EPISODE_METRICS = {name: c for c, name in EPISODE_METRIC_NAMES.items() if c in EPISODE_COLUMNS}
EVAL_METRICS = {f"{EVAL_PREFIX}{c}": c for c in EVAL_COLUMNS[1:]}
RUN_COLUMNS = ("run_id", "run_name", "algo", "strategy", "reward", "seed", "status",
               "failure_reason", "profile", "git_commit", "code_hash", "grid", "start_time",
               "end_time", "heartbeat", "artifact_uri", "health", "health_rules",
               "config_hash", "host", "population_size", "resumed", "resume_mismatch",
               "source", "note")


@dataclass
class GridData:
    """Everything a report needs from MLflow.

    ``runs``: one row per MLflow run of the experiment (columns :data:`RUN_COLUMNS`);
    ``note`` is empty for the runs aggregated and says why a run is left out otherwise.
    ``health``/``health_rules`` are the run's health tags (empty when not recorded).
    ``episodes`` / ``evals``: run id → per-episode / per-evaluation frame, for the runs
    aggregated only. ``finals``: run id → the run's final evaluation (one row per policy
    and scenario, ``final_eval.parquet``), for the aggregated runs that have one (runs
    recorded before it have none). ``params``: run id → the run's MLflow params."""

    experiment: str
    runs: pd.DataFrame
    episodes: dict[str, pd.DataFrame] = field(default_factory=dict)
    evals: dict[str, pd.DataFrame] = field(default_factory=dict)
    params: dict[str, dict[str, str]] = field(default_factory=dict)
    finals: dict[str, pd.DataFrame] = field(default_factory=dict)

    @property
    def used(self) -> pd.DataFrame:
        """The runs aggregated (FINISHED, tagged, latest of their configuration+seed)."""
        return self.runs[self.runs["note"] == ""]

    @property
    def excluded(self) -> pd.DataFrame:
        """The runs left out, with the reason in ``note``."""
        return self.runs[self.runs["note"] != ""]


def _utc(unix: str) -> str:
    try:
        t = float(unix)
    except ValueError:
        return ""
    return datetime.fromtimestamp(t, tz=UTC).strftime("%Y-%m-%d %H:%M:%S UTC") if t else ""


def tag_columns(tags: dict[str, str]) -> dict[str, str]:
    """The run's ``studies`` tag and its ``axis.<name>`` tags (``docs/grids.md``): the
    columns a run table has beside :data:`RUN_COLUMNS` (an axis absent from a run, e.g.
    one that does not apply to its algorithm, is ``""`` there)."""
    return {"studies": tags.get(TAG_STUDIES, ""),
            **{k: v for k, v in sorted(tags.items()) if k.startswith(AXIS_TAG_PREFIX)}}


def _count(text: str) -> int:
    """A positive count tag (``population_size``); 1 when absent or not a number."""
    return int(text) if text.isdigit() and int(text) > 0 else 1


def _run_row(run) -> dict:
    tags = run.data.tags
    info = run.info
    seed = tags.get(TAG_SEED, "")
    return {
        "run_id": info.run_id,
        "run_name": tags.get(TAG_RUN_NAME, info.run_name or ""),
        "algo": tags.get(TAG_ALGO, ""),
        "strategy": tags.get(TAG_STRATEGY, ""),
        "reward": tags.get(TAG_REWARD, ""),
        "seed": int(seed) if seed.lstrip("-").isdigit() else -1,
        "status": info.status,
        "failure_reason": tags.get(TAG_FAILURE_REASON, ""),
        "profile": tags.get(TAG_PROFILE, ""),
        "git_commit": tags.get(TAG_GIT_COMMIT, ""),
        "code_hash": code_label(tags),
        "grid": tags.get(TAG_GRID, ""),
        "start_time": int(info.start_time or 0),
        "end_time": int(info.end_time or 0),
        "heartbeat": _utc(tags.get(TAG_HEARTBEAT, "")),
        "artifact_uri": info.artifact_uri or "",
        "health": tags.get(TAG_HEALTH, ""),
        "health_rules": tags.get(TAG_HEALTH_RULES, ""),
        "config_hash": tags.get(TAG_CONFIG_HASH, ""),
        "host": tags.get(TAG_HOST, ""),
        "population_size": _count(tags.get(TAG_POPULATION_SIZE, "")),
        "resumed": tags.get(TAG_RESUMED, "") == "true",
        "resume_mismatch": tags.get(TAG_RESUME_MISMATCH, ""),
        "source": "",
        "note": "",
        **tag_columns(tags),
    }


def list_runs(client: MlflowClient, experiment: str,
              params: dict[str, dict[str, str]] | None = None,
              expected: Sequence[Expected] | None = None) -> pd.DataFrame:
    """All runs of ``experiment`` (every status) as a frame sorted by configuration,
    seed and start time, with ``note`` set for those that will not be aggregated.
    ``params``, when given, receives each run's MLflow params by run id.

    ``expected`` (a grid's configurations, :func:`reports.expected.expected_runs`)
    makes the grid the authority on what a run is: a run whose config hash the grid
    expands to takes its ``studies`` and ``axis.<name>`` columns from the grid, not from
    the tags written when it ran (so a run that an earlier grid made and this one reuses
    is counted in this grid's studies, with the axes at their values); other runs keep
    their tags.

    Raises ``ValueError`` when the experiment does not exist."""
    exp = client.get_experiment_by_name(experiment)
    if exp is None:
        raise ValueError(f"no MLflow experiment named {experiment!r}")
    rows: list[dict] = []
    for run in iter_runs(client, exp.experiment_id):
        rows.append(_run_row(run))
        if params is not None:
            params[run.info.run_id] = dict(run.data.params)
    if expected is not None:
        _label_from_grid(rows, expected)
    tagged = ["studies", *sorted({k for r in rows for k in r if k.startswith(AXIS_TAG_PREFIX)})]
    runs = pd.DataFrame(rows, columns=[*RUN_COLUMNS, *tagged]).fillna(dict.fromkeys(tagged, ""))
    if runs.empty:
        return runs
    runs = runs.sort_values(["algo", "strategy", "reward", "seed", "start_time", "run_id"],
                            kind="mergesort").reset_index(drop=True)
    untagged = (runs[list(CONFIG_KEYS)] == "").any(axis=1) | (runs["seed"] < 0)
    runs.loc[untagged, "note"] = "missing algo/strategy/reward/seed tags"
    unfinished = ~untagged & (runs["status"] != "FINISHED")
    runs.loc[unfinished, "note"] = "status " + runs.loc[unfinished, "status"]
    alive = unfinished & (runs["status"] == "RUNNING") & (runs["heartbeat"] != "")
    runs.loc[alive, "note"] += ", last heartbeat " + runs.loc[alive, "heartbeat"]
    key = [*CONFIG_KEYS, "seed", *tagged[1:]]  # each value of an extra axis counts
    ok = runs[runs["note"] == ""].sort_values(["end_time", "start_time", "run_id"],
                                              kind="mergesort")
    dup = ok.duplicated(key, keep="last")
    runs.loc[dup[dup].index, "note"] = "superseded by a later FINISHED run"
    return runs


def _label_from_grid(rows: list[dict], expected: Sequence[Expected]) -> None:
    """Set each row's ``studies`` and ``axis.<name>`` from the grid (by config hash)."""
    by_hash = {e.config_hash: e for e in expected}
    axes = {AXIS_TAG_PREFIX + name for e in expected for name, _ in e.axis_values}
    for row in rows:
        spec = by_hash.get(row["config_hash"])
        if spec is None:
            continue
        for col in [c for c in row if c.startswith(AXIS_TAG_PREFIX)]:
            del row[col]
        row.update(dict.fromkeys(axes, ""))
        row["studies"] = ",".join(spec.studies)
        row.update({AXIS_TAG_PREFIX + name: value for name, value in spec.axis_values})


def _read_artifact(client: MlflowClient, artifact_uri: str, name: str
                   ) -> pd.DataFrame | None:
    # by URI: ~5x faster than client.download_artifacts (no run look-up per file)
    with tempfile.TemporaryDirectory() as tmp:
        try:
            path = download_artifacts(artifact_uri=f"{artifact_uri.rstrip('/')}/{name}",
                                      dst_path=tmp, tracking_uri=client.tracking_uri)
        except (MlflowException, OSError):
            return None
        return pd.read_parquet(path)


def _from_history(client: MlflowClient, run_id: str, keys: dict[str, str]) -> pd.DataFrame:
    cols: dict[str, pd.Series] = {}
    for key, col in keys.items():
        hist = client.get_metric_history(run_id, key)
        if hist:
            s = pd.Series({int(m.step): float(m.value) for m in hist}, dtype=float)
            cols[col] = s
    if not cols:
        return pd.DataFrame(columns=["episode", *keys.values()])
    df = pd.DataFrame(cols).sort_index()
    df.index.name = "episode"
    return df.reset_index()


def _tidy(df: pd.DataFrame, columns: tuple[str, ...]) -> pd.DataFrame:
    out = pd.DataFrame({c: (df[c].astype(float) if c in df else float("nan"))
                        for c in columns[1:]})
    out.insert(0, "episode", df["episode"].astype(int).to_numpy() if "episode" in df
               else range(1, len(df) + 1))
    return out.sort_values("episode", kind="mergesort").reset_index(drop=True)


def fetch_run(client: MlflowClient, run_id: str, artifact_uri: str | None = None
              ) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    """Per-episode and per-evaluation frames of one run, straight from MLflow.

    Returns ``(episodes, evals, source)``; ``source`` is ``artifact`` or ``history``
    (the ``episode/*`` metric history, used when ``episodes.parquet`` is missing).
    ``artifact_uri`` (the run's, looked up when None) saves a query."""
    if artifact_uri is None:
        artifact_uri = client.get_run(run_id).info.artifact_uri
    eps = _read_artifact(client, artifact_uri, EPISODES_TABLE)
    source = "artifact"
    if eps is None:
        eps = _from_history(client, run_id, EPISODE_METRICS)
        source = "history"
    evs = _read_artifact(client, artifact_uri, EVAL_TABLE)
    if evs is None:
        evs = _from_history(client, run_id, EVAL_METRICS)
    return _tidy(eps, EPISODE_COLUMNS), _tidy(evs, EVAL_COLUMNS), source


def _cached_run(client: MlflowClient, row: pd.Series, cache_dir: Path | None
                ) -> tuple[pd.DataFrame, pd.DataFrame, str]:
    if cache_dir is None:
        return fetch_run(client, row["run_id"], row["artifact_uri"])
    stem = f"{row['run_id']}-{row['end_time']}-{row['status']}"
    p_eps, p_ev = cache_dir / f"{stem}.episodes.parquet", cache_dir / f"{stem}.eval.parquet"
    if p_eps.exists() and p_ev.exists():
        eps = pd.read_parquet(p_eps)
        if set(EPISODE_COLUMNS) <= set(eps.columns):  # else: cached by an older report
            src = str(eps["_source"].iloc[0])
            return eps.drop(columns="_source"), pd.read_parquet(p_ev), src
    eps, evs, src = fetch_run(client, row["run_id"], row["artifact_uri"])
    if len(eps):  # an empty curve is not cached: it may be filled in later
        cache_dir.mkdir(parents=True, exist_ok=True)
        for path, df in ((p_ev, evs), (p_eps, eps.assign(_source=src))):
            tmp = path.with_suffix(".tmp")
            df.to_parquet(tmp, index=False)
            tmp.replace(path)  # episodes last: its presence marks a complete entry
    return eps, evs, src


def fetch_grid(experiment: str, tracking_uri: str, cache_dir: Path | None = None,
               *, workers: int = 4, expected: Sequence[Expected] | None = None
               ) -> GridData:
    """Fetch an experiment's runs and the curves of the runs to aggregate.

    ``cache_dir`` (None: no cache) holds one parquet set per FINISHED run. A FINISHED
    run with no episodes at all is left out with a note. ``expected``: see
    :func:`list_runs`."""
    client = patient(MlflowClient(tracking_uri=tracking_uri))  # waits out a locked store
    params: dict[str, dict[str, str]] = {}
    runs = list_runs(client, experiment, params, expected)
    data = GridData(experiment=experiment, runs=runs, params=params)
    if runs.empty:
        return data
    todo = [row for _, row in runs[runs["note"] == ""].iterrows()]
    with ThreadPoolExecutor(max_workers=max(1, workers)) as pool:
        results = list(pool.map(lambda row: _cached_run(client, row, cache_dir), todo))
        finals = list(pool.map(lambda row: _read_artifact(client, row["artifact_uri"],
                                                          FINAL_EVAL_TABLE), todo))
    for row, (eps, evs, src), final in zip(todo, results, finals, strict=True):
        runs.loc[runs["run_id"] == row["run_id"], "source"] = src
        if eps.empty:
            runs.loc[runs["run_id"] == row["run_id"], "note"] = "no episodes recorded"
            continue
        data.episodes[row["run_id"]] = eps
        data.evals[row["run_id"]] = evs
        if final is not None and not final.empty:
            data.finals[row["run_id"]] = final
    return data
