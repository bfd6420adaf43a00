"""The stacked update: one gradient step for every member that can take one, in one call.

A member updates once its replay holds more than one batch and its warm-up is over
(paper Algorithm 1, one update per env step). Each samples its own batch and noise from
its own generator; the learner's losses are ``[K]`` vectors, so a member whose loss is
not finite is left out of the step (and reported, to be failed) while the others step;
each optimiser group steps only the members that are due (TD3's delayed actor). The
per-episode means of the losses, gradient norms and the learner's diagnostics are kept on
the device (no sync per update) and read once per episode; so are the acting step's
(``learner.step_stats``: handover's and the warm-up's engagement), added at each call.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import torch

from harness.config import RunConfig
from harness.training.algos import Learner
from harness.training.ensemble import per_member
from harness.training.masked_adam import MaskedAdam
from harness.training.recorder import LOSS_GROUPS
from harness.training.replay_buffer import MemberReplay


class EpisodeMeans:
    """Per-member running sums over the episode, kept on the device (no sync per update).

    One row of ``[names, K]`` sums and counts per name; :meth:`add_rows` adds several
    names in one masked ``index_add_`` (each element gets one addition, as ``+=`` would).
    """

    def __init__(self, k: int, device: torch.device) -> None:
        self.k, self.device = k, device
        self.rows: dict[str, int] = {}
        self._indices: dict[tuple[str, ...], torch.Tensor] = {}
        self.sums = torch.zeros(0, k, device=device)
        self.counts = torch.zeros(0, k, device=device)
        self._zero = torch.zeros((), device=device)  # where's 0.0 and 1.0, made once
        self._one = torch.ones((), device=device)

    def _index(self, names: Sequence[str]) -> torch.Tensor:
        key = tuple(names)
        index = self._indices.get(key)  # the same names come at every update
        if index is not None:
            return index
        new = [n for n in names if n not in self.rows]
        if new:
            for n in new:
                self.rows[n] = len(self.rows)
            pad = torch.zeros(len(new), self.k, device=self.device)
            self.sums, self.counts = torch.cat([self.sums, pad]), torch.cat([self.counts, pad])
        index = self._indices[key] = torch.tensor([self.rows[n] for n in names],
                                                  device=self.device)
        return index

    def add_rows(self, names: Sequence[str], values: Sequence[torch.Tensor],
                 masks: Sequence[torch.Tensor]) -> None:
        """Add each ``values[i] [K]`` to name ``names[i]``'s sums for the members in
        ``masks[i]`` (names distinct)."""
        if not names:
            return
        index = self._index(names)
        mask = torch.stack(list(masks))
        stacked = torch.stack([v if v.dtype == torch.float32 else v.to(torch.float32)
                               for v in values])
        self.sums.index_add_(0, index, torch.where(mask, stacked, self._zero))
        self.counts.index_add_(0, index, torch.where(mask, self._one, self._zero))  # 1.0 / 0.0

    def add(self, name: str, values: torch.Tensor, mask: torch.Tensor) -> None:
        """Add ``values [K]`` to the sums of the members in ``mask``."""
        self.add_rows([name], [values], [mask])

    def take(self, k: int, names: Sequence[str]) -> dict[str, float]:
        """Means of member ``k`` (NaN where nothing was added), then its sums reset."""
        out = {}
        for name in names:
            row = self.rows.get(name)
            n = float(self.counts[row, k]) if row is not None else 0.0
            out[name] = float(self.sums[row, k]) / n if n else math.nan
            if row is not None:
                self.sums[row, k] = 0.0
                self.counts[row, k] = 0.0
        return out


def grad_norm(params: Sequence[torch.Tensor]) -> torch.Tensor:
    """Per member: the 2-norm of the gradient over a group's member-first parameters."""
    total = None
    for p in params:
        if p.grad is not None:
            sq = (p.grad * p.grad).flatten(1).sum(-1)  # pow(2)'s kernel is this product
            total = sq if total is None else total + sq
    return total.sqrt() if total is not None else torch.zeros(params[0].shape[0])


def _on(t: torch.Tensor, device: torch.device) -> torch.Tensor:
    """``t`` on ``device`` (no ``to`` op when it is there already)."""
    return t if t.device == device else t.to(device)


def make_optimizers(learner: Learner, lr: float) -> dict[str, MaskedAdam]:
    """One member-masked Adam per optimiser group of the learner (with the learner's
    ``adam_betas`` for a group it names, else Adam's defaults)."""
    return {g: MaskedAdam(p, lr=lr, **({"betas": learner.adam_betas[g]}
                                       if g in learner.adam_betas else {}))
            for g, p in learner.groups().items()}


class StackedUpdate:
    """Algorithm 1's update for K members; :meth:`__call__` is one update step.

    ``updates`` counts each member's updates; ``means`` holds the episode's loss and
    diagnostic sums; ``episode_of(k)`` names a member's episode in a failure's reason.
    """

    def __init__(self, cfg: RunConfig, learner: Learner, optimizers: dict[str, MaskedAdam],
                 replay: MemberReplay, gens: Sequence[torch.Generator],
                 episode_of: Callable[[int], int]) -> None:
        self.cfg, self.learner, self.optimizers, self.replay = cfg, learner, optimizers, replay
        self.gens, self.episode_of = gens, episode_of
        self.device = learner.device
        self.updates = torch.zeros(learner.k, dtype=torch.long)
        self.means = EpisodeMeans(learner.k, self.device)
        self.critic_first = cfg.update_order == "critic_first"
        self._inf = torch.tensor(math.inf, device=self.device)
        self._zero_dev = torch.zeros((), device=self.device)

    def __call__(self, can: torch.Tensor) -> list[tuple[int, str]]:
        """Update the members in ``can`` ([K] bool, CPU); return the members whose loss was
        not finite, with the reason (they were left out of the step)."""
        self._record_steps()
        can_list = can.tolist()  # on the CPU: Python reads it without aten ops
        if not any(can_list):
            return []
        cfg, learner = self.cfg, self.learner
        self.updates += can
        due_cpu = learner.due(self.updates, can)
        due = {g: _on(m, self.device) for g, m in due_cpu.items()}
        batch = self.replay.sample(cfg.batch_size, can_list, self.gens)
        noise = torch.empty(0)
        if learner.noise_dim:
            noise = per_member(self.gens, can_list, (cfg.batch_size, learner.noise_dim),
                               self.device)
        groups = [g for g in self.optimizers if any(due_cpu[g].tolist())]
        phases = [groups]
        if self.critic_first:
            phases = [[g for g in groups if g == "critic"], [g for g in groups if g != "critic"]]
        failures: list[tuple[int, str]] = []
        for phase in phases:
            if phase:
                failures += self._step_groups(batch, noise, phase, due)
        learner.soft_update(due["target"], cfg.tau)
        return failures

    def _step_groups(self, batch: dict[str, torch.Tensor], noise: torch.Tensor,
                     groups: list[str], due: dict[str, torch.Tensor]) -> list[tuple[int, str]]:
        losses = self.learner.losses(batch, noise, groups)
        names = list(losses)
        # [G, K]: every group's loss and mask in one tensor, checked and summed at once.
        values = torch.stack([losses[g] for g in names])
        masks = torch.stack([due[g] for g in names])
        # |x| < inf is isfinite(x) (NaN compares false) in 2 ops, not 11.
        bad = (masks & ~(values.detach().abs() < self._inf)).tolist()
        failures = []
        if any(any(row) for row in bad):
            bad_k = [any(col) for col in zip(*bad, strict=True)]
            for k in (k for k, b in enumerate(bad_k) if b):
                names_k = [g for g, v in losses.items() if not math.isfinite(float(v[k].detach()))]
                failures.append(
                    (k, f"non-finite {names_k[0]} loss ({float(losses[names_k[0]][k].detach())}) "
                        f"at update {int(self.updates[k])}, episode {self.episode_of(k)}"))
            keep = ~torch.tensor(bad_k, device=self.device)
            due = {g: m & keep for g, m in due.items()}
            masks = torch.stack([due[g] for g in names])
        # The members due: their losses' sum, whose gradient is 1 on each (0 elsewhere),
        # the same numbers a sum per group gave.
        total = torch.where(masks, values, self._zero_dev).sum()
        for g in groups:
            self.optimizers[g].zero_grad()
        total.backward()
        self._record(losses, due)
        for g in groups:
            self.optimizers[g].step(due[g])
            self.learner.after_step(g, due[g])
        return failures

    @torch.no_grad()
    def _record_steps(self) -> None:
        """The last acting step's per-member diagnostics into the means (then cleared)."""
        stats = self.learner.step_stats
        if stats:
            self.means.add_rows(list(stats), [_on(v, self.device) for v, _ in stats.values()],
                                [_on(m, self.device) for _, m in stats.values()])
            self.learner.step_stats = {}

    @torch.no_grad()
    def _record(self, losses: dict[str, torch.Tensor], due: dict[str, torch.Tensor]) -> None:
        """The update's losses, gradient norms and the learner's diagnostics into the means."""
        names, values, masks = [], [], []
        for g in LOSS_GROUPS:
            if g in losses:
                names += [f"loss_{g}", f"grad_{g}"]
                values += [losses[g].detach(), grad_norm(self.optimizers[g].params)]
                masks += [due[g], due[g]]
        for name, (g, value) in self.learner.stats.items():
            if g in losses:
                names.append(name)
                values.append(value)
                masks.append(due[g])
        self.means.add_rows(names, values, masks)
        self.learner.stats = {}
