"""The one training loop (paper Algorithm 1), for a population of K members in lock-step.

Every frame, the population acts (each member's exploratory action blended with its IK
guide, Eq. 4–5: ``harness.training.acting``) and every active member's env steps once
(``harness.training.rollout``); each active member stores its executed transition and,
once its buffer holds more than one batch, gets one gradient update — all members' in
one stacked call. A single run is a population of one.

Members are independent: each has its own env seed stream, replay buffer, random
generator (initial weights, exploration noise, replay sampling, SAC/TD3 update noise),
episode counter, blend rate, noise σ and α, and its own Adam step count. A member is
*active* in a frame unless it is paused at a checkpoint barrier, finished or failed; an
inactive member neither steps, nor stores, nor draws random numbers, nor moves its
parameters, so its curve is the one it would have alone.

Checkpoints need every member at an episode boundary (an env mid-episode cannot be
saved): when one is due, members pause as their episode ends until all have, and the
population is saved then.

Longer than 300 lines because the Trainer's setup, loop, stacked update and checkpoint
barrier are still one class; issue 25 splits it into small builders.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
import torch

from harness.config import RunConfig, check_device
from harness.training import checkpoint
from harness.training.acting import explore
from harness.training.algos import LEARNERS, Learner
from harness.training.checkpoint import CheckpointMismatch
from harness.training.ensemble import MaskedAdam, member_generators, per_member
from harness.training.exploration import blend_rate
from harness.training.policy_io import learner_snapshots
from harness.training.population_env import STATS, MemberEnvs
from harness.training.recorder import (
    DIAGNOSTICS,
    LOSS_GROUPS,
    LOSSES,
    EpisodeSums,
    Member,
    MemberSink,
    Recorder,
)
from harness.training.replay_buffer import MemberReplay
from harness.training.rollout import LockStepRollout

logging.getLogger("torchrl").setLevel(logging.WARNING)



def resolve_device(name: str) -> str:
    """``auto`` → cuda when available, else cpu; anything else is checked and returned."""
    return check_device(name)


def _member_problem(m: Any, cfg: RunConfig) -> str | None:
    """Why a checkpoint's member entry cannot be this config's :class:`Member`, or None."""
    names = set(Member.__dataclass_fields__)
    if not isinstance(m, dict) or set(m) != names:
        return f"expected the fields {', '.join(sorted(names))}"
    episode = m["episode"]
    if type(episode) is not int or not 1 <= episode <= cfg.episodes:
        return f"episode must be an int in [1, {cfg.episodes}]"
    if m["status"] not in ("running", "finished", "failed", "skipped") or \
            not isinstance(m["reason"], str):
        return "status or reason is not one a member has"
    for name in ("rows", "evals"):
        rows = m[name]
        if not isinstance(rows, list) or len(rows) > episode or not all(
                isinstance(r, dict) and all(isinstance(k, str) and isinstance(v, int | float)
                                            for k, v in r.items()) for r in rows):
            return f"{name} must be at most {episode} mappings of names to numbers"
    return None


class Trainer:
    """K members of one algorithm trained in lock-step; see the module docstring.

    Build with :meth:`fresh` or :meth:`from_checkpoint`; :meth:`state_dict` covers
    everything the run needs to continue exactly (networks, targets, optimisers, replay,
    generators, per-member bookkeeping).
    """

    def __init__(self, configs: Sequence[RunConfig], sinks: Sequence[MemberSink], *,
                 save: Callable[[dict[str, Any]], None] | None = None,
                 on_episode: Callable[[int, int, dict[str, float]], None] | None = None,
                 on_member_end: Callable[[int, Member], None] | None = None) -> None:
        self.configs, self.sinks = list(configs), list(sinks)
        self.cfg = self.configs[0]
        self.k = len(self.configs)
        self.save, self.on_episode, self.on_member_end = save, on_episode, on_member_end
        torch.set_num_threads(self.cfg.threads)
        self.device = torch.device(resolve_device(self.cfg.device))
        self.members = [Member() for _ in self.configs]
        self.gens = member_generators([c.seed for c in self.configs], self.device)
        # The specs of one env fix the networks' shapes.
        probe = MemberEnvs(self.configs[:1], [0])
        obs_dim, act_dim = probe.obs_dim, probe.act_dim
        probe.close()
        self.learner: Learner = LEARNERS[self.cfg.algo](self.configs, obs_dim, act_dim,
                                                        self.device, self.gens)
        self.optimizers = {g: MaskedAdam(p, lr=self.cfg.lr)
                           for g, p in self.learner.groups().items()}
        capacity = min(self.cfg.buffer_size, self.cfg.episodes * self.cfg.max_steps)
        self.replay = MemberReplay(self.k, capacity, obs_dim, act_dim, self.device,
                                   next_guide=self.cfg.bootstrap_guide)
        self.updates = torch.zeros(self.k, dtype=torch.long)
        # Env steps per member, over the run and in the running episode (from the rows
        # after a restore: checkpoints are taken at episode boundaries).
        self.env_steps = torch.zeros(self.k, dtype=torch.long)
        self.episode_steps = torch.zeros(self.k, dtype=torch.long)
        self.barrier = False
        self._paused: set[int] = set()
        self.pending_failures: list[tuple[int, str]] = []
        self._reset_loss_sums()
        self._refresh()

    # -- constructors and state -------------------------------------------------------
    @classmethod
    def fresh(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink],
              **kwargs: Any) -> Trainer:
        """A population at its first episode."""
        return cls(configs, sinks, **kwargs)

    @classmethod
    def from_checkpoint(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink],
                        state: dict[str, Any], **kwargs: Any) -> Trainer:
        """A population restored from :meth:`state_dict` (same configs, same order)."""
        trainer = cls(configs, sinks, **kwargs)
        trainer.load_state_dict(state)
        return trainer

    def state_dict(self) -> dict[str, Any]:
        """Everything that determines the rest of the run."""
        return {
            "members": [asdict(m) for m in self.members],
            "config_hashes": [c.config_hash() for c in self.configs],
            "learner": self.learner.flat_state(),
            "optimizers": {g: o.state_dict() for g, o in self.optimizers.items()},
            "replay": self.replay.state_dict(), "updates": self.updates.clone(),
            "generators": [g.get_state() for g in self.gens],
        }

    def check_state(self, state: Any) -> None:
        """Raise :class:`~harness.training.checkpoint.CheckpointMismatch` unless ``state`` is a
        :meth:`state_dict` of this population; nothing is changed.

        Checked against this population's own state: the same members, keys, list lengths,
        tensor dtypes and shapes (a replay buffer's fill may be anything up to its
        capacity), and each member's bookkeeping. A tensor of the wrong shape is refused
        here rather than broadcast into place by ``copy_``.
        """
        if not isinstance(state, dict):
            raise CheckpointMismatch(f"expected a mapping, found {type(state).__name__}")
        if state.get("config_hashes") != [c.config_hash() for c in self.configs]:
            raise CheckpointMismatch("it is not of this population (its members differ)")
        members = state.get("members")
        if not isinstance(members, list) or len(members) != self.k:
            raise CheckpointMismatch(f"members: expected a list of {self.k}")
        for k, (m, cfg) in enumerate(zip(members, self.configs, strict=True)):
            if problem := _member_problem(m, cfg):
                raise CheckpointMismatch(f"members[{k}]: {problem}")
        expected = {**self.state_dict(), "members": members}  # the members: checked above
        found = {k: v for k, v in state.items() if k in expected}
        problem = checkpoint.mismatch(
            expected, found, free_dims=lambda at: (1,) if at.startswith("replay.data.") else ())
        if problem:
            raise CheckpointMismatch(problem)
        replay = state["replay"]
        fills = {int(t.shape[1]) for t in replay["data"].values()}
        capacity = self.replay.capacity
        if len(fills) != 1 or fills.pop() > capacity or bool((replay["size"] < 0).any()) or \
                bool((replay["size"] > capacity).any()) or \
                bool((replay["cursor"] < 0).any()) or bool((replay["cursor"] >= capacity).any()):
            raise CheckpointMismatch(f"replay: fills, sizes or cursors outside the capacity "
                                     f"{capacity}")

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (checked first by :meth:`check_state`).

        A checkpoint of the right structure whose contents still cannot be restored (e.g. a
        generator state of random bytes) raises :class:`~harness.training.checkpoint.
        CheckpointMismatch` too, so it is refused and kept like any other.
        """
        self.check_state(state)
        try:
            self._restore_state(state)
        except (RuntimeError, ValueError, TypeError, KeyError, IndexError) as exc:
            raise CheckpointMismatch(f"its contents cannot be restored: "
                                     f"{type(exc).__name__}: {exc}") from exc

    def _restore_state(self, state: dict[str, Any]) -> None:
        self.members = [Member(**m) for m in state["members"]]
        self.env_steps = torch.tensor([int(sum(r["length"] for r in m.rows))
                                       for m in self.members], dtype=torch.long)
        self.learner.load_state_dict(state["learner"])
        for g, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][g])
        self.replay.load_state_dict(state["replay"])
        self.updates.copy_(state["updates"])
        for g, s in zip(self.gens, state["generators"], strict=True):
            g.set_state(s)
        self._refresh()

    def skip(self, member: int, reason: str) -> None:
        """Leave a member out of this population (e.g. finished meanwhile elsewhere)."""
        self.members[member].status, self.members[member].reason = "skipped", reason
        self._refresh()

    # -- per-member schedule ------------------------------------------------------------
    def _refresh(self) -> None:
        """Active mask, blend rates and noise σ from the members' state."""
        self.active = torch.tensor([m.status == "running" for m in self.members])
        if self.barrier:
            self.active &= torch.tensor([k in self._paused for k in range(self.k)]).logical_not()
        self.rates = torch.tensor([blend_rate(c.strategy, m.episode, c.max_episode)
                                   for c, m in zip(self.configs, self.members, strict=True)])
        self.learner.rate = self.rates.to(self.device)
        for k, m in enumerate(self.members):
            self.learner.set_episode(k, m.episode)

    def step_rates(self) -> torch.Tensor:
        """Each member's blend rate at this step ``[K]``: the episode's (Eq. 4), or under
        ``handover`` 0 (the guide alone) for the first round((1 − rate) · max_steps) steps
        of the episode and 1 (the policy alone) after (JSRL; docs/remedies.md)."""
        handover = [c.strategy == "handover" for c in self.configs]
        if not any(handover):
            return self.rates
        h = torch.tensor([round((1.0 - float(r)) * c.max_steps)
                          for r, c in zip(self.rates, self.configs, strict=True)])
        policy = (self.episode_steps >= h).to(self.rates.dtype)
        return torch.where(torch.tensor(handover), policy, self.rates)

    def _reset_loss_sums(self) -> None:
        self.means = _EpisodeMeans(self.k, self.device)

    # -- one update -----------------------------------------------------------------
    def _update(self) -> None:
        can = self.active & (self.replay.size > self.cfg.batch_size) & (
            self.env_steps >= self.cfg.warmup_steps)
        if not bool(can.any()):
            return
        self.updates += can.long()
        due_cpu = self.learner.due(self.updates, can)
        due = {g: m.to(self.device) for g, m in due_cpu.items()}
        batch = self.replay.sample(self.cfg.batch_size, can.tolist(), self.gens)
        noise = None
        if self.learner.noise_dim:
            noise = per_member(self.gens, can.tolist(),
                               (self.cfg.batch_size, self.learner.noise_dim), self.device)
        groups = [g for g in self.optimizers if bool(due_cpu[g].any())]
        phases = [groups]
        if getattr(self.cfg, "update_order", "simultaneous") == "critic_first":
            phases = [[g for g in groups if g == "critic"], [g for g in groups if g != "critic"]]
        for phase in phases:
            if phase:
                self._step_groups(batch, noise, phase, due)
        self.learner.soft_update(due["target"], self.cfg.tau)

    def _step_groups(self, batch: dict[str, torch.Tensor], noise: torch.Tensor | None,
                     groups: list[str], due: dict[str, torch.Tensor]) -> None:
        losses = self.learner.losses(batch, noise if noise is not None else torch.empty(0),
                                     groups)
        bad = torch.zeros(self.k, dtype=torch.bool, device=self.device)
        for g, value in losses.items():
            bad |= due[g] & ~torch.isfinite(value)
        if bool(bad.any()):
            for k in torch.nonzero(bad.cpu()).flatten().tolist():
                names = [g for g, v in losses.items() if not math.isfinite(float(v[k].detach()))]
                self.pending_failures.append(
                    (k, f"non-finite {names[0]} loss ({float(losses[names[0]][k].detach())}) at "
                        f"update {int(self.updates[k])}, episode {self.members[k].episode}"))
            due = {g: m & ~bad for g, m in due.items()}
        total = sum(torch.where(due[g], v, 0.0).sum() for g, v in losses.items())
        for g in groups:
            self.optimizers[g].zero_grad()
        total.backward()  # type: ignore[union-attr]
        with torch.no_grad():
            for g in LOSS_GROUPS:
                if g in losses:
                    self.means.add(f"loss_{g}", losses[g].detach(), due[g])
                    self.means.add(f"grad_{g}", _grad_norm(self.optimizers[g].params), due[g])
            for name, (g, value) in self.learner.stats.items():
                if g in losses:
                    self.means.add(name, value, due[g])
            self.learner.stats = {}
        for g in groups:
            self.optimizers[g].step(due[g])
            self.learner.after_step(g, due[g])

    # -- the loop ---------------------------------------------------------------------
    def run(self) -> list[Member]:
        """Train every running member to its last episode; return the members."""
        env = MemberEnvs(self.configs, [m.episode - 1 for m in self.members])
        rollout = LockStepRollout(env, self.device, next_guide=self.cfg.bootstrap_guide)
        # The members' record; a restored member's health verdict so far is rebuilt from
        # its rows (its tags were set back then).
        self.recorder = Recorder(self.configs, self.sinks, self.members, self._greedy,
                                 on_episode=self.on_episode, on_member_end=self.on_member_end,
                                 snapshot=learner_snapshots(self.learner))
        acc = EpisodeSums(self.configs)
        try:
            while any(m.status == "running" for m in self.members):
                frame = rollout.step(self.act(rollout.obs, rollout.guide),
                                     self.active.numpy().copy())
                stepped = torch.from_numpy(frame.stepped)
                self.replay.add(frame.transition, stepped.to(self.device))
                self.env_steps += stepped.long()
                self.episode_steps += stepped.long()
                self._update()
                acc.add(frame.reward, frame.stats, frame.stepped)
                done = np.flatnonzero(frame.done).tolist()
                self.episode_steps[done] = 0
                for k in done:
                    self._end_episode(k, acc.finish(k, float(self.rates[k]),
                                                    self._explore_value(k), self._losses(k)))
                self._fail_pending()
                self._maybe_checkpoint()
                self._refresh()
        finally:
            rollout.close()
            self.recorder.close()
        return self.members

    def act(self, obs: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        """The population's actions for the frame's ``obs`` and ``guide``
        (``harness.training.acting``); a member whose action is not finite is failed at
        the frame's end."""
        warm = self.active & (self.env_steps < self.cfg.warmup_steps)
        action, failed = explore(self.learner, self.cfg, self.gens, self.active, warm,
                                 self.step_rates(), obs, guide)
        self.pending_failures += [(k, "non-finite action") for k in failed]
        return action

    def _explore_value(self, k: int) -> float:
        return float(self.learner.explore_value()[k])

    def _losses(self, k: int) -> dict[str, float]:
        """The member's loss and diagnostic means over its episode (NaN: no update)."""
        out = self.means.take(k, [*LOSSES, *DIAGNOSTICS])
        out["buffer_fill"] = float(self.replay.size[k]) / self.replay.capacity
        return out

    def _greedy(self, obs: np.ndarray, members: Sequence[int]) -> np.ndarray:
        """Greedy actions of ``members`` for their observations (one stacked forward)."""
        full = torch.zeros(self.k, 1, self.learner.obs_dim, device=self.device)
        rows = torch.tensor(list(members), device=self.device)
        full[rows] = torch.as_tensor(obs, dtype=torch.float32, device=self.device).unsqueeze(1)
        with torch.no_grad():
            actions = self.learner.greedy(full)[rows, 0]
        return actions.clamp(-1.0, 1.0).cpu().numpy()

    def _end_episode(self, k: int, row: dict[str, float]) -> None:
        m, cfg = self.members[k], self.configs[k]
        stop = self.recorder.episode_end(k, row)
        if stop:
            self.pending_failures.append((k, stop))
        if m.episode >= cfg.episodes:
            self.recorder.finish(k)
            return
        if m.episode % cfg.checkpoint_every == 0 and self.save is not None:
            self.barrier = True
        m.episode += 1
        if self.barrier:
            self._paused.add(k)

    def _fail_pending(self) -> None:
        for k, reason in self.pending_failures:
            self.recorder.fail(k, reason)
        self.pending_failures = []

    def _maybe_checkpoint(self) -> None:
        if not self.barrier:
            return
        running = {k for k, m in enumerate(self.members) if m.status == "running"}
        if running <= self._paused:
            for sink, m in zip(self.sinks, self.members, strict=True):
                if m.status == "running":
                    sink.flush()  # the store holds every episode the checkpoint covers
            if running and self.save is not None:
                self.save(self.state_dict())
                for k in running:
                    self.sinks[k].heartbeat()
            self.barrier = False
            self._paused = set()


def _grad_norm(params: Sequence[torch.Tensor]) -> torch.Tensor:
    """Per member: the 2-norm of the gradient over a group's member-first parameters."""
    total = None
    for p in params:
        if p.grad is not None:
            sq = p.grad.pow(2).flatten(1).sum(-1)
            total = sq if total is None else total + sq
    return total.sqrt() if total is not None else torch.zeros(params[0].shape[0])


class _EpisodeMeans:
    """Per-member running sums over the episode, kept on the device (no sync per update)."""

    def __init__(self, k: int, device: torch.device) -> None:
        self.k, self.device = k, device
        self.sums: dict[str, torch.Tensor] = {}
        self.counts: dict[str, torch.Tensor] = {}

    def add(self, name: str, values: torch.Tensor, mask: torch.Tensor) -> None:
        if name not in self.sums:
            self.sums[name] = torch.zeros(self.k, device=self.device)
            self.counts[name] = torch.zeros(self.k, device=self.device)
        self.sums[name] += torch.where(mask, values.to(torch.float32), 0.0)
        self.counts[name] += mask.to(torch.float32)

    def take(self, k: int, names: Sequence[str]) -> dict[str, float]:
        """Means of member ``k`` (NaN where nothing was added), then its sums reset."""
        out = {}
        for name in names:
            n = float(self.counts[name][k]) if name in self.counts else 0.0
            out[name] = float(self.sums[name][k]) / n if n else math.nan
            if name in self.sums:
                self.sums[name][k] = 0.0
                self.counts[name][k] = 0.0
        return out


assert STATS == EpisodeSums.LAYOUT  # the env's stats layout is what the sums read
