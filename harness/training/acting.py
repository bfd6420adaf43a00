"""The population's exploratory action in a frame (paper Eq. 4–5), one stacked forward.

Each active member's own exploratory action (the algorithm's, with noise drawn from the
member's generator) is blended with its IK guide at its step's rate; members still in
their uniform warm-up (``warmup_steps``) act uniformly at random instead; inactive members
get a zero action and draw nothing. A member whose action is not finite is named in the
result so the loop can fail it. The step's engagement of handover and the warm-up
(:func:`~harness.training.exploration.step_engagement`) goes to ``learner.step_stats``,
which the next update call adds to the episode's means.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from harness.config import RunConfig
from harness.training.algos import Learner
from harness.training.ensemble import constant, per_member
from harness.training.exploration import blend, step_engagement


@torch.no_grad()
def explore(learner: Learner, cfg: RunConfig, gens: Sequence[torch.Generator],
            active: torch.Tensor, warm: torch.Tensor, rate: torch.Tensor, obs: torch.Tensor,
            guide: torch.Tensor) -> tuple[torch.Tensor, list[int]]:
    """``(action [K, act] in [-1, 1], members whose action is not finite)``.

    ``active`` and ``warm`` are ``[K]`` bool (CPU), ``rate [K]`` each member's blend rate
    at this step, ``obs [K, obs]`` and ``guide [K, act]`` the frame's.
    """
    device, k = learner.device, learner.k
    obs = obs if obs.device == device else obs.to(device)
    guide = guide if guide.device == device else guide.to(device)
    active_list = active.tolist()
    # [K, 1, noise]: each member's row drawn as before (the same numbers), no unsqueeze.
    noise = per_member(gens, active_list, (1, learner.explore_noise_dim), device)
    step_rate, rate = rate, (rate if rate.device == device else rate.to(device)).view(-1, 1)
    # One row per member: harness.training.ensemble.memberwise keeps a member's
    # element-wise results the same whatever K is. [K, 1, act] → [K, act] drops a size-1
    # dim: always a view.
    rows = obs.view(k, 1, -1) if obs.is_contiguous() else obs.unsqueeze(1)  # [K, 1, obs]
    action = learner.explore(rows, noise)
    action = action.view(k, action.shape[-1])
    if cfg.noise_after_blend:
        # The exploration's deviation from the greedy action at full weight after the
        # blend (DDPG/TD3: σ noise, not rate · σ; SAC: its sample's), docs/remedies.md
        greedy = learner.greedy(rows)
        greedy = greedy.view(k, greedy.shape[-1])
        action = (blend(greedy, guide, rate) + (action - greedy)).clamp(-1.0, 1.0)
    else:
        action = blend(action, guide, rate)
    warm_list = warm.tolist()
    if any(warm_list):  # uniform-random actions, executed as they are
        uniform = per_member(gens, warm_list, (learner.act_dim,), device, kind="uniform")
        action = torch.where(warm.to(device).view(-1, 1), uniform, action)
    learner.step_stats = step_engagement(learner.configs, active, warm, step_rate)
    # |x| < inf is isfinite(x) (NaN compares false), in fewer ops.
    finite = (action.abs() < constant(math.inf)).all(-1, keepdim=True)
    failed = [m for m, (on, ok) in enumerate(zip(active_list, finite.tolist(), strict=True))
              if on and not ok[0]]
    if not failed and all(active_list) and action.is_contiguous():
        return action, failed  # what the where below would copy, bit for bit
    on = active.to(device).view(-1, 1)
    return torch.where(on & finite, action, torch.zeros((), device=device)), failed
