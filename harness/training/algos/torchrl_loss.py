"""A population learner over any TorchRL ``LossModule``: K members in one ``torch.vmap``.

Each member's loss module is built by a :class:`~harness.training.algos.torchrl_factories.
LossFactory` with the global generator seeded from the member's own (so member k starts
from the same weights whatever K is); ``TensorDict.from_modules`` stacks the K modules'
parameters, kept as flat ``[K, P]`` rows (:class:`~harness.training.algos.torchrl_layout.
FlatLayout`). An update is one call ``torch.vmap(f, (0, 0))(params, batch)`` where ``f``
swaps member k's parameters into a template loss (``params.to_module(template)``) and
returns the factory's loss terms; the batch is a TensorDict ``[K, B]`` with TorchRL's keys
over the replay's ``[K, B, ...]`` tensors (no copy per member). The loop then steps each
group's member-masked Adam and moves the targets by the masked soft update (``lerp_`` on
the flat rows), exactly as for the native learners. A loss with buffers (CrossQ's
BatchRenorm statistics, the layout's *state*) writes them into a copy during the update;
``after_step("critic", due)`` keeps the copy's rows of the members whose critic stepped,
so a paused (or failed) member's statistics stay as they were.

Where member = alone holds, and where not:

- Random draws: every draw of an update (TD3's target smoothing, SAC's, REDQ's and
  CrossQ's reparameterised samples) and of acting is the member's own generator's (drawn by the
  loop, passed in through the batch), and the initial weights come from it: a member draws
  the same numbers whatever K is, and a paused member draws none. The only other draw is
  TD3Loss's own ``randn_like``, multiplied by ``policy_noise = 0``: it comes from the
  global generator under ``randomness="same"`` and changes no value.
- Values: equal to within float rounding, not bit for bit. Under vmap the element-wise
  kernels (tanh, softplus, exp, log) run over the whole ``[K, B, ...]`` tensor, so a
  member's values may land in a kernel's vector body for one K and in its scalar tail for
  another (the native learners pad each member to whole vector blocks,
  ``ensemble.memberwise``, to be bitwise); ``tests/test_torchrl_losses.py`` checks K = 3
  against three solo runs to 1e-6.

Not supported: the learner-side remedies (``critic_norm``, ``bc_alpha``, ``bc_fade``,
``target_clip``, ``bootstrap_guide``; the config refuses them for ``torchrl-*``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.envs.utils import ExplorationType, set_exploration_type
from torchrl.objectives import LossModule

from harness.config import RunConfig
from harness.training.algos.base import Batch, Learner
from harness.training.algos.torchrl_factories import NOISE, LossFactory, make_factory
from harness.training.algos.torchrl_layout import FlatLayout
from harness.training.algos.torchrl_stats import UPDATE_STATS

ACTOR = "actor_network_params"  # TorchRL's block of the policy's parameters


def _clear(loss: LossModule) -> None:
    """Drop the loss's cached parameter TensorDicts (they would hold another call's)."""
    loss.__dict__.get("_cache", {}).clear()


class TorchRLLearner(Learner):
    """K members of the TorchRL loss of :attr:`algo` (a key of ``FACTORIES``).

    The loop's interface as for the native learners: ``groups`` (the factory's groups'
    flat blocks), ``targets``, ``due`` (TD3's delay), ``greedy``, ``explore``,
    ``losses`` and ``stats``; ``actor.flat`` is the policy's ``[K, P]`` row block (saved
    per member, and loaded back for a replay, by ``harness.training.policy_io``).
    """

    name = algo = "torchrl"

    def __init__(self, configs: Sequence[RunConfig], obs_dim: int, act_dim: int,
                 device: torch.device | str, gens: Sequence[torch.Generator]) -> None:
        super().__init__(configs, obs_dim, act_dim, device)
        self.factory: LossFactory = make_factory(self.algo, configs[0])
        self.noise_dim = sum(self.factory.noise.values()) * act_dim
        # its factory's diagnostics only (no saturation: its actions stay inside TorchRL's loss)
        self.unrecorded = frozenset(UPDATE_STATS) - set(self.factory.stat_groups)
        delay = getattr(self.factory, "policy_delay", None)  # a factory's own (CrossQ's 3)
        self.delay = delay or (configs[0].policy_delay if self.factory.delayed else 1)
        self.adam_betas = dict(getattr(self.factory, "adam_betas", {}))  # group → Adam's betas
        self._state: dict[str, torch.Tensor] | None = None  # the last losses call's buffers
        losses = [self._build(c, self._seed(g)) for c, g in zip(configs, gens, strict=True)]
        self.layout = FlatLayout(TensorDict.from_modules(*losses, as_module=True, lock=False),
                                 self.device, self.factory.tied)
        # Templates the members' parameters are swapped into under vmap; never called
        # plainly (a module swapped under vmap fails later outside it), never registered
        # (their own parameters are not the learner's).
        self.__dict__["_templates"] = (self._build(configs[0], 0), self._build(configs[0], 0))
        # The tuned α's bounds per member, ±inf if unset (from the configs: not checkpointed).
        self.register_buffer("log_alpha_lo", torch.tensor(
            [math.log(c.alpha_min) if c.alpha_min else -math.inf for c in configs],
            device=self.device), persistent=False)
        self.register_buffer("log_alpha_hi", torch.tensor(
            [math.log(c.alpha_max) if c.alpha_max else math.inf for c in configs],
            device=self.device), persistent=False)

    @staticmethod
    def _seed(gen: torch.Generator) -> int:
        """One draw of the member's generator: the seed its networks are built from."""
        return int(torch.randint(0, 2**62, (1,), generator=gen, device=gen.device))

    def _build(self, config: RunConfig, seed: int) -> LossModule:
        """One member's loss, built under the global generator seeded with ``seed`` (its
        state restored after: nothing else sees the draw)."""
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(seed)
            return self.factory.make_loss(config, self.obs_dim, self.act_dim).to(self.device)

    # -- the interface the loop drives --------------------------------------------------
    @property
    def actor(self) -> Any:
        """The policy's block, as ``.flat`` (``[K, P]``), like a native learner's actor."""
        return _FlatView(self.layout.blocks[ACTOR])

    def groups(self) -> dict[str, list[torch.Tensor]]:
        return {g: [self.layout.blocks[b] for b in group.params]
                for g, group in self.factory.groups.items()}

    def targets(self) -> list[tuple[torch.Tensor, torch.Tensor]]:
        return self.layout.targets()

    def due(self, updates: torch.Tensor, mask: torch.Tensor) -> dict[str, torch.Tensor]:
        if self.delay == 1:
            return super().due(updates, mask)
        delayed = mask & (updates % self.delay == 0)  # every group but the critic's delayed
        return {**{g: mask if g == "critic" else delayed for g in self.factory.groups},
                "target": delayed}

    def batch_td(self, batch: Batch, noise: torch.Tensor) -> TensorDictBase:
        """The replay's ``[K, B, ...]`` batch as TorchRL's transitions, a TensorDict
        ``[K, B]`` over the same tensors, with the factory's noise keys.

        ``("next", "done")`` is ``terminated``: the replay keeps no truncation flag, and
        TD(0) bootstraps on ``terminated`` alone (``done`` is read by multi-step
        estimators only). Last, the factory's ``prepare`` (outside vmap)."""
        k, b = batch["obs"].shape[:2]
        terminated = batch["terminated"].unsqueeze(-1).bool()
        td = TensorDict({"observation": batch["obs"], "action": batch["action"],
                         "next": {"observation": batch["next_obs"],
                                  "reward": batch["reward"].unsqueeze(-1),
                                  "done": terminated, "terminated": terminated}},
                        batch_size=[k, b], device=self.device)
        offset = 0
        for key, blocks in self.factory.noise.items():
            width = blocks * self.act_dim
            td.set(key, noise[..., offset:offset + width])
            offset += width
        return self.factory.prepare(td)

    def losses(self, batch: Batch, noise: torch.Tensor,
               groups: Sequence[str]) -> dict[str, torch.Tensor]:
        loss, groups = self._templates[0], list(groups)

        def member(params: TensorDictBase, td: TensorDictBase
                   ) -> tuple[dict[str, torch.Tensor], dict[str, torch.Tensor]]:
            _clear(loss)
            with params.to_module(loss):
                out = self.factory.terms(loss, td, groups)
            _clear(loss)
            return out

        # The blocks' buffers (BatchRenorm's statistics) as a copy the forward writes into,
        # kept per member by after_step("critic", due) (a member not stepped keeps its own).
        self._state = self.layout.state_copy() if self.layout.state_specs else None
        out, stats = torch.vmap(member, (0, 0), randomness=self.factory.randomness)(
            self.layout.params(self._state), self.batch_td(batch, noise))
        self.stats = {n: (self.factory.stat_groups[n], v.detach()) for n, v in stats.items()}
        return out

    def _policy(self, obs: torch.Tensor, noise: torch.Tensor | None) -> torch.Tensor:
        """The actor on ``obs [K, R, obs]``: greedy (``noise`` None) or, for a TanhNormal
        policy, its reparameterised sample with the member's normals ``noise``."""
        actor = self._templates[1].actor_network
        k, r = obs.shape[:2]
        td = TensorDict({"observation": obs}, batch_size=[k, r])
        if noise is not None:
            td.set(NOISE, noise)
        stochastic = self.factory.policy == "tanh_normal"

        def member(params: TensorDictBase, td: TensorDictBase) -> torch.Tensor:
            with params.to_module(actor):
                if not stochastic:
                    return actor(td).get("action")
                mode = ExplorationType.RANDOM if noise is not None else \
                    ExplorationType.DETERMINISTIC
                with set_exploration_type(mode):
                    dist = actor.get_dist(td)
                    return (dist.rsample_and_log_prob()[0] if noise is not None
                            else dist.deterministic_sample)

        return torch.vmap(member, (0, 0), randomness="error")(self.layout.block_td(ACTOR), td)

    def greedy(self, obs: torch.Tensor) -> torch.Tensor:
        return self._policy(obs, None)

    def explore(self, obs: torch.Tensor, noise: torch.Tensor) -> torch.Tensor:
        if self.factory.policy == "tanh_normal":
            return self._policy(obs, noise)
        return (self._policy(obs, None) + self.sigma.view(-1, 1, 1) * noise).clamp(-1.0, 1.0)

    def _log_alpha(self) -> torch.Tensor:
        """Each member's log α ``[K]`` (the tuned block's first column, or the fixed one)."""
        if "log_alpha" in self.layout.blocks:
            return self.layout.blocks["log_alpha"][:, 0]
        return self.layout.constants[("log_alpha",)]

    def explore_value(self) -> torch.Tensor:
        if self.factory.policy == "tanh_normal":
            return self._log_alpha().detach().exp()
        return self.sigma

    @torch.no_grad()
    def after_step(self, group: str, mask: torch.Tensor) -> None:
        if group == "critic" and self._state is not None:
            self.layout.commit_state(self._state, mask)
            self._state = None
        if group == "alpha":  # α inside [alpha_min, alpha_max] per member, as the native SAC
            col = self.layout.blocks["log_alpha"][:, 0]
            col.copy_(torch.maximum(torch.minimum(col, self.log_alpha_hi), self.log_alpha_lo))


class _FlatView:
    """``.flat``: a block's flat ``[K, P]`` parameter (what ``policy_io`` reads)."""

    def __init__(self, flat: torch.Tensor) -> None:
        self.flat = flat


def learner_class(algo: str) -> type[TorchRLLearner]:
    """The :class:`TorchRLLearner` of ``algo`` (a key of ``FACTORIES``), for ``LEARNERS``."""
    return type(f"TorchRL_{algo.removeprefix('torchrl-')}", (TorchRLLearner,),
                {"name": algo, "algo": algo, "__doc__": f"{algo}: {TorchRLLearner.__doc__}"})
