"""Whether a checkpoint's state is one of this population's: checked before anything loads.

A population's state (``Trainer.state_dict``) is its members' bookkeeping, their config
hashes, the learner's tensors, the optimisers, the replay and the generators. A state
is refused (:class:`~harness.training.checkpointing.checkpoint.CheckpointMismatch`)
unless it has this population's members, keys, list lengths, tensor dtypes and shapes (a
replay buffer's fill may be anything up to its capacity) and each member's bookkeeping is
one a member can have; a tensor of the wrong shape is refused here rather than broadcast into place,
and a value no population can hold (:func:`value_problem`) is refused too.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import torch

from harness.config import RunConfig
from harness.training.checkpointing.checkpoint import CheckpointMismatch, mismatch
from harness.training.recorder import Member


def member_problem(m: Any, cfg: RunConfig) -> str | None:
    """Why a checkpoint's member entry cannot be this config's :class:`Member`, or None."""
    names = set(Member.__dataclass_fields__)
    if not isinstance(m, dict) or set(m) != names:
        return f"expected the fields {', '.join(sorted(names))}"
    episode = m["episode"]
    if type(episode) is not int or not 1 <= episode <= cfg.episodes:
        return f"episode must be an int in [1, {cfg.episodes}]"
    if m["status"] not in ("running", "finished", "failed", "skipped") or \
            not isinstance(m["reason"], str):
        return "status or reason is not one a member has"
    for name in ("rows", "evals"):
        rows = m[name]
        if not isinstance(rows, list) or len(rows) > episode or not all(
                isinstance(r, dict) and all(isinstance(k, str) and isinstance(v, int | float)
                                            for k, v in r.items()) for r in rows):
            return f"{name} must be at most {episode} mappings of names to numbers"
    return None


def check_state(state: Any, configs: Sequence[RunConfig], own: dict[str, Any],
                capacity: int) -> None:
    """Raise :class:`CheckpointMismatch` unless ``state`` fits the population of
    ``configs`` whose own state is ``own`` and whose replay holds ``capacity`` per member."""
    if not isinstance(state, dict):
        raise CheckpointMismatch(f"expected a mapping, found {type(state).__name__}")
    if state.get("config_hashes") != [c.config_hash() for c in configs]:
        raise CheckpointMismatch("it is not of this population (its members differ)")
    members = state.get("members")
    if not isinstance(members, list) or len(members) != len(configs):
        raise CheckpointMismatch(f"members: expected a list of {len(configs)}")
    for k, (m, cfg) in enumerate(zip(members, configs, strict=True)):
        if problem := member_problem(m, cfg):
            raise CheckpointMismatch(f"members[{k}]: {problem}")
    unknown = sorted(set(state) - set(own) - set(_ENVELOPE))
    if unknown:
        raise CheckpointMismatch(f"top level: unexpected key {str(unknown[0])[:40]!r}")
    expected = {**own, "members": members}  # the members: checked above
    found = {k: v for k, v in state.items() if k in expected}
    problem = mismatch(
        expected, found, free_dims=lambda at: (1,) if at.startswith("replay.data.") else ())
    if problem:
        raise CheckpointMismatch(problem)
    replay = state["replay"]
    fills = {int(t.shape[1]) for t in replay["data"].values()}
    if len(fills) != 1 or fills.pop() > capacity or bool((replay["size"] < 0).any()) or \
            bool((replay["size"] > capacity).any()) or \
            bool((replay["cursor"] < 0).any()) or bool((replay["cursor"] >= capacity).any()):
        raise CheckpointMismatch(f"replay: fills, sizes or cursors outside the capacity "
                                 f"{capacity}")
    if problem := value_problem(state, [m["status"] == "running" for m in members]):
        raise CheckpointMismatch(problem)


# What a checkpoint holds besides ``Trainer.state_dict``: its format and the members' runs.
_ENVELOPE = ("format", "run_ids")
# Tensors of the state whose rows are members and must be finite for a running member.
_FINITE = ("learner", "optimizers", "replay", "best_actors")


def _tensors(value: Any, where: str) -> list[tuple[str, Any]]:
    if isinstance(value, dict):
        return [t for k, v in value.items() for t in _tensors(v, f"{where}.{k}")]
    if isinstance(value, list | tuple):
        return [t for i, v in enumerate(value) for t in _tensors(v, f"{where}[{i}]")]
    return [(where, value)] if isinstance(value, torch.Tensor) else []


def value_problem(state: dict[str, Any], running: Sequence[bool]) -> str | None:
    """The first value a population cannot have, or None: a non-finite float in a running
    member's row (networks, targets, optimiser moments, replay, best actor), an Adam step
    count that is negative, fractional or above the member's updates, a negative second
    moment, a negative update count. A failed member's rows may be anything (it failed
    because they were not finite)."""
    rows = torch.tensor(list(running), dtype=torch.bool)
    updates = state["updates"]
    if bool((updates < 0).any()):
        return "updates: a negative update count"
    for part in _FINITE:
        for where, t in _tensors(state[part], part):
            if not t.is_floating_point() or t.dim() == 0 or t.shape[0] != len(running):
                continue
            bad = ~torch.isfinite(t[rows]).reshape(int(rows.sum()), -1).all(dim=1)
            if bool(bad.any()):
                return f"{where}: a non-finite value in a running member's row"
    for group, opt in state["optimizers"].items():
        step = opt.get("step") if isinstance(opt, dict) else None
        if isinstance(step, torch.Tensor) and step.shape == updates.shape and bool(
                ((step < 0) | (step != step.round()) | (step > updates)).any()):
            return (f"optimizers.{group}.step: an Adam step count that is negative, "
                    "fractional or above the member's updates")
        for i, sq in enumerate(opt.get("exp_avg_sq", []) if isinstance(opt, dict) else []):
            if isinstance(sq, torch.Tensor) and bool((sq < 0).any()):
                return f"optimizers.{group}.exp_avg_sq[{i}]: a negative second moment"
    return None
