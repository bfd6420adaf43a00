"""The one MLflow writer: where runs are stored, how a run is started, logged and ended.

The layout a run leaves behind is the contract documented in ``docs/mlflow_schema.md``.
Everything goes through :class:`mlflow.tracking.MlflowClient` (no fluent global state),
so several runs can live in one process and a run can be resumed by id.

Longer than 300 lines because it still holds the store's client, experiments, run
listing, liveness, the commit and RunTracker; issue 25 splits it into modules of
harness/store/.
"""

from __future__ import annotations

import os
import socket
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast
from urllib.parse import unquote, urlparse

import pandas as pd
import yaml
from mlflow.entities import Metric, Param, RunTag
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from harness.config import RunConfig
from harness.contract import (
    COMMAND_FILE,
    CONFIG_FILE,
    EXPERIMENT_KIND,
    TAG_CODE_HASH,
    TAG_CONFIG_HASH,
    TAG_EXPERIMENT_KIND,
    TAG_PARENT_RUN,
    TAG_RESUME_MISMATCH,
    TAG_RESUMED_CODE_HASH,
    TAG_RUN_KIND,
    experiment_dir,
    iter_runs,
    resolve_tracking_uri,
)
from harness.grids.ownership import store_lock
from harness.store.fingerprint import code_hash
from harness.store.patient import patient

_BATCH_LIMIT = 900  # MLflow accepts at most 1000 metrics per log_batch call
RETURN_KEY = "episode/return"  # its steps are the episodes a run has logged


def _sqlite_path(uri: str) -> Path | None:
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


_OPENED: set[str] = set()  # URIs whose store this process has opened (and so migrated)


class StoreError(ValueError):
    """A local store that cannot be opened (half-created by an older version, damaged)."""


def client(tracking_uri: str | None = None) -> MlflowClient:
    """An MLflow client whose calls wait out a locked sqlite store
    (:func:`harness.store.patient.retry_locked`); the first open of a local sqlite store in this
    process is made under ``ownership.store_lock``, so two processes never race in MLflow's
    schema migration of a fresh database (``duplicate column name``), and a fresh one is
    built whole beside its place first (:func:`_create_store`)."""
    uri = tracking_uri or resolve_tracking_uri()
    db = _sqlite_path(uri)
    if db is None or uri in _OPENED:
        return _patient(MlflowClient(uri))
    with store_lock(db):
        if not db.exists():
            _create_store(db)
        try:  # builds (and if need be migrates) the store, cached per URI
            out = MlflowClient(uri)
            out.get_experiment("0")
        except Exception as exc:  # noqa: BLE001 (whatever sqlalchemy or MLflow raise)
            first = f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
            raise StoreError(
                f"store {db} cannot be opened ({first}); it is half-created (a process was "
                f"killed while an older version created it) or damaged: if it holds no runs "
                f"you need, move it aside and rerun (mv {db} {db}.broken)") from None
    _OPENED.add(uri)
    return _patient(out)


def _create_store(db: Path) -> None:
    """Create and migrate a fresh sqlite store in a temporary file beside ``db``, then
    rename it into place: a process killed meanwhile leaves no store, only a temporary
    file that the next creation (under the same lock) removes.

    Its ``Default`` experiment keeps its artifacts under the store's folder
    (``artifacts/Default``), not in ``./mlruns`` of whatever folder the command ran in.
    """
    from mlflow.store.tracking.sqlalchemy_store import SqlAlchemyStore

    for stale in db.parent.glob(f"{db.name}.creating-*"):  # an earlier creation, killed
        stale.unlink(missing_ok=True)
    tmp = db.with_name(f"{db.name}.creating-{os.getpid()}")
    root = experiment_dir(db.parent / "artifacts", "Default").as_uri()
    store = SqlAlchemyStore(f"sqlite:///{tmp}", root)
    store.engine.dispose()
    os.replace(tmp, db)


def _patient(mlflow_client: MlflowClient) -> MlflowClient:
    # Every call waits out a locked sqlite store (harness/store/patient.py); the wrapper has
    # the client's methods, so callers keep treating it as one.
    return cast(MlflowClient, patient(mlflow_client))


def store_exists(tracking_uri: str | None = None) -> bool:
    """False only for a local sqlite store whose file is not there yet."""
    path = _sqlite_path(tracking_uri or resolve_tracking_uri())
    return path is None or path.exists()


def ensure_experiment(name: str, tracking_uri: str | None = None) -> str:
    """Create (if needed) the store and the experiment ``name``; return its id.

    Call this in the driver before any worker starts: sqlite races in its schema
    migration when several processes open a fresh database at once (the first open is
    made under a file lock, see :func:`client`).
    The experiment is tagged as a model-training one (``mlflow.experimentKind``), so
    MLflow 3's UI opens it on the runs table rather than its GenAI (traces) page.
    """
    uri = tracking_uri or resolve_tracking_uri()
    db = _sqlite_path(uri)
    mlflow_client = client(uri)
    exp = mlflow_client.get_experiment_by_name(name)
    if exp is not None:
        _check_artifacts_inside(exp.name, exp.artifact_location, db)
        if TAG_EXPERIMENT_KIND not in exp.tags:  # created before the tag was set
            mlflow_client.set_experiment_tag(exp.experiment_id, TAG_EXPERIMENT_KIND,
                                             EXPERIMENT_KIND)
        return exp.experiment_id
    location = None
    if db is not None:
        location = experiment_dir(db.parent / "artifacts", name).as_uri()
    try:
        return mlflow_client.create_experiment(
            name, artifact_location=location, tags={TAG_EXPERIMENT_KIND: EXPERIMENT_KIND})
    except MlflowException:  # created meanwhile by another process
        exp = mlflow_client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


def _check_artifacts_inside(name: str, location: str, db: Path | None) -> None:
    """Refuse an experiment of a local store whose artifacts live outside its folder
    (``Default`` of a store created before :func:`_create_store`: ``./mlruns/0``)."""
    if db is None or not location.startswith("file:"):
        return
    where = Path(unquote(urlparse(location).path)).resolve()
    if not where.is_relative_to(db.parent.resolve()):
        raise StoreError(f"experiment {name!r} of {db} keeps its artifacts in {where}, outside "
                         f"{db.parent} (a store made by an older version): use another "
                         "--experiment name")


@dataclass(frozen=True)
class RunInfoLite:
    """What the launcher needs to know of an existing run."""

    run_id: str
    status: str
    run_name: str
    start_time: int
    tags: dict[str, str] = field(default_factory=dict)


def existing_runs(experiment: str, tracking_uri: str | None = None,
                  grid_runs: bool = False) -> dict[str, list[RunInfoLite]]:
    """All runs of ``experiment`` keyed by their ``config_hash`` tag, and the parent runs
    of grid invocations (which have none) under ``""`` when ``grid_runs``. Creates
    nothing."""
    uri = tracking_uri or resolve_tracking_uri()
    if not store_exists(uri):
        return {}
    mlflow_client = client(uri)
    exp = mlflow_client.get_experiment_by_name(experiment)
    if exp is None:
        return {}
    out: dict[str, list[RunInfoLite]] = {}
    for run in iter_runs(mlflow_client, exp.experiment_id, grid_runs=grid_runs):
        tags = dict(run.data.tags)
        lite = RunInfoLite(run.info.run_id, run.info.status, run.info.run_name or "",
                           run.info.start_time or 0, tags)
        out.setdefault(tags.get("config_hash", ""), []).append(lite)
    return out


def episodes_done(experiment: str, hashes: set[str], tracking_uri: str | None = None) -> int:
    """Episodes recorded so far by the newest run of each of ``hashes`` (progress bars)."""
    newest: dict[str, RunInfoLite] = {}
    for key, runs in existing_runs(experiment, tracking_uri).items():
        if key in hashes and runs:
            newest[key] = max(runs, key=lambda r: r.start_time)
    return sum(int(r.tags.get("progress", "0") or 0) for r in newest.values())


def run_status(run_id: str | None, tracking_uri: str | None = None) -> str | None:
    """Status of an active run ``run_id`` (RUNNING, FINISHED, ...), None when there is none."""
    if not run_id:
        return None
    try:
        run = client(tracking_uri or resolve_tracking_uri()).get_run(run_id)
    except MlflowException:
        return None
    return run.info.status if run.info.lifecycle_stage == "active" else None


def _process_alive(host: str, pid: str) -> bool | None:
    """True/False when the run's process is on this host; None when it is elsewhere."""
    if host != socket.gethostname() or not pid.isdigit():
        return None
    try:
        os.kill(int(pid), 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    # A zombie or a reused pid of another program is not our run.
    try:
        cmdline = Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return True
    return b"python" in cmdline or b"ray" in cmdline


def mark_orphans(experiment: str, tracking_uri: str | None = None, stale_after_s: float = 120.0,
                 dry_run: bool = False) -> list[str]:
    """Mark RUNNING runs whose process is gone as KILLED; return their ids.

    A run is an orphan when its process ran on this host and is dead, or (for runs of
    other hosts) when its heartbeat is older than ``stale_after_s``. The parent run of a
    grid invocation whose driver died is one too.
    """
    uri = tracking_uri or resolve_tracking_uri()
    orphans = []
    now = time.time()
    for runs in existing_runs(experiment, uri, grid_runs=True).values():
        for run in runs:
            if run.status != "RUNNING":
                continue
            alive = _process_alive(run.tags.get("host", ""), run.tags.get("pid", ""))
            beat = float(run.tags.get("heartbeat", run.start_time / 1000))
            if alive is False or (alive is None and now - beat > stale_after_s):
                orphans.append(run.run_id)
    if not dry_run:
        mlflow_client = client(uri)
        for run_id in orphans:
            mlflow_client.set_tag(run_id, "killed_reason", "process died without ending the run")
            mlflow_client.set_terminated(run_id, status="KILLED")
    return orphans


def git_commit() -> str:
    """Commit of the running code (read when this module was imported: a long-lived worker
    keeps the code it imported even if the checkout moves on), or ``unknown``."""
    return _IMPORTED_COMMIT


def _read_commit(root: Path | None = None) -> str:
    """HEAD's commit of the checkout at ``root`` (default: this code's), read from the
    files; a linked worktree (its ``.git`` a file naming its git dir) included."""
    head = (root or Path(__file__).resolve().parents[2]) / ".git"
    try:
        if head.is_file():  # a worktree: "gitdir: <dir>", refs live in its common dir
            head = (head.parent / head.read_text().strip().removeprefix("gitdir: ")).resolve()
        common = head
        if (head / "commondir").is_file():
            common = (head / (head / "commondir").read_text().strip()).resolve()
        ref = (head / "HEAD").read_text().strip()
        if ref.startswith("ref: "):
            ref_path = common / ref[5:]
            if ref_path.exists():
                return ref_path.read_text().strip()
            packed = (common / "packed-refs").read_text().splitlines()
            return next(line.split()[0] for line in packed if line.endswith(ref[5:]))
        return ref
    except (OSError, StopIteration):
        return "unknown"


_IMPORTED_COMMIT = _read_commit()


def source_tags(command: str | None) -> dict[str, str]:
    """The tags MLflow's UI shows as a run's Source and its Git commit."""
    return {"mlflow.source.type": "LOCAL",
            "mlflow.source.name": (command or "harness")[:500],
            "mlflow.source.git.commit": git_commit()}


def start_grid_run(experiment: str, run_name: str, command: str,
                   tracking_uri: str | None = None) -> str:
    """Open the parent run of one ``harness grid`` invocation; return its id.

    Tagged ``harness.kind=grid`` (``contract.iter_runs`` leaves it out of the members)
    and with this process's host/pid, so a driver that dies leaves an orphan that the
    next grid marks KILLED like any run.
    """
    mlflow_client = client(tracking_uri or resolve_tracking_uri())
    exp_id = ensure_experiment(experiment, mlflow_client.tracking_uri)
    tags = {TAG_RUN_KIND: "grid", "grid": experiment, "mlflow.runName": run_name,
            "host": socket.gethostname(), "pid": str(os.getpid()),
            "heartbeat": f"{time.time():.1f}", **source_tags(command)}
    return mlflow_client.create_run(exp_id, run_name=run_name, tags=tags).info.run_id


#: MLflow 3's UI opens an experiment on its GenAI overview ("Send your first trace")
#: unless the URL asks for the model-training views; this query does (checked in
#: headless Chromium against MLflow 3.18, docs/mlflow_schema.md).
UI_QUERY = "workflowType=machine_learning"


def ui_links(base: str, tracking_uri: str | None = None) -> list[tuple[str, str]]:
    """(experiment name, URL of its runs table) for every experiment of the store that
    has a run, ``base`` the UI's address (``http://127.0.0.1:5000``)."""
    mlflow_client = client(tracking_uri or resolve_tracking_uri())
    out = []
    for exp in mlflow_client.search_experiments():
        if mlflow_client.search_runs([exp.experiment_id], max_results=1):
            out.append((exp.name, f"{base}/#/experiments/{exp.experiment_id}/runs?{UI_QUERY}"))
    return sorted(out)


def attach_report(experiment: str, pdf: Path, tracking_uri: str | None = None) -> str | None:
    """Log ``pdf`` as ``report/report.pdf`` on the experiment's latest grid run (the parent
    run of the last ``harness grid``), so the UI shows the report beside the runs; its id,
    or None when the experiment has no grid run (runs made by ``harness run`` alone)."""
    mlflow_client = client(tracking_uri or resolve_tracking_uri())
    exp = mlflow_client.get_experiment_by_name(experiment)
    if exp is None:
        return None
    latest = mlflow_client.search_runs([exp.experiment_id],
                                       filter_string=f"tags.`{TAG_RUN_KIND}` = 'grid'",
                                       order_by=["attributes.start_time DESC"], max_results=1)
    if not latest:
        return None
    run_id = latest[0].info.run_id
    mlflow_client.log_artifact(run_id, str(pdf), artifact_path="report")
    return run_id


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
        self.client = _patient(client)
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
        live = [RunTag("host", socket.gethostname()), RunTag("pid", str(os.getpid())),
                RunTag("heartbeat", f"{time.time():.1f}")]
        extra = dict(extra_tags or {})
        parent = extra.pop(TAG_PARENT_RUN, None)
        live += [RunTag(k, v) for k, v in extra.items()]
        if resume_run_id is not None:
            mlflow_client.update_run(resume_run_id, status="RUNNING")
            history = mlflow_client.get_metric_history(resume_run_id, RETURN_KEY)
            logged = max((m.step for m in history), default=0)
            before = mlflow_client.get_run(resume_run_id).data.tags
            legs = [v for v in before.get(TAG_RESUMED_CODE_HASH, "").split(",") if v]
            legs += [] if code_hash() in legs else [code_hash()]
            mlflow_client.log_batch(resume_run_id, tags=live + [
                RunTag("resumed", "true"), RunTag(TAG_RESUMED_CODE_HASH, ",".join(legs))])
            if "killed_reason" in before:
                mlflow_client.delete_tag(resume_run_id, "killed_reason")  # it is alive again
            tracker = cls(mlflow_client, resume_run_id, logged_until=logged,
                          stored_returns={m.step: m.value for m in history})
        else:
            exp_id = ensure_experiment(experiment, mlflow_client.tracking_uri)
            tags = {
                "algo": config.algo, "strategy": config.strategy, "reward": config.reward,
                "seed": str(config.seed), "profile": config.profile,
                "config_hash": config.config_hash(), "git_commit": git_commit(),
                TAG_CODE_HASH: code_hash(),
                "mlflow.runName": run_name or config.run_name,
                **source_tags(command),
            }
            if parent:
                tags[TAG_PARENT_RUN] = parent
            if grid:
                tags["grid"] = grid
            if studies:
                tags["studies"] = ",".join(studies)
            # Who runs it is written with the run itself: a process killed right after the
            # run exists (a pool torn down) leaves a run that mark_orphans can judge, not a
            # RUNNING run with no pid that nothing would ever end.
            tags |= {t.key: t.value for t in live}
            run = mlflow_client.create_run(exp_id, run_name=run_name or config.run_name, tags=tags)
            params = [Param(k, v) for k, v in config.flat_params().items()]
            for i in range(0, len(params), 90):
                mlflow_client.log_batch(run.info.run_id, params=params[i : i + 90])
            tracker = cls(mlflow_client, run.info.run_id)
            tracker.log_text(yaml.safe_dump(config.model_dump(), sort_keys=True), CONFIG_FILE)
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
                chunk = self._pending[:_BATCH_LIMIT]
                self.client.log_batch(self.run_id, metrics=chunk)
                self._pending = self._pending[len(chunk):]
            if sent:  # the launcher's progress bar reads this
                self.client.set_tag(self.run_id, "progress", str(sent))
        self._last_flush = time.time()

    def heartbeat(self) -> None:
        """Tell the launcher this run is alive."""
        with self._timed():
            self.client.set_tag(self.run_id, "heartbeat", f"{time.time():.1f}")
        self._last_beat = time.time()

    def set_tags(self, tags: dict[str, str]) -> None:
        """Set run tags now (e.g. a health verdict, visible while the run goes on)."""
        with self._timed():
            self.client.log_batch(self.run_id, tags=[RunTag(k, v) for k, v in tags.items()])

    def log_text(self, text: str, name: str) -> None:
        """Store ``text`` as the artifact ``name``."""
        with self._timed():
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
        """Flush, log the summary, and end the run with ``status`` (FINISHED/FAILED/KILLED)."""
        self.flush()
        with self._timed():
            if summary:
                ts = int(time.time() * 1000)
                metrics = [Metric(f"summary/{k}", float(v), ts, 0) for k, v in summary.items()]
                self.client.log_batch(self.run_id, metrics=metrics)
            if reason:
                key = "failure_reason" if status == "FAILED" else "killed_reason"
                self.client.set_tag(self.run_id, key, reason[:4900])
            self.client.set_terminated(self.run_id, status=status)
        self.status = status


def read_artifact_text(client: MlflowClient, run_id: str, name: str) -> str:
    """Read a small text artifact back (used by tests and the resume path)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = client.download_artifacts(run_id, name, tmp)
        return Path(path).read_text(encoding="utf-8")


def restore_run(experiment_id: str, tracking_uri: str, *, run_name: str,
                tags: dict[str, str], params: dict[str, str],
                metrics: list[tuple[str, float, int, int]], artifacts: Path, status: str,
                start_time: int, end_time: int | None) -> str:
    """Recreate a run carried from another store (``harness import``, harness/store/archive.py).

    ``metrics`` are ``(key, value, timestamp, step)`` points. The run gets its
    ``config_hash`` tag last, after it has ended with ``status``: until then no grid
    takes it for its configuration (a grid would resume a KILLED one), and a run whose
    writing fails is deleted. Returns the new run's id.
    """
    mlflow_client = client(tracking_uri)
    key = tags.get(TAG_CONFIG_HASH, "")
    run_id = mlflow_client.create_run(
        experiment_id, start_time=start_time, run_name=run_name,
        tags={k: v for k, v in tags.items() if k != TAG_CONFIG_HASH}).info.run_id
    try:
        pairs = [Param(k, v) for k, v in params.items()]
        for i in range(0, len(pairs), 90):
            mlflow_client.log_batch(run_id, params=pairs[i : i + 90])
        points = [Metric(k, v, ts, step) for k, v, ts, step in metrics]
        for i in range(0, len(points), _BATCH_LIMIT):
            mlflow_client.log_batch(run_id, metrics=points[i : i + _BATCH_LIMIT])
        mlflow_client.log_artifacts(run_id, str(artifacts))
        mlflow_client.set_terminated(run_id, status=status, end_time=end_time)
        mlflow_client.set_tag(run_id, TAG_CONFIG_HASH, key)
    except BaseException:
        mlflow_client.delete_run(run_id)
        raise
    return run_id
