"""The dynamic action selection strategy (paper §4.3, Eq. 4–5) as a policy module.

It sits after the algorithm's own exploratory actor and turns its action into the
executed one: ``rate · action + (1 − rate) · Δq``, with Δq the environment's IK guide
(``guide`` in the tensordict) and rate = episode / MAX_EPISODE. Under the ``random``
strategy the rate is 1 and the guide is never read.
"""

from __future__ import annotations

from tensordict import TensorDictBase
from tensordict.nn import TensorDictModuleBase

GUIDE_KEY = "guide"


def blend_rate(strategy: str, episode: int, max_episodes: int) -> float:
    """Eq. 4 for the 1-based ``episode``; 1.0 (the algorithm alone) under ``random``."""
    if strategy == "random":
        return 1.0
    return min(1.0, episode / max_episodes)


class ActionSelection(TensorDictModuleBase):
    """Blend the exploratory action with the IK guide and keep it inside [-1, 1]."""

    def __init__(self, strategy: str, max_episodes: int, action_key: str = "action") -> None:
        super().__init__()
        self.strategy = strategy
        self.max_episodes = max_episodes
        self.action_key = action_key
        self.in_keys = [action_key] + ([GUIDE_KEY] if strategy == "dynamic" else [])
        self.out_keys = [action_key]
        self.rate = blend_rate(strategy, 1, max_episodes)

    def set_episode(self, episode: int) -> None:
        """Set the rate for the 1-based ``episode`` about to run."""
        self.rate = blend_rate(self.strategy, episode, self.max_episodes)

    def forward(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get(self.action_key)
        if self.strategy == "dynamic" and self.rate < 1.0:
            guide = tensordict.get(GUIDE_KEY).to(action.dtype)
            action = self.rate * action + (1.0 - self.rate) * guide
        tensordict.set(self.action_key, action.clamp(-1.0, 1.0))
        return tensordict
