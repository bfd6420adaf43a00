"""The store's client: a patient MLflow client, a fresh store built whole under a lock,
and experiments created once with their artifacts inside the store's folder."""

from __future__ import annotations

import logging
import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import cast
from urllib.parse import unquote, urlparse

from mlflow.entities import Param
from mlflow.exceptions import MlflowException
from mlflow.tracking import MlflowClient

from harness.contract import (
    EXPERIMENT_KIND,
    TAG_EXPERIMENT_KIND,
    TAG_NOTE,
    experiment_dir,
    resolve_tracking_uri,
)
from harness.ownership import store_lock
from harness.store.patient import patient
from harness.store.storage import quiet_store_logs, storage_error, store_place

BATCH_LIMIT = 900  # MLflow accepts at most 1000 metrics per log_batch call
PARAM_BATCH = 90  # and at most 100 params


def sqlite_path(uri: str) -> Path | None:
    """The file of a local sqlite store's URI; None for any other store."""
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


_OPENED: set[str] = set()  # URIs whose store this process has opened (and so migrated)


class StoreError(ValueError):
    """A local store that cannot be opened (half-created by an older version, damaged)."""


def client(tracking_uri: str | None = None) -> MlflowClient:
    """An MLflow client whose calls wait out a locked sqlite store
    (:func:`harness.store.patient.retry_locked`); the first open of a local sqlite store
    in this process is made under ``harness.ownership.store_lock``, so two processes never race
    in MLflow's schema migration of a fresh database (``duplicate column name``), and a
    fresh one is built whole beside its place first (:func:`_create_store`).

    A store that cannot be created or written (disk full, read-only) is a
    :class:`~harness.store.storage.StorageError` (one line), here and from every call of
    the client; MLflow's traceback log of it is dropped (:func:`quiet_store_logs`).
    """
    quiet_store_logs()
    uri = tracking_uri or resolve_tracking_uri()
    db = sqlite_path(uri)
    if db is None or uri in _OPENED:
        return patient_client(MlflowClient(uri))
    try:
        with store_lock(db):
            if not db.exists():
                _create_store(db)
            out = _open(uri, db)
    except OSError as exc:  # the store's folder or lock file cannot be made
        full = storage_error(exc, store_place(uri), "created")
        if full is None:
            raise
        raise full from None
    _OPENED.add(uri)
    return patient_client(out)


def _open(uri: str, db: Path) -> MlflowClient:
    """Open (and if need be migrate) the store, cached per URI: a :class:`StoreError` for
    a half-created or damaged one, a ``StorageError`` when it cannot be written."""
    try:
        out = MlflowClient(uri)
        out.get_experiment("0")
        return out
    except Exception as exc:  # noqa: BLE001 (whatever sqlalchemy or MLflow raise)
        full = storage_error(exc, store_place(uri))
        if full is not None:
            raise full from None
        first = f"{type(exc).__name__}: {exc}".splitlines()[0][:200]
        raise StoreError(
            f"store {db} cannot be opened ({first}); it is half-created (a process was "
            f"killed while an older version created it) or damaged: if it holds no runs "
            f"you need, move it aside and rerun (mv {db} {db}.broken)") from None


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
    try:
        with _quiet_creation():
            store = SqlAlchemyStore(f"sqlite:///{tmp}", root)
            store.engine.dispose()
        os.replace(tmp, db)
    except Exception as exc:
        tmp.unlink(missing_ok=True)  # a half-built file only takes the space a store needs
        full = storage_error(exc, f"the MLflow store {db}", "created")
        if full is not None:
            raise full from None
        raise


@contextmanager
def _quiet_creation() -> Iterator[None]:
    """MLflow's "Creating initial MLflow database tables..." lines left out: creating the
    store is the harness's business (an error is one line of its own)."""
    from mlflow.store.db import utils as db_utils

    logger = logging.getLogger(db_utils.__name__)
    level = logger.level
    logger.setLevel(max(level, logging.WARNING))
    try:
        yield
    finally:
        logger.setLevel(level)


def patient_client(mlflow_client: MlflowClient) -> MlflowClient:
    """``mlflow_client`` with every call waiting out a locked sqlite store."""
    # The wrapper has the client's methods, so callers keep treating it as one.
    return cast(MlflowClient, patient(mlflow_client))


def store_exists(tracking_uri: str | None = None) -> bool:
    """False only for a local sqlite store whose file is not there yet."""
    path = sqlite_path(tracking_uri or resolve_tracking_uri())
    return path is None or path.exists()


def ensure_experiment(name: str, tracking_uri: str | None = None) -> str:
    """Create (if needed) the store and the experiment ``name``; return its id.

    Call this in the driver before any worker starts: sqlite races in its schema
    migration when several processes open a fresh database at once (the first open is
    made under a file lock, see :func:`client`).
    The experiment is tagged as a model-training one (``mlflow.experimentKind``), so
    MLflow 3's UI opens it on the runs table rather than its GenAI (traces) page, and
    described (``mlflow.note.content``: :func:`experiment_description`, the experiment
    page's and list's *Description*) where it has no description yet.
    """
    uri = tracking_uri or resolve_tracking_uri()
    db = sqlite_path(uri)
    mlflow_client = client(uri)
    exp = mlflow_client.get_experiment_by_name(name)
    if exp is not None:
        _check_artifacts_inside(exp.name, exp.artifact_location, db)
        for key, value in _experiment_tags(name).items():  # created before they were set
            if key not in exp.tags:
                mlflow_client.set_experiment_tag(exp.experiment_id, key, value)
        return exp.experiment_id
    location = None
    if db is not None:
        location = experiment_dir(db.parent / "artifacts", name).as_uri()
    try:
        return mlflow_client.create_experiment(
            name, artifact_location=location, tags=_experiment_tags(name))
    except MlflowException:  # created meanwhile by another process
        exp = mlflow_client.get_experiment_by_name(name)
        if exp is None:
            raise
        return exp.experiment_id


def experiment_description(name: str) -> str:
    """The Markdown description of a harness experiment ``name`` (``harness grid``
    replaces it by the grid's own, harness_cli/ui.py)."""
    return (f"**{name}**: runs of the harness (a DRL paper's ablation re-run). Each "
            f"`harness grid` invocation is a parent run `grid-{name}-<time>`, its member "
            "runs (one per configuration and seed) under it; tags `algo`, `strategy`, "
            "`reward`, `seed`, `axis.<name>` and `health` say what each is, "
            "`final_eval/final_*` how its greedy actor ends. `harness ui` prints the link "
            "to the study view (the model-training runs table, the key columns first, "
            "grouped by configuration); `harness report` builds the PDF report.\n")


def _experiment_tags(name: str) -> dict[str, str]:
    return {TAG_EXPERIMENT_KIND: EXPERIMENT_KIND, TAG_NOTE: experiment_description(name)}


def _check_artifacts_inside(name: str, location: str, db: Path | None) -> None:
    """Refuse an experiment of a local store whose artifacts live outside its folder,
    whatever the location's scheme: a bare path or ``file:`` outside it (``Default`` of a
    store MLflow created itself: ``<cwd>/mlruns/0``), ``mlflow-artifacts:`` (only a
    tracking server serves it: a store ``mlflow server`` created first) or any other
    scheme. A tracking server's experiments are the server's to place."""
    if db is None:
        return
    scheme = urlparse(location).scheme
    if scheme in ("", "file") or (len(scheme) == 1 and os.name == "nt"):
        raw = unquote(urlparse(location).path) if scheme == "file" else location
        where = Path(raw).resolve()
        if where.is_relative_to(db.parent.resolve()):
            return
        shown = str(where)
    else:
        shown = location
    raise StoreError(f"experiment {name!r} of {db} keeps its artifacts at {shown}, outside "
                     f"{db.parent} (an experiment MLflow created, not the harness): use "
                     "another --experiment name")


def log_params(mlflow_client: MlflowClient, run_id: str, params: dict[str, str]) -> None:
    """Log ``params`` on ``run_id`` in batches of :data:`PARAM_BATCH`."""
    pairs = [Param(k, v) for k, v in params.items()]
    for i in range(0, len(pairs), PARAM_BATCH):
        mlflow_client.log_batch(run_id, params=pairs[i : i + PARAM_BATCH])
