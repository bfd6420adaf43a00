"""Adam over member-first tensors that steps only the members in a mask."""

from __future__ import annotations

from collections.abc import Sequence

import torch

from harness.training.ensemble import MEMBER_BLOCK, constant


def _like(t: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Per-member ``t`` ``[K]`` or ``[K, 1]`` shaped ``[K, 1, ...]`` to broadcast over ``p``
    (itself when it has ``p``'s number of dims already: no view op)."""
    return t if t.dim() == p.dim() else t.view((p.shape[0],) + (1,) * (p.dim() - 1))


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
        # The step counts are column 0 of [K, MEMBER_BLOCK] rows whose other columns stay 1:
        # the rows memberwise would pad them to (ones), so b ** rows gives each member the
        # bias correction it gets alone, without padding at every step.
        self._step_rows = torch.ones(k, MEMBER_BLOCK, device=device)
        self._step_rows[:, 0] = 0.0
        self.step_count = self._step_rows[:, 0]  # [K], a view: what state_dict saves
        self.exp_avg = [torch.zeros_like(p) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p) for p in self.params]
        self._zero = torch.zeros((), device=device)

    def zero_grad(self) -> None:
        """Drop the gradients (``set_to_none``)."""
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self, mask: torch.Tensor) -> None:
        """One Adam step for the members where ``mask`` ([K] bool) is set.

        The constants are float32 CPU scalars (:func:`~harness.training.ensemble.constant`),
        the values the Python floats became: the same kernels on the same numbers.
        """
        b1, b2 = self.betas
        one = constant(1.0)
        on = mask.to(self.step_count.dtype)
        self.step_count += on
        steps = self._step_rows.clamp_min(1.0)  # [K, MEMBER_BLOCK]: padding stays 1
        # Per member, [K, 1]: the step size (0 for a member left out), √(bias correction 2).
        step_size = on.view(-1, 1) * constant(self.lr) / (
            one - torch.pow(constant(b1), steps)[:, :1])
        corr2_sqrt = (one - torch.pow(constant(b2), steps)[:, :1]).sqrt()
        partial = not all(mask.tolist())
        factors: dict[int, tuple[torch.Tensor, ...]] = {}  # per number of dims
        for p, m, v in zip(self.params, self.exp_avg, self.exp_avg_sq, strict=True):
            if p.grad is None:
                continue
            if p.dim() not in factors:
                factors[p.dim()] = (_like(mask, p) if partial else mask, _like(step_size, p),
                                    _like(corr2_sqrt, p))
            on_view, size, corr = factors[p.dim()]  # on_view is read only when partial
            g = p.grad
            if partial:  # a member left out may hold a non-finite gradient: never read it
                g = torch.where(on_view, g, self._zero)
            # The same ops whoever is in the mask (a member's numbers must not depend on
            # the others'); members left out then keep their old moments.
            if partial:
                m.copy_(torch.where(on_view, m.lerp(g, 1 - b1), m))
                v.copy_(torch.where(on_view, v.mul(constant(b2)).addcmul_(g, g, value=1 - b2), v))
            else:
                m.lerp_(g, 1 - b1)
                v.mul_(constant(b2)).addcmul_(g, g, value=1 - b2)
            denom = v.sqrt().div_(corr).add_(constant(self.eps))
            p.sub_(m.div(denom).mul_(size))

    def state_dict(self) -> dict[str, object]:
        """Moments and per-member step counts."""
        # contiguous: a [1] view of stride MEMBER_BLOCK would otherwise keep its stride
        return {"step": self.step_count.clone(memory_format=torch.contiguous_format),
                "exp_avg": [t.clone() for t in self.exp_avg],
                "exp_avg_sq": [t.clone() for t in self.exp_avg_sq]}

    def load_state_dict(self, state: dict[str, object]) -> None:
        """Restore :meth:`state_dict` (tensors copied in place, onto this optimiser's device)."""
        self.step_count.copy_(state["step"])  # type: ignore[arg-type]
        for mine, theirs in ((self.exp_avg, state["exp_avg"]),
                             (self.exp_avg_sq, state["exp_avg_sq"])):
            for a, b in zip(mine, theirs, strict=True):  # type: ignore[call-overload]
                a.copy_(b)
