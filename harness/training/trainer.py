"""The one training loop (paper Algorithm 1), for a population of K members in lock-step.

Every frame, the population acts (each active member's exploratory action blended with
its IK guide, Eq. 4–5: ``harness.training.acting``), every active member's env steps
once (``harness.training.rollout``), each stores its executed transition and, once its
buffer holds more than one batch, gets one gradient update — all members' in one
stacked call (``harness.training.update``). A single run is a population of one.

Members are independent: each has its own env seed stream, replay buffer, random
generator (initial weights, exploration noise, replay sampling, SAC/TD3 update noise),
episode counter, blend rate, noise σ and α, and its own Adam step count. A member is
*active* in a frame unless it is paused at a checkpoint barrier, finished or failed
(``harness.training.schedule``); an inactive member neither steps, nor stores, nor draws
random numbers, nor moves its parameters, so its curve is the one it would have alone.

Checkpoints need every member at an episode boundary (``harness.training.checkpointing.
barrier``); what a checkpoint must hold to be restored is checked by
``harness.training.checkpointing.population_state``. The record of each member (metrics,
evaluations, health, tables) is the :class:`~harness.training.recorder.Recorder`'s; the
caller follows the phases through one :class:`~harness.training.callbacks.Callback`.
"""

from __future__ import annotations

import logging
from collections.abc import Sequence
from dataclasses import asdict
from typing import Any

import numpy as np
import torch

from harness.config import RunConfig, check_device
from harness.training.acting import explore
from harness.training.algos import LEARNERS, Learner
from harness.training.callbacks import Callback
from harness.training.checkpointing import population_state
from harness.training.checkpointing.barrier import CheckpointBarrier
from harness.training.checkpointing.checkpoint import CheckpointMismatch
from harness.training.ensemble import member_generators
from harness.training.policy_io import StackedBestActors, learner_policy, learner_snapshots
from harness.training.population_env import STATS, MemberEnvs
from harness.training.recorder import DIAGNOSTICS, LOSSES, EpisodeSums, Member, MemberSink, Recorder
from harness.training.replay_buffer import MemberReplay
from harness.training.rollout import LockStepRollout
from harness.training.schedule import MemberSchedule
from harness.training.update import StackedUpdate, make_optimizers

logging.getLogger("torchrl").setLevel(logging.WARNING)


# -- the builders ------------------------------------------------------------------------
def make_learner(configs: Sequence[RunConfig], device: torch.device,
                 gens: Sequence[torch.Generator]) -> Learner:
    """The members' stacked networks, shaped by the specs of one env."""
    probe = MemberEnvs(list(configs)[:1], [0])
    obs_dim, act_dim = probe.obs_dim, probe.act_dim
    probe.close()
    return LEARNERS[configs[0].algo](list(configs), obs_dim, act_dim, device, gens)


def make_replay(cfg: RunConfig, k: int, learner: Learner) -> MemberReplay:
    """K replay buffers of ``min(buffer_size, episodes × max_steps)`` transitions."""
    capacity = min(cfg.buffer_size, cfg.episodes * cfg.max_steps)
    return MemberReplay(k, capacity, learner.obs_dim, learner.act_dim, learner.device,
                        next_guide=cfg.bootstrap_guide)


def make_rollout(configs: Sequence[RunConfig], members: Sequence[Member],
                 device: torch.device) -> LockStepRollout:
    """The members' envs, each at the episode it runs next."""
    env = MemberEnvs(list(configs), [m.episode - 1 for m in members])
    return LockStepRollout(env, device, next_guide=configs[0].bootstrap_guide)


def make_recorder(trainer: Trainer) -> Recorder:
    """The members' record; a restored member's health verdict so far is rebuilt from its
    rows (its tags were set back then)."""
    return Recorder(trainer.configs, trainer.sinks, trainer.members, trainer._greedy,
                    on_episode=trainer.callback.on_episode_end,
                    on_member_end=trainer.callback.on_member_end,
                    snapshot=learner_snapshots(trainer.learner), best=trainer.best,
                    policy_of=lambda k, snap: learner_policy(trainer.configs[k], snap.tensors,
                                                             snap.obs_dim, snap.act_dim),
                    unrecorded=trainer.learner.unrecorded)


class Trainer:
    """K members of one algorithm trained in lock-step; see the module docstring.

    A :class:`~harness.training.protocol.PopulationTrainer`: build with :meth:`fresh` or
    :meth:`from_checkpoint`, each given the one ``callback``; :meth:`state_dict` covers
    everything the run needs to continue exactly (networks, targets, optimisers, replay,
    generators, per-member bookkeeping).
    """

    def __init__(self, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None], *,
                 callback: Callback | None = None) -> None:
        self.configs, self.sinks = list(configs), list(sinks)
        self.cfg, self.k = self.configs[0], len(self.configs)
        self.callback = callback if callback is not None else Callback()
        self._setup()

    def _setup(self) -> None:
        """The population, piece by piece (each piece's module says what it is)."""
        torch.set_num_threads(self.cfg.threads)
        self.device = torch.device(check_device(self.cfg.device))
        self.members = [Member() for _ in self.configs]
        self.gens = member_generators([c.seed for c in self.configs], self.device)
        self.learner = make_learner(self.configs, self.device, self.gens)
        self.optimizers = make_optimizers(self.learner, self.cfg.lr)
        self.replay = make_replay(self.cfg, self.k, self.learner)
        self.schedule = MemberSchedule(self.configs, self.learner)
        self.update = StackedUpdate(self.cfg, self.learner, self.optimizers, self.replay,
                                    self.gens, lambda k: self.members[k].episode)
        self.barrier = CheckpointBarrier(  # no barrier ever rises without a taker
            self.callback.on_checkpoint if self.callback.wants_checkpoints else None)
        self.best = StackedBestActors(self.learner)  # for the final evaluation
        self.pending_failures: list[tuple[int, str]] = []
        self._refresh()

    # -- the loop ---------------------------------------------------------------------
    def run(self) -> list[Member]:
        """Train every running member to its last episode; return the members."""
        rollout = make_rollout(self.configs, self.members, self.device)
        self.recorder = make_recorder(self)
        sums = EpisodeSums(self.configs)
        try:
            while any(m.status == "running" for m in self.members):
                action = self.act(rollout.obs, rollout.guide)
                frame = rollout.step(action, self.schedule.active.numpy().copy())
                stepped = torch.from_numpy(frame.stepped)
                self.replay.add(frame.transition, stepped.to(self.device))
                self.schedule.stepped(stepped)
                self.pending_failures += self.update(self.schedule.can_update(self.replay.size))
                sums.add(frame.reward, frame.stats, frame.stepped)
                for k in np.flatnonzero(frame.done).tolist():
                    self.schedule.episode_steps[k] = 0
                    self._end_episode(k, sums.finish(k, float(self.schedule.rates[k]),
                                                     self._explore_value(k), self._losses(k)))
                changed = self._fail_pending() | self.barrier.maybe_save(
                    self.members, self.sinks, self.state_dict)
                if changed or frame.done.any():
                    self._refresh()
        finally:
            rollout.close()
            self.recorder.close()
        return self.members

    def act(self, obs: torch.Tensor, guide: torch.Tensor) -> torch.Tensor:
        """The population's actions for the frame's ``obs`` and ``guide`` (a member whose
        action is not finite is failed at the frame's end)."""
        action, failed = explore(self.learner, self.cfg, self.gens, self.schedule.active,
                                 self.schedule.warm(), self.schedule.step_rates(), obs, guide)
        self.pending_failures += [(k, "non-finite action") for k in failed]
        return action

    def _end_episode(self, k: int, row: dict[str, float]) -> None:
        m, cfg = self.members[k], self.configs[k]
        stop = self.recorder.episode_end(k, row)
        if stop:
            self.pending_failures.append((k, stop))
        if m.episode >= cfg.episodes:
            self.recorder.finish(k)
            return
        self.barrier.episode_end(k, m.episode, cfg.checkpoint_every)
        m.episode += 1

    def _fail_pending(self) -> bool:
        failed = bool(self.pending_failures)
        for k, reason in self.pending_failures:
            self.recorder.fail(k, reason)
        self.pending_failures = []
        return failed

    def _refresh(self) -> None:
        self.schedule.refresh(self.members, self.barrier.waiting())

    # -- what the recorder reads --------------------------------------------------------
    def _explore_value(self, k: int) -> float:
        return float(self.learner.explore_value()[k])

    def _losses(self, k: int) -> dict[str, float]:
        """The member's loss and diagnostic means over its episode (NaN: no update)."""
        out = self.update.means.take(k, [*LOSSES, *DIAGNOSTICS])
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

    # -- constructors and state -------------------------------------------------------
    @classmethod
    def fresh(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None], *,
              callback: Callback | None = None) -> Trainer:
        """A population at its first episode."""
        return cls(configs, sinks, callback=callback)

    @classmethod
    def from_checkpoint(cls, configs: Sequence[RunConfig], sinks: Sequence[MemberSink | None],
                        state: dict[str, Any], *, callback: Callback | None = None) -> Trainer:
        """A population restored from :meth:`state_dict` (same configs, same order)."""
        trainer = cls(configs, sinks, callback=callback)
        trainer.load_state_dict(state)
        return trainer

    def state_dict(self) -> dict[str, Any]:
        """Everything that determines the rest of the run."""
        return {
            "members": [asdict(m) for m in self.members],
            "config_hashes": [c.config_hash() for c in self.configs],
            "learner": self.learner.flat_state(),
            "optimizers": {g: o.state_dict() for g, o in self.optimizers.items()},
            "replay": self.replay.state_dict(), "updates": self.update.updates.clone(),
            "generators": [g.get_state() for g in self.gens],
            "best_actors": self.best.state_dict(),
        }

    def check_state(self, state: Any) -> None:
        """Raise :class:`~harness.training.checkpointing.checkpoint.CheckpointMismatch`
        unless ``state`` is a :meth:`state_dict` of this population; nothing is changed
        (``harness.training.checkpointing.population_state``)."""
        population_state.check_state(state, self.configs, self.state_dict(),
                                     self.replay.capacity)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        """Restore :meth:`state_dict` (checked first by :meth:`check_state`).

        A checkpoint of the right structure whose contents still cannot be restored (e.g. a
        generator state of random bytes) raises :class:`~harness.training.checkpointing.
        checkpoint.CheckpointMismatch` too, so it is refused and kept like any other.
        """
        self.check_state(state)
        try:
            self._restore_state(state)
        except (RuntimeError, ValueError, TypeError, KeyError, IndexError) as exc:
            raise CheckpointMismatch(f"its contents cannot be restored: "
                                     f"{type(exc).__name__}: {exc}") from exc

    def _restore_state(self, state: dict[str, Any]) -> None:
        self.members = [Member(**m) for m in state["members"]]
        self.schedule.restore(self.members)
        self.learner.load_state_dict(state["learner"])
        for g, opt in self.optimizers.items():
            opt.load_state_dict(state["optimizers"][g])
        self.replay.load_state_dict(state["replay"])
        self.update.updates.copy_(state["updates"])
        for g, s in zip(self.gens, state["generators"], strict=True):
            g.set_state(s)
        self.best.load_state_dict(state["best_actors"])
        self._refresh()

    def skip(self, member: int, reason: str) -> None:
        """Leave a member out of this population (e.g. finished meanwhile elsewhere)."""
        self.members[member].status, self.members[member].reason = "skipped", reason
        self._refresh()


assert STATS == EpisodeSums.LAYOUT  # the env's stats layout is what the sums read
