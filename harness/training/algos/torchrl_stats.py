"""The diagnostics the TorchRL losses give (``harness.contract.LEARNER_DIAGNOSTICS``),
from what their metadata holds: ``q_batch``, ``td_error`` and ``q_policy``."""

from __future__ import annotations

import torch
from torchrl.objectives import LossModule

#: the diagnostics a learner's losses give (``Learner.stats``), beside those the loop
#: computes for every learner (the gradient norms, the buffer's fill)
UPDATE_STATS = ("q_batch", "q_policy", "td_error", "saturation", "entropy")


def critic_stats(pred: torch.Tensor, target: torch.Tensor) -> dict[str, torch.Tensor]:
    """``q_batch`` (Q_1's mean) and ``td_error`` (mean |Q_i − y| over the critics)."""
    return {"q_batch": (pred[0] if pred.dim() > 1 else pred).mean(),
            "td_error": (pred - target).abs().mean()}


def soft_q_policy(loss: LossModule, actor_loss: torch.Tensor, log_prob: torch.Tensor
                  ) -> torch.Tensor:
    """``q_policy`` of a soft actor's loss mean(α log π − min_i Q_i(s, ã)) (SACLoss's,
    CrossQLoss's, which return no Q): mean(α log π) − the loss."""
    return (loss.log_alpha.detach().exp() * log_prob).mean() - actor_loss.detach()
