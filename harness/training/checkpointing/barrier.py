"""The checkpoint barrier: a population is saved only with every member between episodes.

An env mid-episode cannot be saved, so when a member ends an episode at which a
checkpoint is due, the barrier goes up: from then on each member pauses as its episode
ends, and once every running member is paused the stores are flushed (they hold every
episode the checkpoint covers), the population is saved, and everyone goes on.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

from harness.training.recorder import Member, MemberSink


class CheckpointBarrier:
    """Pauses members at their episode ends while a checkpoint is due; see the module."""

    def __init__(self, save: Callable[[dict[str, Any]], None] | None) -> None:
        self.save = save
        self.up = False
        self.paused: set[int] = set()

    def episode_end(self, k: int, episode: int, every: int) -> None:
        """Member ``k`` ended ``episode`` (not its last): raise the barrier if a checkpoint
        is due after it, and pause the member while the barrier is up."""
        if episode % every == 0 and self.save is not None:
            self.up = True
        if self.up:
            self.paused.add(k)

    def waiting(self) -> set[int] | None:
        """The paused members, or None when no barrier is up."""
        return self.paused if self.up else None

    def maybe_save(self, members: Sequence[Member], sinks: Sequence[MemberSink | None],
                   state: Callable[[], dict[str, Any]]) -> bool:
        """Save ``state()`` once every running member is paused; True when the barrier fell."""
        if not self.up:
            return False
        running = {k for k, m in enumerate(members) if m.status == "running"}
        if not running <= self.paused:
            return False
        for sink, m in zip(sinks, members, strict=True):
            if m.status == "running" and sink is not None:
                sink.flush()  # the store holds every episode the checkpoint covers
        if running and self.save is not None:
            self.save(state())
            for k in running:
                sink = sinks[k]
                if sink is not None:
                    sink.heartbeat()
        self.up = False
        self.paused = set()
        return True
