"""Checkpoints: everything a population needs to continue exactly where it stopped.

One file per population (a single run is a population of one):
``<state root>/checkpoints/<experiment>/<population key>/checkpoint.pt`` with the
members' config hashes beside it in ``members.txt`` (so the launcher can find which
population a stopped configuration belongs to without loading tensors). The state root
is ``$HARNESS_HOME`` by default, or the folder or fsspec URI named by
``HARNESS_STATE_URI`` (``harness.store.state_uri``: a store every node of a cluster
reaches, so a population killed on one node resumes on another). Written atomically,
read with ``torch.load(weights_only=True)`` (plain dicts, lists, tensors) after its
sha256 digest (written in the file's header) is checked, and checked against the
population's own structure and values (:func:`mismatch`, ``Trainer.check_state``) and
the store (``resume.load_checked``) before anything is restored. A checkpoint that
fails any check is refused (:class:`CheckpointRefused`) and kept: moved aside with the
reason (:func:`move_aside`), and the population starts from episode 0."""

from __future__ import annotations

import hashlib
import io
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import torch

from harness.config import RunConfig
from harness.store.state_uri import StateLocation, experiment_folder, write_atomic

FORMAT = 3
MANIFEST = "members.txt"
#: a checkpoint file: this line, the sha256 (hex) of what follows and a newline, then the
#: ``torch.save`` bytes of the payload
MAGIC = b"harness-checkpoint/3\n"
REFUSED = "refused-"  # a refused checkpoint's name prefix (and its reason's, ``.txt``)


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


def encode(payload: dict[str, Any]) -> bytes:
    """A checkpoint file's bytes: :data:`MAGIC`, the payload's sha256, the payload."""
    buf = io.BytesIO()
    torch.save({"format": FORMAT, **payload}, buf)
    body = buf.getvalue()
    return MAGIC + hashlib.sha256(body).hexdigest().encode() + b"\n" + body


def save(path: StateLocation, payload: dict[str, Any], members: Sequence[str] = ()) -> None:
    """Write ``payload`` (and the members' manifest) atomically: never half a checkpoint."""
    if members:
        write_atomic(path.parent / MANIFEST, lambda fh: fh.write("\n".join(members).encode()))
    data = encode(payload)
    write_atomic(path, lambda fh: fh.write(data))


def _read(path: StateLocation) -> bytes:
    if isinstance(path, Path):
        return path.read_bytes()
    with path.open_read() as fh:  # a remote store: a reader of the object
        return fh.read()


def load(path: StateLocation) -> dict[str, Any] | None:
    """The checkpoint at ``path``, or None when there is none; :class:`CheckpointRefused`
    when it is not a whole checkpoint of this format (its digest is checked first)."""
    if not path.exists():
        return None
    data = _read(path)
    head = len(MAGIC) + 65
    if not data.startswith(MAGIC) or len(data) < head or data[head - 1:head] != b"\n":
        raise CheckpointRefused(f"not a checkpoint of format {FORMAT} (no {MAGIC[:-1]!r} "
                                "header)")
    body = data[head:]
    if hashlib.sha256(body).hexdigest().encode() != data[len(MAGIC):head - 1]:
        raise CheckpointRefused("its sha256 digest does not match its contents (changed or "
                                "damaged since it was written)")
    try:
        payload = torch.load(io.BytesIO(body), weights_only=True, map_location="cpu")
    except Exception as exc:  # noqa: BLE001 (whatever a damaged or hostile file raises)
        raise CheckpointRefused(f"it cannot be read ({type(exc).__name__})") from None
    if not isinstance(payload, dict) or payload.get("format") != FORMAT:
        found = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise CheckpointRefused(f"checkpoint format {found} is not {FORMAT}")
    return payload


def move_aside(path: StateLocation, reason: str) -> StateLocation:
    """Keep a refused checkpoint: renamed ``refused-<UTC time>.pt`` in its folder with its
    reason beside it (``.txt``), and the members' manifest removed, so no plan resumes it
    and nothing is lost. Returns where it is now."""
    stamp = time.strftime("%Y%m%dT%H%M%SZ", time.gmtime())
    aside = path.parent / f"{REFUSED}{stamp}.pt"
    note = path.parent / f"{REFUSED}{stamp}.txt"
    write_atomic(note, lambda fh: fh.write(f"{path.name} refused: {reason}\n".encode()))
    if isinstance(path, Path):
        path.replace(aside)
    else:
        data = _read(path)
        write_atomic(aside, lambda fh: fh.write(data))
        path.unlink(missing_ok=True)
    (path.parent / MANIFEST).unlink(missing_ok=True)
    return aside


class CheckpointRefused(ValueError):
    """A checkpoint that must not be used (damaged, edited, another population's or
    another run's): the caller keeps it (:func:`move_aside`) and starts afresh."""


class CheckpointMismatch(CheckpointRefused):
    """A readable checkpoint that is not one of this population (wrong structure or
    values). Raised before anything is restored."""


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
