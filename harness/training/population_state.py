"""Whether a checkpoint's state is one of this population's: checked before anything loads.

A population's state (``Trainer.state_dict``) is its members' bookkeeping, their config
hashes, the learner's tensors, the optimisers, the replay and the generators. A state
is refused (:class:`~harness.training.checkpoint.CheckpointMismatch`) unless it has this
population's members, keys, list lengths, tensor dtypes and shapes (a replay buffer's
fill may be anything up to its capacity) and each member's bookkeeping is one a member
can have; a tensor of the wrong shape is refused here rather than broadcast into place.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from harness.config import RunConfig
from harness.training import checkpoint
from harness.training.checkpoint import CheckpointMismatch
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
    expected = {**own, "members": members}  # the members: checked above
    found = {k: v for k, v in state.items() if k in expected}
    problem = checkpoint.mismatch(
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
