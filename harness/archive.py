"""Carry a grid's finished runs from one store to another: ``harness export`` / ``import``.

A study longer than a session, or one to share with a colleague, outlives the store it
ran in only if its runs can leave it. An export is a plain folder (``docs/sharing.md``)::

    manifest.json                   format, experiment, when, from which commit; per run
                                    its config hash, name, and the sha256 of each file
    <config_hash>/run.json          name, status, start/end time, tags, params
    <config_hash>/metrics.parquet   every metric point (key, step, value, timestamp)
    <config_hash>/artifacts/…       the run's artifacts (episodes.parquet, eval.parquet, …)

Exporting into a folder that holds an export of the same experiment adds the runs it
lacks (each run is written aside and renamed into place, then the manifest is replaced,
so a killed export leaves a valid, smaller export). Importing checks every file's sha256
and every run's config hash (recomputed from its ``config.yaml``) before it creates
anything, skips configurations the store has FINISHED already, and so a grid resumed on
the new store redoes nothing the export holds; the report reads imported runs like any
other.
"""

from __future__ import annotations

import hashlib
import json
import os
import re
import shutil
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pandas as pd
import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from harness.config import RunConfig
from harness.contract import CONFIG_FILE, TAG_CONFIG_HASH, TAG_GRID_RUN, TAG_PARENT_RUN

FORMAT = "harness-export/1"
MANIFEST = "manifest.json"
RUN_FILE, METRICS_FILE, ARTIFACTS_DIR = "run.json", "metrics.parquet", "artifacts"
TAG_IMPORTED_FROM = "imported_from"  # the export's source line and when it was imported
TAG_IMPORTED_RUN_ID = "imported_run_id"  # the run's id in the store it was exported from
# Tags naming runs of the source store (the grid run that created or trained a run).
_SOURCE_ONLY_TAGS = (TAG_PARENT_RUN, TAG_GRID_RUN)
_HASH = re.compile(r"[0-9a-f]{12}")


class ArchiveError(ValueError):
    """An export or import that cannot be done; the message is one line."""


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    config_hash: str
    run_name: str
    files: dict[str, str]  # path relative to the run's folder → sha256


class Manifest(BaseModel):
    """``manifest.json``: what an export holds and where it came from."""

    model_config = ConfigDict(extra="forbid", strict=True)
    format: str
    experiment: str
    source: str  # a line a person reads: which store, which commit, when
    left_out: list[str] = []  # artifact names not exported (e.g. greedy_episode.gif)
    runs: list[_Entry]


class RunRecord(BaseModel):
    """``<hash>/run.json``: what MLflow knows of a run besides its metrics and artifacts."""

    model_config = ConfigDict(extra="forbid", strict=True)
    run_name: str
    status: str
    start_time: int
    end_time: int | None
    tags: dict[str, str]
    params: dict[str, str]


@dataclass(frozen=True)
class Outcome:
    """What an export or import did: runs written (or created) and runs left as they were."""

    done: list[str]
    kept: list[str]


def _sha256(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _files(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): _sha256(p)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def _write_json(path: Path, data: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=1, sort_keys=True) + "\n", encoding="utf-8")
    os.replace(tmp, path)


def read_manifest(folder: Path) -> Manifest:
    """The manifest of the export in ``folder``, checked against the schema."""
    path = folder / MANIFEST
    if not path.is_file():
        raise ArchiveError(f"{folder}: not an export (no {MANIFEST})")
    try:
        manifest = Manifest.model_validate_json(path.read_bytes())
    except ValidationError as exc:
        err = exc.errors()[0]
        where = ".".join(str(p) for p in err["loc"]) or "manifest"
        raise ArchiveError(f"{path}: {where}: {err['msg']}") from None
    if manifest.format != FORMAT:
        raise ArchiveError(f"{path}: format: {manifest.format!r} is not {FORMAT!r}")
    return manifest


def export_runs(experiment: str, out: Path, hashes: Iterable[str], tracking_uri: str,
                source: str, on_run: Callable[[str], object] | None = None,
                left_out: Iterable[str] = ()) -> Outcome:
    """Write the newest FINISHED run of each of ``hashes`` in ``experiment`` to ``out``.

    Runs ``out`` already holds are kept as they are; ``on_run(run_name)`` is called as
    each one is written (a progress bar). Artifacts named in ``left_out`` are not
    written; the manifest says so (an export adds to a folder only with the same list).
    Raises :class:`ArchiveError` when ``out`` is something else than an export of
    ``experiment`` or the store has none of the runs.
    """
    from harness.tracking import client, existing_runs

    wanted = set(hashes)
    finished = {h: max((r for r in runs if r.status == "FINISHED"), key=lambda r: r.start_time)
                for h, runs in existing_runs(experiment, tracking_uri).items()
                if h in wanted and any(r.status == "FINISHED" for r in runs)}
    if (out / MANIFEST).is_file():
        manifest = read_manifest(out)
        if manifest.experiment != experiment:
            raise ArchiveError(f"{out}: holds an export of experiment "
                               f"{manifest.experiment!r}, not {experiment!r}")
        if manifest.left_out != sorted(set(left_out)):
            raise ArchiveError(f"{out}: its runs leave out {manifest.left_out or 'nothing'}, "
                               f"not {sorted(set(left_out)) or 'nothing'}")
    elif out.exists() and any(out.iterdir()):
        raise ArchiveError(f"{out}: exists and is not an export (no {MANIFEST})")
    else:
        manifest = Manifest(format=FORMAT, experiment=experiment, source=source,
                            left_out=sorted(set(left_out)), runs=[])
    if not finished and not manifest.runs:
        raise ArchiveError(f"experiment {experiment!r}: no FINISHED run of the grid in "
                           f"{tracking_uri}")
    out.mkdir(parents=True, exist_ok=True)
    for stale in out.glob(".partial-*"):  # a killed export's unfinished run
        shutil.rmtree(stale)
    have = {e.config_hash for e in manifest.runs}
    mlflow_client = client(tracking_uri)
    done = []
    for key in sorted(set(finished) - have):
        run = mlflow_client.get_run(finished[key].run_id)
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
        pd.DataFrame(points, columns=["key", "step", "value", "timestamp"]).to_parquet(
            partial / METRICS_FILE, index=False, compression="zstd")
        (partial / ARTIFACTS_DIR).mkdir()
        mlflow_client.download_artifacts(run.info.run_id, "", str(partial / ARTIFACTS_DIR))
        for name in manifest.left_out:
            (partial / ARTIFACTS_DIR / name).unlink(missing_ok=True)
        entry = _Entry(config_hash=key, run_name=record.run_name, files=_files(partial))
        os.replace(partial, out / key)
        manifest.runs.append(entry)
        manifest.runs.sort(key=lambda e: e.config_hash)
        _write_json(out / MANIFEST, manifest.model_dump())
        done.append(key)
        if on_run is not None:
            on_run(record.run_name)
    return Outcome(done=done, kept=sorted(have))


def _checked(folder: Path, manifest: Manifest) -> list[tuple[_Entry, RunRecord]]:
    """Every run of the export, its files' checksums and config hash verified."""
    runs = []
    for entry in manifest.runs:
        if not _HASH.fullmatch(entry.config_hash):
            raise ArchiveError(f"{folder / MANIFEST}: runs: {entry.config_hash!r} is not "
                               "a config hash (12 hex digits)")
        base = folder / entry.config_hash
        for rel, digest in entry.files.items():
            path = (base / rel).resolve()
            if not path.is_relative_to(base.resolve()):
                raise ArchiveError(f"{folder / MANIFEST}: {entry.config_hash}: file "
                                   f"{rel!r} leads outside the run's folder")
            if not path.is_file():
                raise ArchiveError(f"{base / rel}: missing (listed in the manifest)")
            if _sha256(path) != digest:
                raise ArchiveError(f"{base / rel}: sha256 differs from the manifest's "
                                   "(changed or damaged since the export)")
        for needed in (RUN_FILE, METRICS_FILE, f"{ARTIFACTS_DIR}/{CONFIG_FILE}"):
            if needed not in entry.files:
                raise ArchiveError(f"{base}: {needed} is not in the manifest")
        try:
            record = RunRecord.model_validate_json((base / RUN_FILE).read_bytes())
            config = RunConfig(**yaml.safe_load(
                (base / ARTIFACTS_DIR / CONFIG_FILE).read_text(encoding="utf-8")))
        except (ValidationError, yaml.YAMLError, TypeError) as exc:
            first = str(exc).splitlines()[0]
            raise ArchiveError(f"{base}: {first}") from None
        recomputed = config.config_hash()
        if {recomputed, record.tags.get(TAG_CONFIG_HASH)} != {entry.config_hash}:
            raise ArchiveError(
                f"{base}: config hash {entry.config_hash} is not its config's "
                f"({recomputed}, tag {record.tags.get(TAG_CONFIG_HASH)}): it was exported "
                "by code that hashes this config differently")
        runs.append((entry, record))
    return runs


def import_runs(folder: Path, tracking_uri: str,
                on_run: Callable[[str], object] | None = None) -> Outcome:
    """Create in the store every run of the export in ``folder`` that it lacks.

    All files are verified first: a damaged or edited export creates nothing. A
    configuration with a FINISHED run in the store already is left as it is.
    ``on_run(run_name)`` is called as each run is created (a progress bar).
    """
    from harness.tracking import ensure_experiment, existing_runs, restore_run

    manifest = read_manifest(folder)
    runs = _checked(folder, manifest)
    finished = {h for h, rs in existing_runs(manifest.experiment, tracking_uri).items()
                if any(r.status == "FINISHED" for r in rs)}
    exp_id = ensure_experiment(manifest.experiment, tracking_uri)
    done, kept = [], []
    for entry, record in runs:
        if entry.config_hash in finished:
            kept.append(entry.config_hash)
            continue
        base = folder / entry.config_hash
        metrics = pd.read_parquet(base / METRICS_FILE)
        points = list(zip(metrics["key"], metrics["value"].astype(float),
                          metrics["timestamp"].astype(int), metrics["step"].astype(int),
                          strict=True))
        tags = record.tags | {TAG_IMPORTED_FROM: f"{manifest.source}; imported "
                              f"{time.strftime('%Y-%m-%d %H:%M:%S UTC', time.gmtime())}"}
        restore_run(exp_id, tracking_uri, run_name=record.run_name, tags=tags,
                    params=record.params, metrics=points, artifacts=base / ARTIFACTS_DIR,
                    status=record.status, start_time=record.start_time,
                    end_time=record.end_time)
        done.append(entry.config_hash)
        if on_run is not None:
            on_run(record.run_name)
    return Outcome(done=done, kept=kept)
