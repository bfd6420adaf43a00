"""The typed run configuration and its profiles (smoke, quick, paper).

A run is fully described by one :class:`RunConfig`; its :meth:`RunConfig.config_hash`
names it stably across processes and machines, so a grid can tell which runs are done.
"""

from __future__ import annotations

import hashlib
import json
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt, model_validator

Algo = Literal["ddpg", "td3", "sac"]
Strategy = Literal["random", "dynamic"]
RewardSubset = Literal["all", "target_obstacle", "energy_time"]
ProfileName = Literal["smoke", "quick", "paper"]

ALGOS: tuple[str, ...] = ("ddpg", "td3", "sac")
STRATEGIES: tuple[str, ...] = ("random", "dynamic")
REWARD_SUBSETS: tuple[str, ...] = ("all", "target_obstacle", "energy_time")

# Fields that change how a run is executed or recorded, not what it computes: they are
# left out of the config hash, so a run resumed on a GPU or with other logging is the
# same run.
_NOT_HASHED = frozenset({"device", "checkpoint_every", "gif", "threads"})
# Fields that only mean something to one algorithm are hashed only for it, so adding one
# leaves the other algorithms' recorded runs recognisable.
_ALGO_ONLY = {"sac_target_q": "sac"}


class RunConfig(BaseModel):
    """Everything one training run needs. Defaults are the paper's (Table 3)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    algo: Algo = Field(description="DRL algorithm")
    strategy: Strategy = Field("dynamic", description="action selection: random or dynamic")
    reward: RewardSubset = Field("all", description="reward subset of Eq. 6 (Table 5)")
    seed: int = Field(0, ge=0, description="fixes env, networks and exploration")
    profile: ProfileName = Field("paper", description="budget profile the run came from")

    episodes: PositiveInt = Field(5000, description="MAX_EPISODES; the blend rate's denominator")
    max_steps: PositiveInt = Field(300, description="MAX_STEPS per episode")
    batch_size: PositiveInt = Field(256, description="minibatch size of one update")
    buffer_size: PositiveInt = Field(1_000_000, description="replay buffer capacity")
    updates_per_step: PositiveInt = Field(1, description="gradient updates per env step")
    lr: PositiveFloat = Field(4e-4, description="learning rate η of every optimiser")
    tau: float = Field(0.005, gt=0, le=1, description="target network update rate")
    gamma: float = Field(0.99, gt=0, le=1, description="discount factor")
    policy_delay: PositiveInt = Field(2, description="TD3 delayed policy update frequency f")
    noise_mu: float = Field(1.0, ge=0, description="initial Gaussian exploration σ (μ)")
    noise_kappa: float = Field(0.01, ge=0, lt=1, description="per-episode noise decay κ")
    noise_floor: float = Field(0.05, ge=0, description="σ never decays below this")
    alpha_init: PositiveFloat = Field(0.9, description="SAC entropy coefficient at start")
    sac_target_q: bool = Field(
        False, description="SAC: also keep target Q-critics (TorchRL's default); the paper's "
        "Table 2 has none, V's target comes from the live Q-critics")
    hidden: PositiveInt = Field(256, description="hidden width of every network")

    eval_every: PositiveInt = Field(100, description="greedy evaluation every K episodes")
    eval_episodes: PositiveInt = Field(5, description="episodes per greedy evaluation")
    checkpoint_every: PositiveInt = Field(50, description="checkpoint every N episodes")
    gif: bool = Field(True, description="render one greedy episode to a GIF at the end")
    device: str = Field("cpu", description="torch device: cpu, cuda, cuda:N or auto")
    threads: PositiveInt = Field(1, description="torch intra-op threads of this run")
    env_options: dict[str, float | int | bool | str] = Field(
        default_factory=dict, description="extra keyword arguments for the environment"
    )

    @model_validator(mode="after")
    def _batch_splits_between_q_critics(self) -> RunConfig:
        # TorchRL's SAC (with a value network) trains each Q-critic on half the batch.
        if self.algo == "sac" and self.batch_size % 2:
            raise ValueError(f"batch_size: SAC needs an even batch, got {self.batch_size}")
        return self

    def config_hash(self) -> str:
        """Stable 12-hex-digit hash of everything that determines the run's result."""
        data = {k: v for k, v in self.model_dump().items()
                if k not in _NOT_HASHED and _ALGO_ONLY.get(k, self.algo) == self.algo}
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    @property
    def run_name(self) -> str:
        """Greppable name: ``<algo>-<strategy>-<reward>-s<seed>``."""
        return f"{self.algo}-{self.strategy}-{self.reward}-s{self.seed}"

    def flat_params(self) -> dict[str, str]:
        """The config as flat MLflow params (env options as ``env.<key>``)."""
        out: dict[str, str] = {}
        for key, value in self.model_dump().items():
            if key == "env_options":
                out.update({f"env.{k}": str(v) for k, v in sorted(value.items())})
            else:
                out[key] = str(value)
        return out


# Budgets per profile; everything not named keeps the paper's default above.
PROFILES: dict[str, dict[str, Any]] = {
    # Seconds per run: for tests and for checking that the pipeline works end to end.
    "smoke": dict(
        episodes=3, max_steps=12, batch_size=8, buffer_size=2_000, hidden=16,
        eval_every=2, eval_episodes=1, checkpoint_every=1, gif=False,
    ),
    # The default study on a 2-core machine (see docs/profiles.md for the arithmetic).
    "quick": dict(
        episodes=200, max_steps=30, batch_size=64, buffer_size=100_000, hidden=64,
        eval_every=20, eval_episodes=3, checkpoint_every=20,
    ),
    # Table 3 exactly, for a cluster.
    "paper": dict(),
}


def make_config(algo: str, profile: str = "quick", **overrides: Any) -> RunConfig:
    """Build a :class:`RunConfig` from a profile's budget plus field overrides."""
    if profile not in PROFILES:
        raise ValueError(f"profile: unknown profile {profile!r} (choose from {sorted(PROFILES)})")
    fields = {**PROFILES[profile], **overrides}
    return RunConfig(algo=algo, profile=profile, **fields)
