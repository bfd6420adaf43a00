"""Checkpoints: everything a run needs to continue exactly where it stopped.

Networks and optimisers, the replay buffer, the RNG states, the episode index and the
per-episode table so far. Written atomically, read with ``torch.load(weights_only=True)``
(plain dicts, lists and tensors only).
"""

from __future__ import annotations

import os
import random
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch

from harness.config import RunConfig
from harness.tracking import harness_home

FORMAT = 1


def checkpoint_path(experiment: str, config: RunConfig) -> Path:
    """``$HARNESS_HOME/checkpoints/<experiment>/<config_hash>/checkpoint.pt``."""
    return harness_home() / "checkpoints" / experiment / config.config_hash() / "checkpoint.pt"


def rng_state() -> dict[str, Any]:
    """The global RNG states that training draws from (torch, CUDA, numpy, random)."""
    np_state = np.random.get_state()
    state: dict[str, Any] = {
        "torch": torch.get_rng_state(),
        "numpy": [np_state[0], torch.from_numpy(np_state[1].astype(np.int64)), *np_state[2:]],
        "python": list(random.getstate()),
    }
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    """Restore what :func:`rng_state` captured."""
    torch.set_rng_state(state["torch"])
    name, keys, *rest = state["numpy"]
    np.random.set_state((name, keys.numpy().astype(np.uint32), *rest))
    version, internal, gauss = state["python"]
    random.setstate((version, tuple(internal), gauss))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def save(path: Path, payload: dict[str, Any]) -> None:
    """Write ``payload`` to ``path`` atomically (a crash never leaves half a checkpoint)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name, suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            torch.save({"format": FORMAT, **payload}, fh)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def load(path: Path) -> dict[str, Any] | None:
    """The checkpoint at ``path``, or None when there is none."""
    if not path.exists():
        return None
    payload = torch.load(path, weights_only=True, map_location="cpu")
    if payload.get("format") != FORMAT:
        raise ValueError(f"{path}: checkpoint format {payload.get('format')} is not {FORMAT}")
    return payload


def remove(path: Path) -> None:
    """Delete a run's checkpoint (after it finished or failed)."""
    path.unlink(missing_ok=True)
