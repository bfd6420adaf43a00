"""The typed run configuration and its profiles (smoke, quick, standard, paper).

A run is fully described by one :class:`RunConfig`; its :meth:`RunConfig.config_hash`
names it stably across processes and machines, so a grid can tell which runs are done.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import sys
from types import ModuleType
from typing import Any, Literal

from pydantic import (
    BaseModel,
    ConfigDict,
    Field,
    PositiveFloat,
    PositiveInt,
    ValidationInfo,
    field_validator,
    model_validator,
)

from harness.contract import short

Algo = Literal["ddpg", "td3", "sac", "sb3-ddpg", "sb3-td3", "sb3-sac"]
Strategy = Literal["random", "dynamic"]
RewardSubset = Literal["all", "target_obstacle", "energy_time"]
ProfileName = Literal["smoke", "quick", "standard", "paper"]
# The paper's ambiguous readings (docs/readings.md).
RTimeFar = Literal["equation", "prose"]
ReturnCap = Literal["terminate", "truncate"]
ActionScale = Literal["urdf", "table1"]
SacAlpha = Literal["fixed", "tuned"]
UpdateOrder = Literal["simultaneous", "critic_first"]

ALGOS: tuple[str, ...] = ("ddpg", "td3", "sac")
# stable-baselines3's, run under the same protocol (harness/peers.py, docs/validation.md).
PEER_ALGOS: tuple[str, ...] = ("sb3-ddpg", "sb3-td3", "sb3-sac")
PEER_PREFIX = "sb3-"
DEFAULT_ENV = "UR5DynamicObstacle-v0"  # the paper's env (envs/); env= names any other
STRATEGIES: tuple[str, ...] = ("random", "dynamic")
REWARD_SUBSETS: tuple[str, ...] = ("all", "target_obstacle", "energy_time")

# Fields that change how a run is executed or recorded, not what it computes: they are
# left out of the config hash, so a run resumed on a GPU or with other logging is the
# same run.
NOT_HASHED: frozenset[str] = frozenset({"device", "checkpoint_every", "gif", "threads"})
# Fields that only mean something to one algorithm are hashed only for it, so adding one
# leaves the other algorithms' recorded runs recognisable.
_ALGO_ONLY = {"sac_target_q": "sac", "sac_alpha": "sac", "alpha_min": "sac", "alpha_max": "sac"}
# Optional bounds, left out of the hash while unset (None), like the legacy readings.
_UNSET_NOT_HASHED = frozenset({"alpha_min", "alpha_max"})
# Fields left out of the hash at their default, so that the runs recorded before the
# field existed keep their hash: ``env`` at the UR5 env.
_DEFAULT_NOT_HASHED: dict[str, Any] = {"env": DEFAULT_ENV}
# The readings (docs/readings.md), each with the value that reproduces the code from
# before the field existed. A reading is left out of the hash while it has that value, so
# every run recorded before the field existed keeps its hash (and is resumed, not
# redone); any other value enters the hash. For sac_alpha the default ("fixed") is not
# that value: a default SAC run is hashed with it, so a recorded "tuned" run is never
# taken for it.
_LEGACY_READINGS: dict[str, str] = {
    "r_time_far": "equation",
    "return_cap": "terminate",
    "action_scale": "urdf",
    "sac_alpha": "tuned",
    "update_order": "simultaneous",
}
READINGS: tuple[str, ...] = tuple(_LEGACY_READINGS)
# RunConfig fields that make_gym_env passes to the env as keyword arguments (field ->
# kwarg).
ENV_FIELDS: dict[str, str] = {
    "reward": "reward_subset",
    "max_steps": "max_steps",
    "r_time_far": "r_time_far",
    "return_cap": "return_cap",
    "action_scale": "action_scale",
}
ENV_PREFIX = "env."
"""How grids and MLflow params name an env option: ``env.<kwarg>``."""
# Env kwargs that env_options may not set -> the RunConfig field that sets them (None:
# the adapter sets it, render_mode).
ENV_RESERVED: dict[str, str | None] = {
    kwarg: field for field, kwarg in ENV_FIELDS.items()
} | {"render_mode": None}


class RunConfig(BaseModel):
    """Everything one training run needs. Defaults are the paper's (Table 3)."""

    # No NaN or infinity anywhere (an infinite learning rate is refused here, not by a
    # FAILED run).
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    algo: Algo = Field(description="DRL algorithm")
    strategy: Strategy = Field("dynamic", description="action selection: random or dynamic")
    reward: RewardSubset = Field("all", description="reward subset of Eq. 6 (Table 5)")
    seed: int = Field(0, ge=0, lt=2**32, description="fixes env, networks and exploration")
    profile: ProfileName = Field("paper", description="budget profile the run came from")

    episodes: PositiveInt = Field(5000, le=1_000_000,
                                  description="MAX_EPISODES; the blend rate's denominator")
    max_steps: PositiveInt = Field(300, le=100_000, description="MAX_STEPS per episode")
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
    alpha_min: PositiveFloat | None = Field(
        None, description="SAC with sac_alpha=tuned: α is never tuned below this (None: "
        "no bound; docs/health.md says why that is the default)")
    alpha_max: PositiveFloat | None = Field(
        None, description="SAC with sac_alpha=tuned: α is never tuned above this (None: "
        "no bound)")
    sac_target_q: bool = Field(
        False, description="SAC: also keep target Q-critics (TorchRL's default); the paper's "
        "Table 2 has none, V's target comes from the live Q-critics")
    hidden: PositiveInt = Field(256, description="hidden width of every network")

    # The paper's ambiguous readings: docs/readings.md gives the paper's words and why
    # each default was chosen.
    r_time_far: RTimeFar = Field(
        "equation", description="R_time far from the target (Eq. 11): 'equation' = "
        "1/(1+e^{‖A‖}) as printed; 'prose' = 1/(1+e^{−‖A‖}), §4.4's 'positively correlated "
        "with the amplitude'")
    return_cap: ReturnCap = Field(
        "terminate", description="the step that brings the return to the cap of 200 is "
        "clipped and ends the episode 'terminate'd (no bootstrap) or 'truncate'd (bootstrap)")
    action_scale: ActionScale = Field(
        "urdf", description="what a = ±1 commands: 'urdf' = each joint's URDF velocity "
        "limit (3.15/3.2 rad/s); 'table1' = ±2π rad/s (Table 1's joints action bound)")
    sac_alpha: SacAlpha = Field(
        "fixed", description="SAC entropy coefficient: 'fixed' = held at alpha_init (SAC "
        "with a value network, Table 3's α = 0.9); 'tuned' = tuned towards a target entropy")
    update_order: UpdateOrder = Field(
        "simultaneous", description="'simultaneous' = every loss from the pre-update "
        "networks; 'critic_first' = critic step, then the actor loss on the updated critic")

    eval_every: PositiveInt = Field(100, description="greedy evaluation every K episodes")
    eval_episodes: PositiveInt = Field(5, description="episodes per greedy evaluation")
    checkpoint_every: PositiveInt = Field(50, description="checkpoint every N episodes")
    gif: bool = Field(True, description="render one greedy episode to a GIF at the end")
    device: str = Field("cpu", pattern=r"^(cpu|auto|cuda(:[0-9]{1,3})?)$",
                        description="torch device: cpu, cuda, cuda:N or auto")
    threads: PositiveInt = Field(1, description="torch intra-op threads of this run")
    env: str = Field(DEFAULT_ENV, min_length=1, description="gymnasium env id (any "
                     "registered one, or 'module:Id'); docs/environment.md says what "
                     "another env than the UR5 one gives and refuses")
    env_options: dict[str, float | int | bool | str] = Field(
        default_factory=dict, description="extra keyword arguments for the environment"
    )

    @field_validator("env_options")
    @classmethod
    def _env_options(cls, value: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        if info.data.get("env", DEFAULT_ENV) == DEFAULT_ENV:  # another env: at its probe
            check_env_options(value)
        return value

    @model_validator(mode="after")
    def _env_fits(self) -> RunConfig:
        from harness.env_adapter import check_env  # imports gymnasium, not PyBullet

        check_env(self)
        return self

    @model_validator(mode="after")
    def _batch_splits_between_q_critics(self) -> RunConfig:
        # TorchRL's SAC (with a value network) trains each Q-critic on half the batch.
        if self.algo == "sac" and self.batch_size % 2:
            raise ValueError(f"batch_size: SAC needs an even batch, got {self.batch_size}")
        return self

    def applies(self, field: str) -> bool:
        """Whether ``field`` means something to this run's algorithm (``_ALGO_ONLY``)."""
        algo = self.algo.removeprefix(PEER_PREFIX)  # sb3-sac has SAC's fields
        return _ALGO_ONLY.get(field, algo) == algo

    def config_hash(self) -> str:
        """Stable 12-hex-digit hash of everything that determines the run's result.

        Left out: the fields of ``NOT_HASHED``, another algorithm's fields, and each
        reading at the value the code had before the reading became a field.
        """
        data = {k: v for k, v in self.model_dump().items()
                if k not in NOT_HASHED and self.applies(k)
                and not (k in _LEGACY_READINGS and v == _LEGACY_READINGS[k])
                and not (k in _UNSET_NOT_HASHED and v is None)
                and not (k in _DEFAULT_NOT_HASHED and v == _DEFAULT_NOT_HASHED[k])}
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def value(self, key: str) -> Any:
        """A field's value, or an env option's for ``env.<name>`` (None when not set)."""
        if key.startswith(ENV_PREFIX):
            return self.env_options.get(key[len(ENV_PREFIX):])
        return getattr(self, key)

    def name_with(self, keys: tuple[str, ...] | list[str] = ()) -> str:
        """:attr:`run_name` followed by ``-<key>=<value>`` for each of ``keys`` not in it.

        A key that does not apply to the algorithm (``sac_alpha`` for DDPG) is left out.
        """
        named = [r for r in READINGS
                 if self.applies(r) and getattr(self, r) != RunConfig.model_fields[r].default]
        named += [k for k in ("env",) if self.env != DEFAULT_ENV]
        named += [k for k in keys if k not in named and self.applies(k)]
        base = f"{self.algo}-{self.strategy}-{self.reward}-s{self.seed}"
        return base + "".join(f"-{k}={self.value(k)}" for k in named)

    @property
    def run_name(self) -> str:
        """Greppable name: ``<algo>-<strategy>-<reward>-s<seed>``, then ``-<reading>=<value>``.

        A reading (``READINGS``) is named only where it is off its default and applies to
        the algorithm, so a run with every reading at its default keeps the plain name.
        """
        return self.name_with()

    def env_kwargs(self) -> dict[str, Any]:
        """The env's keyword arguments: those from fields (``ENV_FIELDS``) and env_options.

        Another env than the UR5 one gets env_options alone (``max_steps`` becomes its
        time limit, in ``harness.env_adapter``)."""
        if self.env != DEFAULT_ENV:
            return dict(self.env_options)
        return {kwarg: getattr(self, f) for f, kwarg in ENV_FIELDS.items()} | self.env_options

    def flat_params(self) -> dict[str, str]:
        """The config as flat MLflow params (env options as ``env.<key>``)."""
        out: dict[str, str] = {}
        for key, value in self.model_dump().items():
            if key == "env_options":
                out.update({f"{ENV_PREFIX}{k}": str(v) for k, v in sorted(value.items())})
            else:
                out[key] = str(value)
        return out


def check_env_options(options: dict[str, Any]) -> None:
    """Check env_options against the env's constructor (no PyBullet world is built).

    Raises ``ValueError`` naming the option: a kwarg that a RunConfig field sets, an
    unknown kwarg, or a value the env would refuse.
    """
    for name in options:
        if name in ENV_RESERVED:
            field = ENV_RESERVED[name]
            owner = f"the RunConfig field {field!r}" if field else "the harness"
            raise ValueError(f"{name}: set by {owner}, not by env_options")
    if options:
        env_module().check_options(**options)


def env_module() -> ModuleType:
    """``envs.env``, imported without the banner PyBullet prints on stderr at import.

    Validation imports the env's module for its constructor's checks (no PyBullet world
    is built); the banner would make a one-line error two lines.
    """
    if "envs.env" not in sys.modules:
        sys.stderr.flush()
        saved = os.dup(2)
        try:
            with open(os.devnull, "w") as null:
                os.dup2(null.fileno(), 2)
                importlib.import_module("envs.env")
        finally:
            os.dup2(saved, 2)
            os.close(saved)
    return sys.modules["envs.env"]


def check_device(name: str) -> str:
    """The torch device ``name`` resolves to here, or ``ValueError`` if it does not exist.

    ``auto`` → cuda when available, else cpu; ``cuda``/``cuda:N`` needs that GPU. torch is
    imported only for a cuda or auto name, so a grid or ``harness run`` on the CPU
    validates without it.
    """
    if name == "cpu":
        return name
    if name != "auto" and not _DEVICE.fullmatch(name):
        raise ValueError(f"device: {short(name)} is not cpu, cuda, cuda:N or auto")
    import torch

    if name == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    if not torch.cuda.is_available():
        raise ValueError(f"device: {name!r} requested but CUDA is not available")
    index = torch.device(name).index
    if index is not None and index >= torch.cuda.device_count():
        raise ValueError(f"device: {name!r} but only {torch.cuda.device_count()} GPU(s)")
    return name


_DEVICE = re.compile(r"cuda(:[0-9]{1,3})?")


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
    # The paper's episode length and a blend schedule long enough to train the policy
    # before the guide fades, sized so that 12 configurations x 5 seeds fit 150 minutes on
    # 2 cores with populations (docs/profiles.md for the arithmetic).
    "standard": dict(
        episodes=500, max_steps=300, batch_size=64, buffer_size=150_000, hidden=64,
        eval_every=50, eval_episodes=3, checkpoint_every=25,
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
