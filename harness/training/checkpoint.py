"""Checkpoints: everything a population needs to continue exactly where it stopped.

One file per population (a single run is a population of one):
``<state root>/checkpoints/<experiment>/<population key>/checkpoint.pt`` with the
members' config hashes beside it in ``members.txt`` (so the launcher can find which
population a stopped configuration belongs to without loading tensors). The state root
is ``$HARNESS_HOME`` by default, or the folder or fsspec URI named by
``HARNESS_STATE_URI`` (``harness.store.state_uri``: a store every node of a cluster
reaches, so a population killed on one node resumes on another). Written atomically,
read with ``torch.load(weights_only=True)`` (plain dicts, lists, tensors), and checked
against the population's own structure (:func:`mismatch`, ``Trainer.check_state``)
before anything is restored: a checkpoint that does not fit is refused and kept, like
one that cannot be read."""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from harness.config import RunConfig
from harness.store.state_uri import StateLocation, experiment_folder, write_atomic

FORMAT = 2
MANIFEST = "members.txt"


def population_key(configs: RunConfig | Sequence[RunConfig]) -> str:
    """A single run's config hash, or ``pop-<hash of its members' sorted hashes>``."""
    if isinstance(configs, RunConfig):
        configs = [configs]
    hashes = [c.config_hash() for c in configs]
    if len(hashes) == 1:
        return hashes[0]
    return "pop-" + hashlib.sha256(",".join(sorted(hashes)).encode()).hexdigest()[:12]


def checkpoint_path(experiment: str,
                    configs: RunConfig | Sequence[RunConfig]) -> StateLocation:
    """Where the population of ``configs`` (in any order) keeps its checkpoint: a
    :class:`~pathlib.Path`, or a ``StatePath`` under a remote ``HARNESS_STATE_URI``."""
    root = experiment_folder("checkpoints", experiment)
    return root / population_key(configs) / "checkpoint.pt"


def populations(experiment: str) -> dict[str, list[str]]:
    """Existing checkpoints of ``experiment``: population key → member config hashes."""
    root = experiment_folder("checkpoints", experiment)
    out = {}
    for manifest in sorted(root.glob(f"*/{MANIFEST}")):
        if (manifest.parent / "checkpoint.pt").exists():
            out[manifest.parent.name] = manifest.read_text().split()
    return out


def save(path: StateLocation, payload: dict[str, Any], members: Sequence[str] = ()) -> None:
    """Write ``payload`` (and the members' manifest) atomically: never half a checkpoint."""
    if members:
        write_atomic(path.parent / MANIFEST, lambda fh: fh.write("\n".join(members).encode()))
    write_atomic(path, lambda fh: torch.save({"format": FORMAT, **payload}, fh))


def load(path: StateLocation) -> dict[str, Any] | None:
    """The checkpoint at ``path``, or None when there is none."""
    if not path.exists():
        return None
    if isinstance(path, Path):
        payload = torch.load(path, weights_only=True, map_location="cpu")
    else:  # a remote store: a seekable reader of the object
        with path.open_read() as fh:
            payload = torch.load(fh, weights_only=True, map_location="cpu")
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise ValueError(f"{path}: checkpoint format {found} is not {FORMAT}")
    return payload


class CheckpointMismatch(ValueError):
    """A readable checkpoint that is not one of this population (wrong structure).

    Raised before anything is restored, so the caller can refuse it and keep it.
    """


def mismatch(expected: Any, found: Any, where: str = "",
             free_dims: Callable[[str], Sequence[int]] = lambda _where: ()) -> str | None:
    """The first place where ``found`` differs in structure from ``expected``, or None.

    Dicts must have the same keys, lists the same length, tensors the same dtype and
    shape (except the dims ``free_dims(where)`` names), other values the same type.
    ``where`` is the dotted path of the value, for the message.
    """
    at = where or "top level"
    if isinstance(expected, dict):
        if not isinstance(found, dict):
            return f"{at}: expected a mapping, found {type(found).__name__}"
        for key in expected:
            if key not in found:
                return f"{at}: key {key!r} is missing"
        for key in found:
            if key not in expected:
                return f"{at}: unexpected key {str(key)[:40]!r}"
        for key, value in expected.items():
            problem = mismatch(value, found[key], f"{where}.{key}" if where else str(key),
                               free_dims)
            if problem:
                return problem
        return None
    if isinstance(expected, list | tuple):
        if not isinstance(found, list | tuple):
            return f"{at}: expected a list, found {type(found).__name__}"
        if len(found) != len(expected):
            return f"{at}: expected {len(expected)} entries, found {len(found)}"
        for i, (a, b) in enumerate(zip(expected, found, strict=True)):
            problem = mismatch(a, b, f"{where}[{i}]", free_dims)
            if problem:
                return problem
        return None
    if isinstance(expected, torch.Tensor):
        if not isinstance(found, torch.Tensor):
            return f"{at}: expected a tensor, found {type(found).__name__}"
        free = set(free_dims(where))
        if found.dtype != expected.dtype or found.dim() != expected.dim() or any(
                a != b for i, (a, b) in enumerate(zip(expected.shape, found.shape, strict=True))
                if i not in free):
            return (f"{at}: expected a {expected.dtype} tensor of shape "
                    f"{tuple(expected.shape)}, found {found.dtype} {tuple(found.shape)}")
        return None
    if type(found) is not type(expected) and not (
            isinstance(expected, float) and type(found) is int):
        return f"{at}: expected {type(expected).__name__}, found {type(found).__name__}"
    return None


def remove(path: StateLocation) -> None:
    """Delete a population's checkpoint, manifest and folder (once no member is left to
    resume); a folder holding anything else is kept.

    The temporary files of this folder's own atomic writes go too: a worker killed (kill
    -9) while it wrote a checkpoint leaves one, and the folder would outlive its runs.
    """
    path.unlink(missing_ok=True)
    (path.parent / MANIFEST).unlink(missing_ok=True)
    for name in (path.name, MANIFEST):  # state_uri.write_atomic's <name>XXXX.tmp
        for stale in path.parent.glob(f"{name}*.tmp"):
            stale.unlink(missing_ok=True)
    try:
        path.parent.rmdir()
    except OSError:  # not empty (someone else's file) or already gone
        pass
