"""The manifest of an export (``manifest.json``): its schema and its own checksum.

Kept apart from :mod:`harness.store.archive` so that ``harness import`` refuses a folder that is
not an export, or a manifest that was edited, before it imports pandas, MLflow or torch
(a refusal answers at once).

The manifest's ``sha256`` is that of the canonical JSON of the rest of it (keys sorted,
no spaces, UTF-8): it does not depend on how the file is indented, and any change to a
field, a run's entry or a file's checksum makes it differ. Manifests written before it
existed have none; they are read with a warning (their runs' files are still checked
against the checksums they list).
"""

from __future__ import annotations

import hashlib
import json
import os
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

from pydantic import BaseModel, ConfigDict, ValidationError, field_validator

from harness.config import error_line
from harness.contract import CONFIG_FILE, atomic_write, check_experiment_name, short

FORMAT = "harness-export/1"
MANIFEST = "manifest.json"
CHECKSUM_FIELD = "sha256"
HASH_PATTERN = re.compile(r"[0-9a-f]{12}")
RUN_FILE, METRICS_FILE, ARTIFACTS_DIR = "run.json", "metrics.parquet", "artifacts"


class ArchiveError(ValueError):
    """An export or import that cannot be done; the message is one line."""


class _Entry(BaseModel):
    model_config = ConfigDict(extra="forbid", strict=True)
    config_hash: str
    run_name: str
    source: str  # a line a person reads: which store, which commit, when
    files: dict[str, str]  # path relative to the run's folder → sha256

    @field_validator("config_hash")
    @classmethod
    def _hash(cls, value: str) -> str:
        if not HASH_PATTERN.fullmatch(value):
            raise ValueError(f"{short(value)} is not a config hash (12 hex digits)")
        return value


class Manifest(BaseModel):
    """``manifest.json``: what an export holds and where each run came from."""

    model_config = ConfigDict(extra="forbid", strict=True)
    format: str
    experiment: str
    left_out: list[str] = []  # artifact names not exported (e.g. greedy_episode.gif)
    runs: list[_Entry]
    sha256: str | None = None  # of the rest (manifest_digest); None: an older export

    @field_validator("experiment")
    @classmethod
    def _experiment(cls, value: str) -> str:
        return check_experiment_name(value, "experiment")

    @field_validator("runs")
    @classmethod
    def _unique(cls, runs: list[_Entry]) -> list[_Entry]:
        seen: set[str] = set()
        for entry in runs:
            if entry.config_hash in seen:
                raise ValueError(f"{entry.config_hash} is listed twice")
            seen.add(entry.config_hash)
        return runs


def manifest_digest(data: dict[str, Any]) -> str:
    """The sha256 of the canonical JSON of ``data`` without its own checksum field."""
    rest = {k: v for k, v in data.items() if k != CHECKSUM_FIELD}
    blob = json.dumps(rest, sort_keys=True, separators=(",", ":"), ensure_ascii=False)
    return hashlib.sha256(blob.encode("utf-8")).hexdigest()


def read_manifest(folder: Path, warn: Callable[[str], object] | None = None) -> Manifest:
    """The manifest of the export in ``folder``: its format, its checksum, its schema.

    A manifest without a checksum (written before manifests carried one) is read, and
    ``warn`` is told so in one line; a wrong checksum is an :class:`ArchiveError`.
    """
    path = folder / MANIFEST
    if not path.is_file():
        raise ArchiveError(f"{folder}: not an export (no {MANIFEST})")
    try:
        data = json.loads(path.read_bytes())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ArchiveError(f"{path}: not JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        found = data.get("format") if isinstance(data, dict) else data
        raise ArchiveError(f"{path}: format: {short(found)} is not {FORMAT!r}")
    if CHECKSUM_FIELD not in data:
        if warn is not None:
            warn(f"warning: {path}: no {CHECKSUM_FIELD} of its own (written before "
                 "manifests carried one); its runs' files are checked all the same")
    elif data[CHECKSUM_FIELD] != manifest_digest(data):
        raise ArchiveError(f"{path}: {CHECKSUM_FIELD}: not that of its content (edited "
                           "or damaged since the export)")
    try:
        return Manifest.model_validate(data)
    except ValidationError as exc:
        raise ArchiveError(f"{path}: {error_line(exc)}") from None


def write_manifest(path: Path, manifest: Manifest) -> None:
    """Replace ``path`` at once with ``manifest`` and its checksum."""
    data = manifest.model_dump(exclude={CHECKSUM_FIELD})
    data[CHECKSUM_FIELD] = manifest_digest(data)
    text = json.dumps(data, indent=1, sort_keys=True) + "\n"
    atomic_write(path, lambda fh: fh.write(text.encode("utf-8")))


def sha256_of(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def run_files(folder: Path) -> dict[str, str]:
    return {p.relative_to(folder).as_posix(): sha256_of(p)
            for p in sorted(folder.rglob("*")) if p.is_file()}


def check_tree(base: Path, entry: _Entry, where: Path) -> None:
    """Every file of the run's folder listed with its sha256; nothing else in it."""
    listed = set(entry.files)
    if base.is_symlink() or not base.is_dir():
        raise ArchiveError(f"{base}: not a folder (listed in the manifest)")
    for root, dirs, files in os.walk(base):  # symlinks are not followed, and refused
        for name in dirs + files:
            path = Path(root) / name
            rel = path.relative_to(base).as_posix()
            if path.is_symlink():
                raise ArchiveError(f"{path}: a symbolic link (an export holds plain files)")
            if name in files and rel not in listed:
                raise ArchiveError(f"{path}: not in the manifest")
    for rel, digest in entry.files.items():
        path = base / rel
        if ".." in Path(rel).parts or Path(rel).is_absolute():
            raise ArchiveError(f"{where}: {entry.config_hash}: file {short(rel)} leads "
                               "outside the run's folder")
        if not path.is_file():
            raise ArchiveError(f"{path}: missing (listed in the manifest)")
        if sha256_of(path) != digest:
            raise ArchiveError(f"{path}: sha256 differs from the manifest's "
                               "(changed or damaged since the export)")
    for needed in (RUN_FILE, METRICS_FILE, f"{ARTIFACTS_DIR}/{CONFIG_FILE}"):
        if needed not in listed:
            raise ArchiveError(f"{base}: {needed} is not in the manifest")
