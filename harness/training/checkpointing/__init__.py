"""A population's checkpoint, from the barrier that makes one to the checks that trust one.

``checkpoint`` (the file: where, its bytes, atomic save, load with its digest checked,
set aside when refused), ``barrier`` (every member paused between episodes before a
save), ``population_state`` (a state's structure and values against the population) and
``resume`` (a checkpoint's run ids against the store, and the restore). Nothing here
imports a trainer: :func:`restore` is given the trainer class to build.
"""

from harness.training.checkpointing.barrier import CheckpointBarrier
from harness.training.checkpointing.checkpoint import (
    FORMAT,
    MAGIC,
    MANIFEST,
    CheckpointMismatch,
    CheckpointRefused,
    checkpoint_path,
    move_aside,
    population_key,
    populations,
)
from harness.training.checkpointing.population_state import check_state
from harness.training.checkpointing.resume import load_checked, restore

__all__ = [
    "FORMAT", "MAGIC", "MANIFEST", "CheckpointBarrier", "CheckpointMismatch",
    "CheckpointRefused", "check_state", "checkpoint_path", "load_checked", "move_aside",
    "population_key", "populations", "restore",
]
