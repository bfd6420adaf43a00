"""The dynamic action selection strategy (paper §4.3, Eq. 4–5).

The executed action is ``rate · action + (1 − rate) · Δq``, clipped to [-1, 1], with
``action`` the algorithm's own exploratory action, Δq the environment's IK guide and
rate = episode / MAX_EPISODE (1-based episodes, so the last episode is the algorithm's
alone). Under the ``random`` strategy the rate is 1: the guide has no weight.
"""

from __future__ import annotations

import torch


def blend_rate(strategy: str, episode: int, max_episodes: int) -> float:
    """Eq. 4 for the 1-based ``episode``; 1.0 (the algorithm alone) under ``random``."""
    if strategy == "random":
        return 1.0
    return min(1.0, episode / max_episodes)


def blend(action: torch.Tensor, guide: torch.Tensor, rate: torch.Tensor) -> torch.Tensor:
    """Eq. 5 per member: ``rate [K, 1]`` weighs the action, ``1 − rate`` the guide.

    Where the rate is 1 the guide is not read at all (``torch.where``), so a ``random``
    member's guide, whatever it holds, cannot leak into its action.
    """
    mixed = rate * action + (1.0 - rate) * guide
    return torch.where(rate >= 1.0, action, mixed).clamp(-1.0, 1.0)
