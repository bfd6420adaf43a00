"""What a population's training will do, decided before any run is touched.

:func:`plan_population` reads the store and the population's checkpoint and returns a
:class:`PopulationPlan`: which of the caller's configs the trainer trains (its members, by
their positions in the caller's list), which are already FINISHED (skipped, with their
runs), the MLflow run each member trains in (a checkpoint's, or a KILLED run to reopen),
which members open a run, the checkpoint's path and its checked state (or None).

Two plans exist. A *resumed* plan (a checkpoint whose run ids the store vouches for) has
every config as a member, in the caller's order, since the checkpoint holds them all; a
member that is FINISHED, or whose run is no longer RUNNING or KILLED, opens no run. A
*fresh* plan leaves the FINISHED configs out. A checkpoint refused (by the store here, or
by the trainer's own check later: :func:`refuse`) is kept aside and the plan is fresh.
"""

from __future__ import annotations

import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from harness.config import RunConfig
from harness.store.state_uri import StateLocation
from harness.store.tracking import existing_runs, run_status
from harness.training.checkpointing import (
    CheckpointRefused,
    checkpoint_path,
    load_checked,
    move_aside,
)

# The statuses of a run a member may train in again (an orphan's RUNNING, or KILLED).
REOPENABLE = ("RUNNING", "KILLED")


@dataclass(frozen=True)
class PopulationPlan:
    """One population's training, decided; trainer member ``i`` is the caller's config
    ``positions[i]``.

    Invariants: ``positions`` is increasing; a fresh plan's positions are the configs not
    in ``done``, a resumed plan's are all of them; ``run_ids`` and ``members`` have one
    entry per position; ``opens`` lists the trainer indices whose runs are started (a
    subset of those not in ``done``).
    """

    configs: tuple[RunConfig, ...]  # the caller's list
    experiment: str
    reopen: tuple[str | None, ...] | None  # the caller's runs to reopen, per config
    done: Mapping[int, str]  # caller position → its FINISHED run id (nothing trained)
    positions: tuple[int, ...]  # trainer index → caller position
    run_ids: tuple[str | None, ...]  # trainer index → the run it trains in (None: a new one)
    opens: tuple[int, ...]  # the trainer indices whose runs are started
    path: StateLocation  # the population's checkpoint (written at each barrier)
    state: dict[str, Any] | None  # the checked checkpoint to restore, or None: fresh

    @property
    def members(self) -> list[RunConfig]:
        """The trainer's configs, in trainer order."""
        return [self.configs[k] for k in self.positions]

    @property
    def hashes(self) -> list[str]:
        """The members' config hashes (the checkpoint's manifest)."""
        return [c.config_hash() for c in self.members]

    @property
    def index(self) -> dict[int, int]:
        """Caller position → trainer index, for the configs the trainer holds."""
        return {k: i for i, k in enumerate(self.positions)}

    @property
    def nothing_to_train(self) -> bool:
        """Whether every config is already FINISHED (no trainer is built)."""
        return all(k in self.done for k in self.positions)


def plan_population(configs: Sequence[RunConfig], experiment: str, uri: str, *,
                    reopen: Sequence[str | None] | None = None) -> PopulationPlan:
    """The plan of ``configs`` in ``experiment`` of the store at ``uri``.

    ``reopen`` (per config) is a KILLED run that left no checkpoint: a member of a fresh
    plan trains in it again while it is still KILLED (or an orphan's RUNNING). A
    checkpoint the store does not vouch for is refused (:func:`refuse`): kept aside, with
    a warning, and the plan is fresh.
    """
    configs = tuple(configs)
    found = existing_runs(experiment, uri)
    done = {k: run.run_id for k, c in enumerate(configs)
            for run in found.get(c.config_hash(), []) if run.status == "FINISHED"}
    path = checkpoint_path(experiment, configs)
    reopened = tuple(reopen) if reopen is not None else None
    try:
        state = load_checked(path, uri, experiment, configs)
    except CheckpointRefused as exc:
        _set_aside(path, exc, len(configs))
        state = None
    if not state:
        return _fresh(configs, experiment, reopened, done, uri)
    positions = tuple(range(len(configs)))
    run_ids = tuple(state["run_ids"])
    opens = tuple(i for i, k in enumerate(positions)
                  if k not in done and run_status(run_ids[i], uri) in REOPENABLE)
    return PopulationPlan(configs, experiment, reopened, done, positions, run_ids, opens,
                          path, state)


def refuse(plan: PopulationPlan, exc: CheckpointRefused, uri: str) -> PopulationPlan:
    """The fresh plan once the trainer refused ``plan``'s checkpoint (``exc``): the file
    is kept aside with the reason and a warning, and no run has been touched."""
    _set_aside(plan.path, exc, len(plan.configs))
    return _fresh(plan.configs, plan.experiment, plan.reopen, plan.done, uri)


def _set_aside(path: StateLocation, exc: CheckpointRefused, size: int) -> None:
    aside = move_aside(path, str(exc))
    print(f"warning: checkpoint {path} refused: {exc}; kept as {aside.name}; the "
          f"population of {size} starts from episode 0", file=sys.stderr, flush=True)


def _fresh(configs: tuple[RunConfig, ...], experiment: str,
           reopen: tuple[str | None, ...] | None, done: Mapping[int, str],
           uri: str) -> PopulationPlan:
    positions = tuple(k for k in range(len(configs)) if k not in done)
    run_ids = tuple(reopen[k] if reopen and run_status(reopen[k], uri) in REOPENABLE
                    else None for k in positions)
    path = checkpoint_path(experiment, [configs[k] for k in positions])
    return PopulationPlan(configs, experiment, reopen, done, positions, run_ids,
                          tuple(range(len(positions))), path, None)
