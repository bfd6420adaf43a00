"""One run's MLflow writer: params and tags at start, batched per-episode metrics,
artifacts, the end; a resumed run is checked against what the store already holds."""

from __future__ import annotations

import os
import socket
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager, nullcontext, suppress
from pathlib import Path
from typing import Any

import pandas as pd
import yaml
from mlflow.entities import Metric, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from harness.config import RunConfig
from harness.contract import (
    COMMAND_FILE,
    CONFIG_FILE,
    CONFIG_TAGS,
    RETURN_KEY,
    SUMMARY_PREFIX,
    TAG_CODE_HASH,
    TAG_CONFIG_HASH,
    TAG_GIT_COMMIT,
    TAG_GRID,
    TAG_HEARTBEAT,
    TAG_HOST,
    TAG_KILLED_REASON,
    TAG_PARENT_RUN,
    TAG_PID,
    TAG_PROGRESS,
    TAG_RESUME_MISMATCH,
    TAG_RESUMED,
    TAG_RESUMED_CODE_HASH,
    TAG_RUN_NAME,
    TAG_STUDIES,
    TRACEBACK_FILE,
    resolve_tracking_uri,
)
from harness.store.client import (
    BATCH_LIMIT,
    client,
    ensure_experiment,
    log_params,
    patient_client,
)
from harness.store.commit import git_commit, source_tags
from harness.store.fingerprint import code_hash
from harness.store.runs import end_run
from harness.store.storage import StorageError


class RunTracker:
    """One MLflow run: params and tags at start, batched per-episode metrics, artifacts.

    Metric points are buffered and sent with ``log_batch`` (one call costs about as much
    as a few hundred points). On resume, steps already in the store are not sent again;
    their recomputed ``episode/return`` is compared with the stored one instead, and the
    first that differs is recorded in the ``resume_mismatch`` tag (a resume should
    reproduce the uninterrupted run exactly: docs/grids.md, *Guarantees*).
    """

    def __init__(self, client: MlflowClient, run_id: str, logged_until: int = 0,
                 flush_every_s: float = 10.0, heartbeat_every_s: float = 30.0,
                 stored_returns: dict[int, float] | None = None) -> None:
        self.client = patient_client(client)
        self.run_id = run_id
        self.logged_until = logged_until
        self._stored_returns = stored_returns or {}
        self._pending: list[Metric] = []
        self._flush_every_s = flush_every_s
        self._heartbeat_every_s = heartbeat_every_s
        self._last_flush = self._last_beat = time.time()
        self.log_seconds = 0.0  # wall time spent in MLflow calls (benchmarks report it)
        self.status = "RUNNING"

    @classmethod
    def start(cls, config: RunConfig, experiment: str, *, tracking_uri: str | None = None,
              grid: str | None = None, studies: list[str] | None = None,
              command: str | None = None, resume_run_id: str | None = None,
              extra_tags: dict[str, str] | None = None,
              run_name: str | None = None) -> RunTracker:
        """Create the run (or reopen ``resume_run_id``) and record who is running it.

        ``extra_tags`` (e.g. the population a member trains in) are set either way, except
        ``mlflow.parentRunId``: a run stays nested under the grid run that created it;
        ``run_name`` (default: the config's) names a new run.
        """
        mlflow_client = client(tracking_uri or resolve_tracking_uri())
        t0 = time.time()
        live = [RunTag(TAG_HOST, socket.gethostname()), RunTag(TAG_PID, str(os.getpid())),
                RunTag(TAG_HEARTBEAT, f"{time.time():.1f}")]
        extra = dict(extra_tags or {})
        parent = extra.pop(TAG_PARENT_RUN, None)
        live += [RunTag(k, v) for k, v in extra.items()]
        if resume_run_id is not None:
            history = mlflow_client.get_metric_history(resume_run_id, RETURN_KEY)
            logged = max((m.step for m in history), default=0)
            before = mlflow_client.get_run(resume_run_id).data.tags
            legs = [v for v in before.get(TAG_RESUMED_CODE_HASH, "").split(",") if v]
            legs += [] if code_hash() in legs else [code_hash()]
            mlflow_client.update_run(resume_run_id, status="RUNNING")
            with _killed_on_storage_error(mlflow_client, resume_run_id):
                mlflow_client.log_batch(resume_run_id, tags=live + [
                    RunTag(TAG_RESUMED, "true"), RunTag(TAG_RESUMED_CODE_HASH, ",".join(legs))])
                if TAG_KILLED_REASON in before:
                    mlflow_client.delete_tag(resume_run_id, TAG_KILLED_REASON)  # alive again
            tracker = cls(mlflow_client, resume_run_id, logged_until=logged,
                          stored_returns={m.step: m.value for m in history})
        else:
            exp_id = ensure_experiment(experiment, mlflow_client.tracking_uri)
            tags = {
                **{t: str(getattr(config, t)) for t in CONFIG_TAGS},
                TAG_CONFIG_HASH: config.config_hash(), TAG_GIT_COMMIT: git_commit(),
                TAG_CODE_HASH: code_hash(),
                TAG_RUN_NAME: run_name or config.run_name,
                **source_tags(command),
            }
            if parent:
                tags[TAG_PARENT_RUN] = parent
            if grid:
                tags[TAG_GRID] = grid
            if studies:
                tags[TAG_STUDIES] = ",".join(studies)
            # Who runs it is written with the run itself: a process killed right after the
            # run exists (a pool torn down) leaves a run that mark_orphans can judge, not a
            # RUNNING run with no pid that nothing would ever end.
            tags |= {t.key: t.value for t in live}
            run = mlflow_client.create_run(exp_id, run_name=run_name or config.run_name, tags=tags)
            with _killed_on_storage_error(mlflow_client, run.info.run_id):
                log_params(mlflow_client, run.info.run_id, config.flat_params())
                tracker = cls(mlflow_client, run.info.run_id)
                tracker.log_text(yaml.safe_dump(config.model_dump(), sort_keys=True),
                                 CONFIG_FILE)
                tracker.log_text((command or "") + "\n", COMMAND_FILE)
        tracker.log_seconds += time.time() - t0
        return tracker

    def log_metrics(self, metrics: dict[str, float], step: int) -> None:
        """Buffer metrics for ``step`` (skipped when the store already has that step)."""
        if step <= self.logged_until:
            self._check_replayed(step, metrics.get(RETURN_KEY))
            return
        ts = int(time.time() * 1000)
        self._pending += [Metric(k, float(v), ts, step) for k, v in metrics.items()
                          if v is not None and v == v]  # NaN is left out, not logged
        now = time.time()
        if now - self._last_flush >= self._flush_every_s:
            self.flush()
        if now - self._last_beat >= self._heartbeat_every_s:
            self.heartbeat()

    def _check_replayed(self, step: int, value: float | None) -> None:
        """Compare a recomputed episode's return with the stored one (the first mismatch
        becomes the ``resume_mismatch`` tag; later ones are not compared)."""
        if value is None:  # another call for this step (e.g. its evaluation)
            return
        stored = self._stored_returns.pop(step, None)  # NaN is never stored (log_metrics)
        if stored is None or float(value) == stored:
            return
        self._stored_returns.clear()
        self.set_tags({TAG_RESUME_MISMATCH: f"episode {step}: stored return {stored!r}, "
                       f"recomputed {float(value)!r}; the store keeps the stored values to "
                       f"episode {self.logged_until}, the recomputation's after it"})

    @contextmanager
    def _timed(self) -> Iterator[None]:
        t0 = time.time()
        try:
            yield
        finally:
            self.log_seconds += time.time() - t0

    def flush(self) -> None:
        """Send the buffered metric points."""
        with self._timed():
            sent = max((m.step for m in self._pending), default=0)
            while self._pending:  # dropped from the queue only once the store has them
                chunk = self._pending[:BATCH_LIMIT]
                self.client.log_batch(self.run_id, metrics=chunk)
                self._pending = self._pending[len(chunk):]
            if sent:  # the launcher's progress bar reads this
                self.client.set_tag(self.run_id, TAG_PROGRESS, str(sent))
        self._last_flush = time.time()

    def heartbeat(self) -> None:
        """Tell the launcher this run is alive."""
        with self._timed():
            self.client.set_tag(self.run_id, TAG_HEARTBEAT, f"{time.time():.1f}")
        self._last_beat = time.time()

    def set_tags(self, tags: dict[str, str]) -> None:
        """Set run tags now (e.g. a health verdict, visible while the run goes on)."""
        with self._timed():
            self.client.log_batch(self.run_id, tags=[RunTag(k, v) for k, v in tags.items()])

    def log_text(self, text: str, name: str) -> None:
        """Store ``text`` as the artifact ``name``. A failure's traceback
        (``traceback.txt``) is kept where the store can take it: a store that cannot must
        not keep the failed run from being ended."""
        with self._timed(), (suppress(StorageError) if name == TRACEBACK_FILE
                             else nullcontext()):
            self.client.log_text(self.run_id, text, name)

    def log_table(self, frame: pd.DataFrame, name: str) -> None:
        """Store ``frame`` as a parquet artifact ``name``."""
        with self._timed(), tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            frame.to_parquet(path, index=False)
            self.client.log_artifact(self.run_id, str(path))

    def log_bytes(self, data: bytes, name: str) -> None:
        """Store raw bytes (e.g. a GIF) as the artifact ``name``."""
        with self._timed(), tempfile.TemporaryDirectory() as tmp:
            path = Path(tmp) / name
            path.write_bytes(data)
            self.client.log_artifact(self.run_id, str(path))

    def finish(self, status: str, reason: str | None = None,
               summary: dict[str, Any] | None = None) -> None:
        """Flush, log the summary, and end the run with ``status`` (FINISHED/FAILED/KILLED).

        A run ends FINISHED only with every point and its summary stored. A FAILED or
        KILLED end on a store that refuses writes (disk full) is best effort for the
        points still buffered and the reason tag, and still sets the status (an update in
        place, which such a store may take); a ``StorageError`` from that leaves the run
        RUNNING, an orphan that the next start marks KILLED.
        """
        with suppress(StorageError) if status != "FINISHED" else nullcontext():
            self.flush()
        self._pending = []
        with self._timed():
            if summary:
                ts = int(time.time() * 1000)
                metrics = [Metric(f"{SUMMARY_PREFIX}{k}", float(v), ts, 0)
                           for k, v in summary.items()]
                self.client.log_batch(self.run_id, metrics=metrics)
            if reason:
                end_run(self.client, self.run_id, status, reason)
            else:
                self.client.set_terminated(self.run_id, status=status)
        self.status = status


@contextmanager
def _killed_on_storage_error(mlflow_client: MlflowClient, run_id: str) -> Iterator[None]:
    """A run whose start the store refused (disk full) is ended KILLED, where the store
    can still take that, before the error goes on: none is left RUNNING by a live
    process."""
    try:
        yield
    except StorageError as exc:
        with suppress(MlflowException):
            end_run(mlflow_client, run_id, "KILLED", f"{exc}; a rerun resumes it")
        raise


def read_artifact_text(client: MlflowClient, run_id: str, name: str) -> str:
    """Read a small text artifact back (used by tests and the resume path)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = client.download_artifacts(run_id, name, tmp)
        return Path(path).read_text(encoding="utf-8")

