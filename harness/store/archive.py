"""Carry a grid's finished runs from one store to another: ``harness export`` / ``import``.

A study longer than a session, or one to share with a colleague, outlives the store it
ran in only if its runs can leave it. An export is a plain folder (``docs/sharing.md``)::

    manifest.json                   format, experiment, when, from which commit; per run
                                    its config hash, name, and the sha256 of each file;
                                    the sha256 of all that (harness/store/manifest.py)
    <config_hash>/run.json          name, status, start/end time, tags, params
    <config_hash>/metrics.parquet   every metric point (key, step, value, timestamp)
    <config_hash>/artifacts/…       the run's artifacts (episodes.parquet, eval.parquet, …)

Exporting into a folder that holds an export of the same experiment adds the runs it
lacks (each run is written aside and renamed into place, then the manifest is replaced,
so a killed export leaves a valid, smaller export). Importing checks the manifest's own
checksum, every file's sha256, every run's config hash (recomputed from its
``config.yaml``) and params, and that tags naming runs name runs that exist, before it
creates anything; it deletes what a killed import left, skips configurations the store
has FINISHED already, and so a grid resumed on the new store redoes nothing the export
holds; the report reads imported runs like any other.

Longer than 300 lines because export and import are the two directions of one format:
the checks an import makes are the guarantees an export gives.
"""

from __future__ import annotations

import os
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import pandas as pd
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from harness.config import ENV_PREFIX, RunConfig, error_line
from harness.contract import (
    CONFIG_FILE,
    CSV_COPIES,
    TAG_CONFIG_HASH,
    TAG_GRID_RUN,
    TAG_IMPORTED_FROM,
    TAG_IMPORTED_RUN_ID,
    TAG_IMPORTING,
    TAG_PARENT_RUN,
    TAG_ROOT_RUN,
    TAG_RUN_KIND,
    TAG_RUN_NAME,
    short,
)
from harness.ownership import folder_lock
from harness.store.manifest import (
    ARTIFACTS_DIR,
    FORMAT,
    HASH_PATTERN,
    MANIFEST,
    METRICS_FILE,
    RUN_FILE,
    ArchiveError,
    Manifest,
    _Entry,
    check_tree,
    read_manifest,
    run_files,
    write_manifest,
)

METRIC_COLUMNS = ("key", "step", "value", "timestamp")
# Tags naming runs of the source store (the grid run that created or trained a run).
_SOURCE_ONLY_TAGS = (TAG_PARENT_RUN, TAG_GRID_RUN, TAG_IMPORTING)
# Tags whose value is a run id: an imported run keeps one only if it names a run there.
_RUN_TAGS = (TAG_PARENT_RUN, TAG_GRID_RUN, TAG_ROOT_RUN)


class RunRecord(BaseModel):
    """``<hash>/run.json``: what MLflow knows of a run besides its metrics and artifacts."""

    model_config = ConfigDict(extra="forbid", strict=True)
    run_name: str
    status: Literal["FINISHED"]  # only finished runs are exported
    start_time: int
    end_time: int | None
    tags: dict[str, str]
    params: dict[str, str]


@dataclass(frozen=True)
class Outcome:
    """What an export or import did: runs written (or created) and runs left as they were."""

    done: list[str]
    kept: list[str]


def _chosen(runs: list[Any], mlflow_client: Any) -> Any:
    """The FINISHED run the report would read of one configuration (``latest_finished``)."""
    from harness.store.runs import latest_finished

    return latest_finished(mlflow_client.get_run(r.run_id) for r in runs
                           if r.status == "FINISHED")


def export_runs(experiment: str, out: Path, hashes: Iterable[str], tracking_uri: str,
                source: str, on_run: Callable[[str], object] | None = None,
                left_out: Iterable[str] = ()) -> Outcome:
    """Write the FINISHED run of each of ``hashes`` in ``experiment`` to ``out``.

    Runs ``out`` already holds are kept as they are; ``on_run(run_name)`` is called as
    each one is written (a progress bar). Artifacts named in ``left_out`` are not
    written; the manifest says so (an export adds to a folder only with the same list).
    Raises :class:`ArchiveError` when ``out`` is something else than an export of
    ``experiment`` or the store has none of the runs.
    """
    from harness.store.runs import existing_runs

    wanted = set(hashes)
    candidates = {h: runs for h, runs in existing_runs(experiment, tracking_uri).items()
                  if h in wanted and any(r.status == "FINISHED" for r in runs)}
    manifest = check_target(experiment, out, left_out)
    if not candidates and not manifest.runs:
        raise ArchiveError(f"experiment {experiment!r}: no FINISHED run of the grid in "
                           f"{tracking_uri}")
    out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out):  # two grid drivers may export into one folder at once
        # read again under the lock: another writer may have added runs since
        return _export_locked(out, candidates, tracking_uri, source, on_run,
                              check_target(experiment, out, left_out))


def _export_locked(out: Path, candidates: dict[str, list[Any]], tracking_uri: str,
                   source: str, on_run: Callable[[str], object] | None,
                   manifest: Manifest) -> Outcome:
    """:func:`export_runs`' writing, under the folder's lock (``manifest``: read under it)."""
    from harness.store.client import client

    have = {e.config_hash for e in manifest.runs}
    for stale in out.iterdir():  # what a killed export left: a run written, not listed
        if stale.is_dir() and stale.name not in have and (
                stale.name.startswith(".partial-") or HASH_PATTERN.fullmatch(stale.name)):
            shutil.rmtree(stale)
    mlflow_client = client(tracking_uri)
    done = []
    for key in sorted(set(candidates) - have):
        run = _chosen(candidates[key], mlflow_client)
        partial = out / f".partial-{key}"
        partial.mkdir()
        tags = {k: v for k, v in run.data.tags.items() if k not in _SOURCE_ONLY_TAGS}
        tags[TAG_IMPORTED_RUN_ID] = tags.get(TAG_IMPORTED_RUN_ID, run.info.run_id)
        record = RunRecord(run_name=run.info.run_name or "", status=run.info.status,
                           start_time=run.info.start_time, end_time=run.info.end_time,
                           tags=tags, params=dict(run.data.params))
        (partial / RUN_FILE).write_text(record.model_dump_json(indent=1) + "\n")
        points = [(m.key, m.step, m.value, m.timestamp) for name in sorted(run.data.metrics)
                  for m in mlflow_client.get_metric_history(run.info.run_id, name)]
        pd.DataFrame(points, columns=list(METRIC_COLUMNS)).astype(
            {"step": "int64", "value": "float64", "timestamp": "int64"}).to_parquet(
            partial / METRICS_FILE, index=False, compression="zstd")
        (partial / ARTIFACTS_DIR).mkdir()
        mlflow_client.download_artifacts(run.info.run_id, "", str(partial / ARTIFACTS_DIR))
        # The CSV copies are the parquet tables again (twice the bytes): an import
        # rewrites them (harness/store/restore.py).
        for name in [*manifest.left_out, *CSV_COPIES.values()]:
            (partial / ARTIFACTS_DIR / name).unlink(missing_ok=True)
        entry = _Entry(config_hash=key, run_name=record.run_name, source=source,
                       files=run_files(partial))
        os.replace(partial, out / key)
        manifest.runs.append(entry)
        manifest.runs.sort(key=lambda e: e.config_hash)
        write_manifest(out / MANIFEST, manifest)
        done.append(key)
        if on_run is not None:
            on_run(record.run_name)
    return Outcome(done=done, kept=sorted(have))


def check_target(experiment: str, out: Path, left_out: Iterable[str] = ()) -> Manifest:
    """The manifest ``out`` holds (an empty one when ``out`` is absent or empty).

    Raises :class:`ArchiveError` when ``out`` is something else than an export of
    ``experiment`` that leaves out ``left_out``. Reads only.
    """
    left = sorted(set(left_out))
    if (out / MANIFEST).is_file():
        manifest = read_manifest(out)
        if manifest.experiment != experiment:
            raise ArchiveError(f"{out}: holds an export of experiment "
                               f"{manifest.experiment!r}, not {experiment!r}")
        if manifest.left_out != left:
            raise ArchiveError(f"{out}: its runs leave out {manifest.left_out or 'nothing'}, "
                               f"not {left or 'nothing'}")
        return manifest
    if out.exists() and (not out.is_dir() or any(out.iterdir())):
        raise ArchiveError(f"{out}: exists and is not an export (no {MANIFEST})")
    return Manifest(format=FORMAT, experiment=experiment, left_out=left, runs=[])


def source_line(tracking_uri: str) -> str:
    """What an export says of where its runs came from: when, which store, which commit
    (the store's address without a user or password: a manifest is committed)."""
    from urllib.parse import urlsplit, urlunsplit

    from harness.store.commit import git_commit

    parts = urlsplit(tracking_uri)
    if "@" in parts.netloc:
        tracking_uri = urlunsplit(parts._replace(netloc=parts.netloc.rpartition("@")[2]))
    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    return f"exported {stamp} from {tracking_uri} at commit {git_commit()}"


class ExportAfterPopulation:
    """``harness grid --export DIR``: after each population, its FINISHED runs are added
    to the export ``out`` (as ``harness export`` would), so that a study longer than a
    session keeps what it finished even when its store does not survive.

    An export that fails is a warning on stderr, not the end of the grid: the runs stay
    in the store, and the next population (or ``harness export``) writes them.
    """

    def __init__(self, experiment: str, out: Path, tracking_uri: str,
                 left_out: Iterable[str] = ()) -> None:
        self.experiment, self.out, self.uri = experiment, out, tracking_uri
        self.left_out = sorted(set(left_out))
        check_target(experiment, out, self.left_out)  # a wrong folder: before training

    def __call__(self, finished: Iterable[str]) -> str:
        """Export the runs of ``finished`` (config hashes); the line to print."""
        wanted = sorted(set(finished))
        if not wanted:
            return ""
        try:
            outcome = export_runs(self.experiment, self.out, wanted, self.uri,
                                  source=source_line(self.uri), left_out=self.left_out)
        except Exception as exc:  # noqa: BLE001 - any failure: the grid goes on
            return (f"warning: export {self.out}: {type(exc).__name__}: {exc}"
                    .splitlines()[0])
        return (f"export {self.out}: {len(outcome.done)} run(s) written, "
                f"{len(outcome.kept)} there already")


def _check_metrics(path: Path) -> pd.DataFrame:
    try:
        frame = pd.read_parquet(path)
    except Exception as exc:  # noqa: BLE001 (any parquet reader error: one line)
        raise ArchiveError(f"{path}: not a parquet table ({type(exc).__name__})") from None
    if tuple(frame.columns) != METRIC_COLUMNS:
        raise ArchiveError(f"{path}: columns {list(frame.columns)} are not "
                           f"{list(METRIC_COLUMNS)}")
    kinds = {"key": pd.api.types.is_string_dtype, "step": pd.api.types.is_integer_dtype,
             "value": pd.api.types.is_float_dtype, "timestamp": pd.api.types.is_integer_dtype}
    for column, ok in kinds.items():
        if not ok(frame[column]) or (column != "value" and frame[column].isna().any()):
            raise ArchiveError(f"{path}: column {column}: wrong type or missing values")
    return frame


def _checked(folder: Path, manifest: Manifest) -> list[tuple[_Entry, RunRecord, pd.DataFrame]]:
    """Every run of the export, read and verified: files, checksums, schema, hash."""
    runs = []
    for entry in manifest.runs:
        base = folder / entry.config_hash
        check_tree(base, entry, folder / MANIFEST)
        try:
            record = RunRecord.model_validate_json((base / RUN_FILE).read_bytes())
        except ValidationError as exc:
            raise ArchiveError(f"{base / RUN_FILE}: {error_line(exc)}") from None
        config_path = base / ARTIFACTS_DIR / CONFIG_FILE
        try:
            written = yaml.safe_load(config_path.read_text(encoding="utf-8"))
            config = RunConfig(**written)
        except ValidationError as exc:
            raise ArchiveError(f"{config_path}: {error_line(exc)}") from None
        except (yaml.YAMLError, TypeError, UnicodeDecodeError) as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise ArchiveError(f"{config_path}: {first}") from None
        if record.tags.get(TAG_RUN_NAME, record.run_name) != record.run_name:
            raise ArchiveError(f"{base / RUN_FILE}: run_name {short(record.run_name)} is "
                               f"not its {TAG_RUN_NAME} tag")
        if TAG_RUN_KIND in record.tags:  # an export holds member runs only
            raise ArchiveError(f"{base / RUN_FILE}: tags.{TAG_RUN_KIND}: "
                               f"{short(record.tags[TAG_RUN_KIND])} contradicts its "
                               f"{CONFIG_FILE} (an exported run is a training run, not a "
                               "grid invocation)")
        recomputed = config.config_hash()
        if {recomputed, record.tags.get(TAG_CONFIG_HASH)} != {entry.config_hash}:
            raise ArchiveError(
                f"{base}: config hash {entry.config_hash} is not its config's "
                f"({recomputed}, tag {record.tags.get(TAG_CONFIG_HASH)}): it was exported "
                "by code that hashes this config differently, or edited")
        _check_params(record, config, set(written), base / RUN_FILE)
        runs.append((entry, record, _check_metrics(base / METRICS_FILE)))
    return runs


def _check_params(record: RunRecord, config: RunConfig, written: set[str],
                  where: Path) -> None:
    """``run.json``'s params are its config's flat params, and its tags that name a
    config field (``algo``, ``seed``, …) carry that field's value.

    A field of today's code that ``config.yaml`` does not name (the config was written
    before the field existed, so it has its default) may be missing from the params.
    """
    flat = config.flat_params()
    for kind, values in (("params", record.params), ("tags", record.tags)):
        for key, value in sorted(values.items()):
            if key not in flat:
                if kind == "tags":
                    continue
                raise ArchiveError(f"{where}: params: {short(key)} is not a field of "
                                   f"its {CONFIG_FILE}")
            if value != flat[key]:
                raise ArchiveError(f"{where}: {kind}.{key}: {short(value)} is not its "
                                   f"{CONFIG_FILE}'s {short(flat[key])}")
    missing = sorted(k for k in set(flat) - set(record.params) if k in written
                     or k.startswith(ENV_PREFIX))
    if missing:
        raise ArchiveError(f"{where}: params.{missing[0]}: missing (its {CONFIG_FILE} "
                           f"has {short(flat[missing[0]])})")


def _references(runs: list[tuple[_Entry, RunRecord, pd.DataFrame]],
                tracking_uri: str) -> dict[str, set[str]]:
    """The tags of each run that name another run, checked: a tag naming a run of this
    store is kept; one naming a run of the export (by its id in the source store, which
    this store does not have) is left out, as ``harness export`` leaves such tags out;
    one naming no run of either is refused. Returns the tags to leave out, per config
    hash. Reads the store only when a tag needs it, and creates nothing."""
    from harness.store.client import client, store_exists

    exported = {r.tags.get(TAG_IMPORTED_RUN_ID) for _, r, _ in runs} - {None}
    drop: dict[str, set[str]] = {}
    for entry, record, _ in runs:
        for tag in _RUN_TAGS:
            value = record.tags.get(tag)
            if value is None:
                continue
            if value in exported:
                drop.setdefault(entry.config_hash, set()).add(tag)
            elif not (store_exists(tracking_uri) and _run_exists(client(tracking_uri), value)):
                raise ArchiveError(
                    f"{entry.config_hash}/{RUN_FILE}: tags.{tag}: {short(value)} names no "
                    "run of the export or of this store")
    return drop


def _run_exists(mlflow_client: Any, run_id: str) -> bool:
    from mlflow.exceptions import MlflowException

    try:
        return mlflow_client.get_run(run_id).info.lifecycle_stage == "active"
    except MlflowException:
        return False


def _clear_partial(experiment: str, tracking_uri: str, claims: Any) -> None:
    """Delete what killed imports left: runs still carrying :data:`TAG_IMPORTING` and
    no config hash, each ended as KILLED first, so no RUNNING run stays behind. A run
    another import writes now is left alone (that import holds its claim). A whole run
    (its config hash set) that still carries the tag — an import killed between the two
    — keeps the run and loses the stale tag."""
    from harness.store.client import client
    from harness.store.runs import existing_runs

    mlflow_client = client(tracking_uri)
    runs = existing_runs(experiment, tracking_uri)
    for key, whole in runs.items():  # killed after the run was whole: only its tag is left
        for run in whole if key else []:
            if run.tags.get(TAG_IMPORTING) == key and run.status != "RUNNING":
                mlflow_client.delete_tag(run.run_id, TAG_IMPORTING)
    for run in runs.get("", []):
        key = run.tags.get(TAG_IMPORTING)
        if not key:
            continue
        claims.claim([key])
        if key in claims.held:
            if run.status == "RUNNING":
                mlflow_client.set_terminated(run.run_id, status="KILLED")
            mlflow_client.delete_run(run.run_id)
            claims.release(key)


def import_runs(folder: Path, tracking_uri: str,
                on_run: Callable[[str], object] | None = None,
                warn: Callable[[str], object] | None = None) -> Outcome:
    """Create in the store every run of the export in ``folder`` that it lacks.

    All files are verified first (the manifest's own checksum, each file's, each run's
    params against its config; ``warn`` hears of a manifest without a checksum): a
    damaged or edited export creates nothing. A configuration with a FINISHED or RUNNING
    run in the store, or claimed by a grid training it now, is left as it is; what a
    killed import left is deleted first, so importing again finishes its job.
    ``on_run(run_name)`` is called as each run is created (a progress bar).
    """
    manifest = read_manifest(folder, warn)
    runs = _checked(folder, manifest)
    from harness.ownership import Claims
    from harness.store.client import client, ensure_experiment
    from harness.store.restore import restore_run
    from harness.store.runs import existing_runs

    drop = _references(runs, tracking_uri)
    exp_id = ensure_experiment(manifest.experiment, tracking_uri)
    claims = Claims(manifest.experiment)
    done, kept = [], []
    try:
        _clear_partial(manifest.experiment, tracking_uri, claims)
        for entry, record, metrics in runs:
            key = entry.config_hash
            claims.claim([key])  # no grid trains it, no other import writes it meanwhile
            present = existing_runs(manifest.experiment, tracking_uri).get(key, [])
            if key not in claims.held or any(r.status in ("FINISHED", "RUNNING")
                                             for r in present):
                kept.append(key)
                claims.release(key)
                continue
            points = list(zip(metrics["key"], metrics["value"].astype(float),
                              metrics["timestamp"].astype(int), metrics["step"].astype(int),
                              strict=True))
            stamp = time.strftime("%Y-%m-%d %H:%M:%S UTC", time.gmtime())
            tags = {k: v for k, v in record.tags.items() if k not in drop.get(key, ())}
            run_id = restore_run(
                exp_id, tracking_uri, run_name=record.run_name,
                tags=tags | {TAG_IMPORTED_FROM: f"{entry.source}; imported {stamp}",
                             TAG_IMPORTING: key},
                params=record.params, metrics=points,
                artifacts=folder / key / ARTIFACTS_DIR, status=record.status,
                start_time=record.start_time, end_time=record.end_time)
            client(tracking_uri).delete_tag(run_id, TAG_IMPORTING)  # whole now
            claims.release(key)
            done.append(key)
            if on_run is not None:
                on_run(record.run_name)
    finally:
        claims.close()
    return Outcome(done=done, kept=kept)
