"""The dynamic action selection strategy (paper §4.3, Eq. 4–5).

The executed action is ``rate · action + (1 − rate) · Δq``, clipped to [-1, 1], with
``action`` the algorithm's own exploratory action, Δq the environment's IK guide and
rate = episode / MAX_EPISODE (1-based episodes, so the last episode is the algorithm's
alone). Under the ``random`` strategy the rate is 1: the guide has no weight.

:func:`step_engagement` says, per step, whether two of the remedies acted: ``handover``
(the guide led) and ``warmup_steps`` (the action was uniform).
"""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.config import RunConfig
from harness.contract import ENGAGE_GUIDE, ENGAGE_WARMUP
from harness.training.ensemble import constant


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
    one = constant(1.0)  # the float32 scalar 1.0 becomes, without its wrap and cast
    mixed = rate * action + (one - rate) * guide
    return torch.where(rate >= one, action, mixed).clamp(-1.0, 1.0)


def step_engagement(configs: Sequence[RunConfig], active: torch.Tensor, warm: torch.Tensor,
                    rate: torch.Tensor) -> dict[str, tuple[torch.Tensor, torch.Tensor]]:
    """The step's engagement of ``handover`` and the warm-up: name → ([K] 0/1 values,
    [K] bool members it counts for); empty when neither remedy is on.

    ``engage_guide`` (handover members): the guide led, its step rate below 1 (0 under
    handover: the guide alone) and no uniform warm-up action in its place.
    ``engage_warmup`` (every member, with ``warmup_steps``): the action was uniform.
    ``active``, ``warm`` ``[K]`` bool and ``rate [K]`` as :func:`harness.training.acting.
    explore` takes them; the per-episode means are over the members' steps."""
    out: dict[str, tuple[torch.Tensor, torch.Tensor]] = {}
    flags = [c.strategy == "handover" for c in configs]
    if any(flags):
        handover = torch.tensor(flags)
        led = (rate.view(-1).cpu() < 1.0) & ~warm
        out[ENGAGE_GUIDE] = (led.to(torch.float32), active & handover)
    if configs[0].warmup_steps > 0:  # shared by the members (SHARED_FIELDS)
        out[ENGAGE_WARMUP] = (warm.to(torch.float32), active.clone())
    return out
