"""What a trainer tells its caller while a population trains: one object, named phases.

In the shape of BenchMARL's ``Callback``: a trainer (:class:`~harness.training.protocol.
PopulationTrainer`) is given one :class:`Callback` when it is built, fresh or restored
alike, and calls its phases with the trainer's own member indices (0 … K-1):

- :meth:`Callback.on_episode_end` after each recorded episode of a member;
- :meth:`Callback.on_checkpoint` with the population's state once every running member is
  paused between episodes (only when :attr:`Callback.wants_checkpoints`);
- :meth:`Callback.on_member_end` once per member that finishes or fails.

The base class does nothing and asks for no checkpoint: a trainer built without a callback
behaves as one built with ``Callback()``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from harness.training.recorder import Member

EpisodeHook = Callable[[int, int, dict[str, float]], None]


class Callback:
    """The phases of a population's training, each a no-op here; override what you need."""

    #: Whether the trainer checkpoints for this callback: True raises the checkpoint
    #: barrier every ``checkpoint_every`` episodes and hands the state to
    #: :meth:`on_checkpoint`; False never pauses a member and never builds a state.
    wants_checkpoints: ClassVar[bool] = False

    def on_episode_end(self, member: int, episode: int, row: dict[str, float]) -> None:
        """Member ``member`` recorded ``episode`` (1-based) with the episode ``row``."""

    def on_member_end(self, member: int, result: Member) -> None:
        """Member ``member`` ended: ``result.status`` is ``finished`` or ``failed``."""

    def on_checkpoint(self, payload: dict[str, Any]) -> None:
        """The population's state (``state_dict``) at a barrier, to be kept."""


class OnEpisode(Callback):
    """A callback of one phase: ``hook(member, episode, row)`` after each episode."""

    def __init__(self, hook: EpisodeHook) -> None:
        self.hook = hook

    def on_episode_end(self, member: int, episode: int, row: dict[str, float]) -> None:
        """Pass the episode on to the hook."""
        self.hook(member, episode, row)
