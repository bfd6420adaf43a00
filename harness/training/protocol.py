"""The one interface of a population's trainer: what ``harness.training.runner`` drives.

:class:`~harness.training.trainer.Trainer` (ours, K members in lock-step) and
:class:`~harness.training.peers.PeerTrainer` (stable-baselines3's, a population of one)
both satisfy :class:`PopulationTrainer` (``tests/test_callbacks.py`` checks it).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Protocol, runtime_checkable

from harness.config import RunConfig
from harness.training.callbacks import Callback
from harness.training.recorder import Member, MemberSink


@runtime_checkable
class PopulationTrainer(Protocol):
    """K members trained together; member ``k`` of the trainer is ``configs[k]``.

    ``members`` is each member's bookkeeping (what a checkpoint holds of it); ``sinks``
    where each member's record goes (None: nowhere), read when :meth:`run` starts and at
    each checkpoint, so a restored trainer may be given its sinks after it is built.
    """

    members: list[Member]
    sinks: list[MemberSink | None]

    @classmethod
    def fresh(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None], *,
              callback: Callback | None = None) -> PopulationTrainer:
        """A population at its first episode."""
        ...

    @classmethod
    def from_checkpoint(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None],
                        state: dict[str, Any], *,
                        callback: Callback | None = None) -> PopulationTrainer:
        """A population restored from :meth:`state_dict` (same configs, same order)."""
        ...

    def run(self) -> list[Member]:
        """Train every running member to its last episode; return the members."""
        ...

    def skip(self, member: int, reason: str) -> None:
        """Leave a member out of this population (e.g. finished meanwhile elsewhere)."""
        ...

    def state_dict(self) -> dict[str, Any]:
        """Everything that determines the rest of the run."""
        ...
