"""Adam over member-first tensors that steps only the members in a mask."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.training.ensemble import memberwise


class MaskedAdam:
    """Adam over member-first tensors ``[K, ...]`` that steps only the members in a mask.

    Element-wise the same update as ``torch.optim.Adam`` (no weight decay, no amsgrad);
    the step count is per member, so a member left out of a step (paused, finished,
    failed, or not due, like TD3's delayed actor) keeps its parameters, moments and
    bias correction exactly as they were.
    """

    def __init__(self, params: Sequence[torch.Tensor], lr: float,
                 betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8) -> None:
        self.params = list(params)
        self.lr, self.betas, self.eps = lr, betas, eps
        k = self.params[0].shape[0]
        device = self.params[0].device
        self.step_count = torch.zeros(k, device=device)
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]

    def zero_grad(self) -> None:
        """Drop the gradients (``set_to_none``)."""
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, mask: torch.Tensor) -> None:
        """One Adam step for the members where ``mask`` ([K] bool) is set."""
        b1, b2 = self.betas
        on = mask.to(self.step_count.dtype)
        self.step_count += on
        steps = self.step_count.clamp_min(1.0)
        # Per member: the step size (0 for a member left out) and √(bias correction 2).
        step_size = on * self.lr / (1 - memberwise(lambda s: b1 ** s, steps))
        corr2_sqrt = (1 - memberwise(lambda s: b2 ** s, steps)).sqrt()
        partial = not bool(mask.all())
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            if p.grad is None:
                continue
            shape = (p.shape[0],) + (1,) * (p.dim() - 1)
            g = p.grad
            if partial:  # a member left out may hold a non-finite gradient: never read it
                g = torch.where(mask.view(shape), g, 0.0)
            # The same ops whoever is in the mask (a member's numbers must not depend on
            # the others'); members left out then keep their old moments.
            if partial:
                on_view = mask.view(shape)
                m.copy_(torch.where(on_view, m.lerp(g, 1 - b1), m))
                v.copy_(torch.where(on_view, v.mul(b2).addcmul_(g, g, value=1 - b2), v))
            else:
                m.lerp_(g, 1 - b1)
                v.mul_(b2).addcmul_(g, g, value=1 - b2)
            denom = v.sqrt().div_(corr2_sqrt.view(shape)).add_(self.eps)
            p.sub_(m.div(denom).mul_(step_size.view(shape)))

    def state_dict(self) -> dict[str, object]:
        """Moments and per-member step counts."""
        return {"step": self.step_count.clone(), "exp_avg": [t.clone() for t in self.exp_avg],
                "exp_avg_sq": [t.clone() for t in self.exp_avg_sq]}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` (tensors copied in place, onto this optimiser's device)."""
        self.step_count.copy_(state["step"])  # type: ignore[arg-type]
        for mine, theirs in ((self.exp_avg, state["exp_avg"]),
                             (self.exp_avg_sq, state["exp_avg_sq"])):
            for a, b in zip(mine, theirs, strict=True):  # type: ignore[call-overload]
                a.copy_(b)
