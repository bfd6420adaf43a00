"""The typed run configuration and its profiles (smoke, quick, standard, paper).

A run is fully described by one :class:`RunConfig`; its :meth:`RunConfig.config_hash`
names it stably across processes and machines, so a grid can tell which runs are done.

Longer than 300 lines because RunConfig's 43 fields, with their ranges and descriptions,
are the one schema of a run: :data:`FIELD_GROUPS` groups them by name, since nested
models would change the dump every config hash is made from.
"""

from __future__ import annotations

import hashlib
import importlib
import json
import os
import re
import sys
from collections.abc import Mapping
from pathlib import Path
from types import ModuleType
from typing import Annotated, Any, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)
from pydantic_core import PydanticCustomError

from harness.contract import short

Algo = Literal["ddpg", "td3", "sac", "sb3-ddpg", "sb3-td3", "sb3-sac", "sb3-crossq",
               "torchrl-ddpg", "torchrl-td3", "torchrl-sac", "torchrl-redq", "torchrl-crossq"]
# handover: the guide acts alone for the first steps of each episode (JSRL; docs/remedies.md)
Strategy = Literal["random", "dynamic", "handover"]
RewardSubset = Literal["all", "target_obstacle", "energy_time"]
ProfileName = Literal["smoke", "quick", "standard", "paper"]
# The paper's ambiguous readings (docs/readings.md).
RTimeFar = Literal["equation", "prose"]
ReturnCap = Literal["terminate", "truncate"]
ActionScale = Literal["urdf", "table1"]
SacAlpha = Literal["fixed", "tuned"]
UpdateOrder = Literal["simultaneous", "critic_first"]

# K members of a TorchRL LossModule (DDPGLoss, TD3Loss, SACLoss; REDQLoss, Chen et al.
# 2021, harness/training/algos/torchrl_redq.py; CrossQLoss, Bhatt et al. 2024,
# harness/training/algos/torchrl_crossq.py) trained in one vmap
# (harness/training/algos/torchrl_loss.py, docs/training.md "Add an algorithm").
TORCHRL_ALGOS: tuple[str, ...] = ("torchrl-ddpg", "torchrl-td3", "torchrl-sac",
                                  "torchrl-redq", "torchrl-crossq")
TORCHRL_PREFIX = "torchrl-"
# The remedies that live in the native learners' losses (not in the loop).
LEARNER_REMEDIES: tuple[str, ...] = ("critic_norm", "bc_alpha", "bc_fade", "target_clip",
                                     "bootstrap_guide")
ALGOS: tuple[str, ...] = ("ddpg", "td3", "sac", *TORCHRL_ALGOS)
# stable-baselines3's, run under the same protocol (harness/training/peers.py, docs/validation.md);
# sb3-crossq is sb3-contrib's CrossQ, the peer of torchrl-crossq.
PEER_ALGOS: tuple[str, ...] = ("sb3-ddpg", "sb3-td3", "sb3-sac", "sb3-crossq")
PEER_PREFIX = "sb3-"
DEFAULT_ENV = "UR5DynamicObstacle-v0"  # the paper's env (envs/); env= names any other
STRATEGIES: tuple[str, ...] = ("random", "dynamic", "handover")
# Strategies in which the env's guide acts (the report treats handover like dynamic).
GUIDED: tuple[str, ...] = ("dynamic", "handover")
CriticNorm = Literal["none", "layernorm"]
REWARD_SUBSETS: tuple[str, ...] = ("all", "target_obstacle", "energy_time")
# RunConfig fields that only the UR5 env has (its reward subsets and readings).
UR5_ONLY = ("reward", "r_time_far", "return_cap", "action_scale", "bootstrap_guide",
            "target_clip")

# Fields that only mean something to some algorithms are hashed only for them, so adding
# one leaves the other algorithms' recorded runs recognisable. REDQ and CrossQ tune α as
# SAC does (always: they have no sac_alpha) and keep it inside the same bounds; CrossQ's
# actor delay is the paper's 3 (fixed), so policy_delay is every other algorithm's.
_ALGO_ONLY: dict[str, tuple[str, ...]] = {
    "sac_target_q": ("sac",), "sac_alpha": ("sac",), "alpha_min": ("sac", "redq", "crossq"),
    "alpha_max": ("sac", "redq", "crossq"), "policy_delay": ("ddpg", "td3", "sac", "redq")}
# CrossQ's actor delay (torchrl-crossq's and sb3-crossq's): the actor and α every 3rd update.
CROSSQ_POLICY_DELAY = 3
# Optional bounds, left out of the hash while unset (None), like the legacy readings.
_UNSET_NOT_HASHED = frozenset({"alpha_min", "alpha_max"})
# Fields left out of the hash at their default, so that the runs recorded before the
# field existed keep their hash: ``env`` at the UR5 env.
_DEFAULT_NOT_HASHED: dict[str, Any] = {"env": DEFAULT_ENV}
# The schedule prefix and the remedies (docs/remedies.md): off by default, hashed only
# when set, so every run recorded before they existed keeps its hash.
REMEDY_DEFAULTS: dict[str, Any] = {
    "critic_norm": "none", "bc_alpha": None, "bc_fade": False, "target_clip": False,
    "bootstrap_guide": False, "warmup_steps": 0, "noise_after_blend": False,
}
_DEFAULT_NOT_HASHED |= {"schedule_episodes": None, **REMEDY_DEFAULTS}
# RunConfig's fields by what they are about. A population's members share the
# algorithm, the schedule, the execution and the remedies (MEMBER_SHARED: the networks'
# and the update's shapes, the lock-step loop); each member has its own run, env and
# exploration. tests/test_config_groups.py checks that every field is in one group.
FIELD_GROUPS: dict[str, tuple[str, ...]] = {
    "run": ("seed", "profile"),
    "env": ("reward", "r_time_far", "return_cap", "action_scale", "env", "env_options"),
    "exploration": ("strategy", "noise_mu", "noise_kappa", "noise_floor", "alpha_init",
                    "alpha_min", "alpha_max", "schedule_episodes"),
    "algorithm": ("algo", "hidden", "batch_size", "buffer_size", "updates_per_step", "lr",
                  "tau", "gamma", "policy_delay", "sac_target_q", "sac_alpha",
                  "update_order"),
    "schedule": ("episodes", "max_steps", "eval_every", "eval_episodes"),
    "execution": ("checkpoint_every", "final_eval_episodes", "gif", "device", "threads"),
    "remedies": tuple(REMEDY_DEFAULTS),
}
MEMBER_SHARED: tuple[str, ...] = tuple(f for group in ("algorithm", "schedule", "execution",
                                                       "remedies") for f in FIELD_GROUPS[group])
# The execution fields change how a run is executed or recorded, not what it computes:
# they are left out of the config hash, so a run resumed on a GPU or with other logging
# is the same run.
NOT_HASHED: frozenset[str] = frozenset(FIELD_GROUPS["execution"])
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
# Run identity, one rule: a field enters the config hash unless it is an execution field
# (NOT_HASHED), belongs to another algorithm (_ALGO_ONLY) or holds its baseline value
# here — the value at which the code computes what it computed before the field existed
# (a reading's legacy value, an unset bound, a remedy off, the UR5 env); a
# schedule_episodes equal to the episodes, and an env option at the env's default, are
# left out the same way (RunConfig.config_hash).
HASH_BASELINE: dict[str, Any] = {**_LEGACY_READINGS, **{k: None for k in _UNSET_NOT_HASHED},
                                 **_DEFAULT_NOT_HASHED}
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


# A decimal literal that PyYAML (YAML 1.1) leaves as text: ``1e-3``, ``5E4``.
_FLOAT_TEXT = re.compile(r"[-+]?(\d+(\.\d*)?|\.\d+)([eE][-+]?\d+)?")
ENV_ID_MAX = 128
"""Longest env id (gymnasium's are under 40 characters)."""
_ENV_ID = re.compile(rf"[A-Za-z0-9_.\-/]{{1,{ENV_ID_MAX}}}")


def _number(value: Any) -> Any:
    """A float field's input: a number or a decimal literal, never a boolean.

    ``true`` is refused rather than read as 1.0; text is taken only where it is a decimal
    literal (``--set lr=1e-3`` reaches the field as the text ``1e-3``).
    """
    if isinstance(value, bool):
        raise PydanticCustomError("number_type", "Input should be a number, not a boolean")
    if isinstance(value, str) and not _FLOAT_TEXT.fullmatch(value):
        raise PydanticCustomError("number_type", "Input should be a valid number")
    return value


Count = Annotated[int, Field(strict=True, gt=0)]
"""A strictly typed positive integer: a boolean, a float or text is refused."""
Real = Annotated[float, BeforeValidator(_number)]
"""A float from a number or a decimal literal; a boolean is refused."""
StrictBool = Annotated[bool, Field(strict=True)]
"""A boolean only (``1`` or ``yes`` is refused)."""


class RunConfig(BaseModel):
    """Everything one training run needs. Defaults are the paper's (Table 3).

    Every number is strictly typed (a boolean is not a number, an integer field takes no
    float or text) and bounded; each field's description gives its bounds.
    """

    # No NaN or infinity anywhere (an infinite learning rate is refused here, not by a
    # FAILED run).
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)

    algo: Algo = Field(description="DRL algorithm")
    strategy: Strategy = Field("dynamic", description="action selection: random or dynamic")
    reward: RewardSubset = Field("all", description="reward subset of Eq. 6 (Table 5)")
    seed: int = Field(0, strict=True, ge=0, lt=2**32,
                      description="fixes env, networks and exploration; 0 to 2**32 - 1")
    profile: ProfileName = Field("paper", description="budget profile the run came from")

    episodes: Count = Field(5000, le=1_000_000, description="MAX_EPISODES; the blend "
                            "rate's denominator; 1 to 1,000,000")
    max_steps: Count = Field(300, le=100_000, description="MAX_STEPS per episode; 1 to "
                             "100,000")
    batch_size: Count = Field(256, le=65_536, description="minibatch size of one update; 1 "
                              "to 65,536 and at most buffer_size (even for SAC)")
    buffer_size: Count = Field(1_000_000, le=10_000_000, description="replay buffer "
                               "capacity; 1 to 10,000,000 transitions")
    updates_per_step: Count = Field(1, le=100, description="gradient updates per env step; "
                                    "1 to 100")
    lr: Real = Field(4e-4, gt=0, le=10, description="learning rate η of every optimiser; in "
                     "(0, 10] (a diverging run, for the health rules, takes 5)")
    tau: Real = Field(0.005, gt=0, le=1, description="target network update rate; in (0, 1]")
    gamma: Real = Field(0.99, gt=0, le=1, description="discount factor; in (0, 1]")
    policy_delay: Count = Field(2, le=100, description="TD3 delayed policy update frequency "
                                "f (not CrossQ's, torchrl- or sb3-: the paper's 3, fixed); 1 "
                                "to 100")
    noise_mu: Real = Field(1.0, ge=0, le=10, description="initial Gaussian exploration σ "
                           "(μ); 0 to 10 (actions are in [-1, 1])")
    noise_kappa: Real = Field(0.01, ge=0, lt=1, description="per-episode noise decay κ; in "
                              "[0, 1)")
    noise_floor: Real = Field(0.05, ge=0, le=10, description="σ never decays below this; 0 "
                              "to 10")
    alpha_init: Real = Field(0.9, gt=0, le=100, description="SAC entropy coefficient at "
                             "start; in (0, 100]")
    alpha_min: Real | None = Field(
        None, gt=0, le=100, description="SAC with sac_alpha=tuned, torchrl-redq, "
        "torchrl-crossq: α is never tuned below this (None: no bound; docs/health.md says "
        "why that is the default); in (0, 100], at most alpha_max")
    alpha_max: Real | None = Field(
        None, gt=0, le=100, description="SAC with sac_alpha=tuned, torchrl-redq, "
        "torchrl-crossq: α is never tuned above this (None: no bound); in (0, 100]")
    sac_target_q: StrictBool = Field(
        False, description="SAC: also keep target Q-critics (TorchRL's default); the paper's "
        "Table 2 has none, V's target comes from the live Q-critics")
    hidden: Count = Field(256, le=4096, description="hidden width of every network; 1 to "
                          "4096")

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

    schedule_episodes: Count | None = Field(
        None, le=1_000_000, description="MAX_EPISODE of Eq. 4, the blend rate's denominator "
        "(None: episodes); at least episodes, at most 1,000,000: with episodes 1000 and "
        "schedule_episodes 5000 a run is exactly the first 1000 episodes of the paper's")

    # Remedies for learning from the guide (docs/remedies.md): all off by default.
    critic_norm: CriticNorm = Field(
        "none", description="'layernorm': LayerNorm after each hidden layer of every critic "
        "(RLPD, Ball et al. 2023)")
    bc_alpha: Real | None = Field(
        None, gt=0, le=100, description="TD3+BC's α (Fujimoto & Gu 2021; 2.5 there): the actor "
        "loss becomes −λ Q(s, π(s)) + (π(s) − a)², λ = α / mean|Q|, a the stored action (SAC: "
        "its mean action); None: off; in (0, 100]")
    bc_fade: StrictBool = Field(
        False, description="with bc_alpha: weigh the behaviour-cloning term by the guide's "
        "share 1 − rate, so it fades with the guide")
    target_clip: StrictBool = Field(
        False, description="clip critic targets to the return's feasible range: the worst "
        "per-step reward / (1 − γ) up to the return cap")
    bootstrap_guide: StrictBool = Field(
        False, description="IBRL (Hu et al. 2023): the critic target takes the larger of "
        "Q'(s', π'(s')) and Q'(s', g(s')), g(s') the guide's action at s' (stored)")
    warmup_steps: int = Field(
        0, strict=True, ge=0, le=1_000_000, description="uniform-random actions for a member's "
        "first N env steps, and no update before them (TD3's reference practice); 0 to "
        "1,000,000")
    noise_after_blend: StrictBool = Field(
        False, description="add the exploration's deviation from the greedy action after "
        "the blend, at full weight (DDPG/TD3: executed noise σ instead of rate · σ; SAC: its "
        "sample's deviation from tanh of its mean)")

    eval_every: Count = Field(100, le=1_000_000, description="greedy evaluation every K "
                              "episodes; 1 to 1,000,000")
    eval_episodes: Count = Field(5, le=1000, description="episodes per greedy evaluation; 1 "
                                 "to 1000")
    checkpoint_every: Count = Field(50, le=1_000_000, description="checkpoint every N "
                                    "episodes; 1 to 1,000,000")
    final_eval_episodes: int = Field(
        50, strict=True, ge=0, le=1000, description="the final evaluation at a run's end: "
        "its final and best actors played greedily on N fixed scenarios of their own, with "
        "the guide alone and the arm at rest on the same ones (harness/training/"
        "final_eval.py); 0 (none) to 1000. Changes no training: not in the config hash")
    gif: StrictBool = Field(True, description="render one greedy episode to a GIF at the end")
    device: str = Field("cpu", pattern=r"^(cpu|auto|cuda(:[0-9]{1,3})?)$",
                        description="torch device: cpu, cuda, cuda:N or auto")
    threads: Count = Field(1, description="torch intra-op threads of this run; 1 to this "
                           "machine's core count (os.cpu_count())")
    env: str = Field(DEFAULT_ENV, description="gymnasium env id, looked up in gymnasium's "
                     "registry (after importing harness.env_registry.ENV_PACKAGES: "
                     "envs/), "
                     "never imported: 'module:Id' is refused; at most "
                     f"{ENV_ID_MAX} characters of A-Z a-z 0-9 _ . - /; docs/environment.md "
                     "says what another env than the UR5 one gives and refuses")
    env_options: dict[str, float | int | bool | str] = Field(
        default_factory=dict, max_length=64,
        description="extra keyword arguments for the environment (at most 64)"
    )

    @field_validator("threads")
    @classmethod
    def _threads(cls, value: int) -> int:
        cores = os.cpu_count() or 1
        if value > cores:
            raise ValueError(f"{value} is more than this machine's {cores} cores "
                             "(os.cpu_count())")
        return value

    @field_validator("env")
    @classmethod
    def _env_id(cls, value: str) -> str:
        # Checked as text only: the lookup in the registry is check_env's.
        if ":" in value:
            raise ValueError(f"{short(value)} has the form module:Id, which would import a "
                             "module; give a registered gymnasium id (docs/environment.md)")
        if not _ENV_ID.fullmatch(value):
            raise ValueError(f"{short(value)} is not a gymnasium id (1 to {ENV_ID_MAX} "
                             "characters of A-Z a-z 0-9 _ . - /)")
        return value

    @field_validator("env_options")
    @classmethod
    def _env_options(cls, value: dict[str, Any], info: ValidationInfo) -> dict[str, Any]:
        if info.data.get("env") == DEFAULT_ENV:  # another env (or a refused id): not here
            check_env_options(value)
        return value

    @model_validator(mode="after")
    def _fields_agree(self) -> RunConfig:
        # Before the env is probed: these cost nothing.
        if self.batch_size > self.buffer_size:
            raise ValueError(f"batch_size: {self.batch_size} is more than buffer_size "
                             f"{self.buffer_size}")
        if self.schedule_episodes is not None and self.schedule_episodes < self.episodes:
            raise ValueError(f"schedule_episodes: {self.schedule_episodes} is less than "
                             f"episodes {self.episodes} (the rate would pass 1)")
        if self.algo in PEER_ALGOS:
            changed = [k for k, v in REMEDY_DEFAULTS.items() if getattr(self, k) != v]
            if changed:
                raise ValueError(f"{changed[0]}: not implemented by the sb3-* peers")
        if self.algo in TORCHRL_ALGOS:
            changed = [k for k in LEARNER_REMEDIES if getattr(self, k) != REMEDY_DEFAULTS[k]]
            if changed:
                raise ValueError(f"{changed[0]}: not implemented by the torchrl-* learners")
        if self.bc_fade and self.bc_alpha is None:
            raise ValueError("bc_fade: only with bc_alpha (the term it weighs)")
        if self.alpha_min is not None and self.alpha_max is not None \
                and self.alpha_min > self.alpha_max:
            raise ValueError(f"alpha_min: {self.alpha_min} is more than alpha_max "
                             f"{self.alpha_max}")
        return self

    @model_validator(mode="after")
    def _env_fits(self) -> RunConfig:
        check_env(self)
        return self

    @model_validator(mode="after")
    def _one_update_a_step_for_ours(self) -> RunConfig:
        # The loop makes one stacked update a frame (Algorithm 1): a run asking for more
        # would silently get one. stable-baselines3's peers take gradient_steps as asked.
        if self.updates_per_step != 1 and not self.algo.startswith(PEER_PREFIX):
            raise ValueError(f"updates_per_step: {self.algo} makes one update an env step "
                             f"(the paper's Algorithm 1); got {self.updates_per_step} "
                             "(only the sb3-* peers take another)")
        return self

    @model_validator(mode="after")
    def _batch_splits_between_q_critics(self) -> RunConfig:
        # TorchRL's SAC (with a value network) trains each Q-critic on half the batch.
        if self.algo in ("sac", "torchrl-sac") and self.batch_size % 2:
            raise ValueError(f"batch_size: SAC needs an even batch, got {self.batch_size}")
        return self

    @property
    def max_episode(self) -> int:
        """Eq. 4's MAX_EPISODE: ``schedule_episodes``, else ``episodes``."""
        return self.schedule_episodes or self.episodes

    @property
    def family(self) -> str:
        """The algorithm whose values and health rules this run's shares: ``ddpg``,
        ``td3`` or ``sac`` for ours and TorchRL's; REDQ and CrossQ are SAC with another
        critic (soft values, α tuned: ``harness/training/algos/torchrl_redq.py``). A
        peer (``sb3-*``) is its own: its rows have SB3's losses and no Q diagnostics,
        which no health rule can read."""
        algo = self.algo.removeprefix(TORCHRL_PREFIX)
        return "sac" if algo in ("redq", "crossq") else algo

    @property
    def tunes_alpha(self) -> bool:
        """Whether α is tuned: ``sac_alpha: tuned`` for SAC, always for REDQ and CrossQ."""
        return self.family == "sac" and (self.sac_alpha == "tuned" or
                                         self.algo in ("torchrl-redq", "torchrl-crossq"))

    def applies(self, field: str) -> bool:
        """Whether ``field`` means something to this run's algorithm (``_ALGO_ONLY``)."""
        # sb3-sac and torchrl-sac have SAC's fields, sb3-crossq torchrl-crossq's
        algo = self.algo.removeprefix(PEER_PREFIX).removeprefix(TORCHRL_PREFIX)
        return algo in _ALGO_ONLY.get(field, (algo,))

    def config_hash(self) -> str:
        """Stable 12-hex-digit hash of everything that determines the run's result.

        Left out: the fields of ``NOT_HASHED``, another algorithm's fields, and each
        reading at the value the code had before the reading became a field.
        """
        data = {k: v for k, v in self.model_dump().items()
                if k not in NOT_HASHED and self.applies(k)
                and not (k in HASH_BASELINE and v == HASH_BASELINE[k])
                and not (k == "schedule_episodes" and v == self.episodes)}  # = the default
        if data.get("env_options"):
            data["env_options"] = self._options_off_default()
        blob = json.dumps(data, sort_keys=True, separators=(",", ":"), default=str)
        return hashlib.sha256(blob.encode()).hexdigest()[:12]

    def _options_off_default(self) -> dict[str, Any]:
        """The UR5 env's options that differ from the env's defaults (an option set to
        its default computes what leaving it out does, so it hashes as left out); another
        env's options as given."""
        if self.env != DEFAULT_ENV:
            return dict(self.env_options)
        from envs.options import option_defaults  # lazy: imports gymnasium (≈ 0.5 s)

        defaults = option_defaults()
        return {k: v for k, v in self.env_options.items()
                if k not in defaults or v != defaults[k]}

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
        time limit, in ``harness.training.env_adapter``)."""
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


def check_env(config: RunConfig) -> None:
    """Raise ``ValueError`` (naming the field) when ``config`` cannot run on its env.

    The UR5 env is known and not built; another env is looked up in the registry
    (``harness.env_registry.env_spec``), then probed once (``harness.env_registry.probe``):
    a module below this one, so validation imports nothing above the config.
    """
    if config.algo in PEER_ALGOS and config.strategy in GUIDED:
        raise ValueError(f"strategy: {config.algo} has no guided action selection "
                         f"({config.strategy!r}); use 'random'")
    if config.env == DEFAULT_ENV:
        return
    # imports gymnasium, not PyBullet; the registry module does not import this one
    from harness.env_registry import GUIDE, env_spec, probe

    env_spec(config.env)
    for name in UR5_ONLY:
        if getattr(config, name) != RunConfig.model_fields[name].default:
            raise ValueError(f"{name}: {getattr(config, name)!r} is a setting of the UR5 env "
                             f"({DEFAULT_ENV}) only; {config.env} has none")
    found = probe(config.env, tuple(sorted(config.env_options.items())))
    if config.strategy in GUIDED and not found.guide:
        raise ValueError(f"strategy: {config.strategy!r} blends in the env's guide "
                         f"(info['{GUIDE}']), and {config.env} gives none; use 'random'")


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
    if not any(Path(p).exists() for p in _GPU_DRIVER_FILES):  # no GPU driver: no CUDA,
        if name == "auto":  # answered without importing torch (seconds)
            return "cpu"
        raise ValueError(f"device: {name!r} requested but CUDA is not available")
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
# What a machine whose torch can see a GPU has: NVIDIA's driver, or ROCm's (whose torch
# answers torch.cuda too).
_GPU_DRIVER_FILES = ("/proc/driver/nvidia/version", "/dev/nvidiactl", "/dev/kfd")


def error_message(err: Mapping[str, Any]) -> str:
    """One error of a RunConfig ``ValidationError`` as a message, without its field.

    A validator's ``ValueError`` is its own text; any other error is pydantic's message
    and the input, quoted short (``Input should be a valid integer (got True)``).
    """
    if err["type"] == "value_error":
        return str(err["ctx"]["error"])
    return f"{err['msg']} (got {short(err.get('input'))})"


def error_line(exc: ValidationError) -> str:
    """The first error of ``exc`` as one message naming its field: ``<field>: <message>``.

    A model-level validator's message names its field itself (``batch_size: …``).
    """
    err = exc.errors()[0]
    where = ".".join(str(part) for part in err["loc"])
    return f"{where}: {error_message(err)}" if where else error_message(err)


# Budgets per profile; everything not named keeps the paper's default above.
PROFILES: dict[str, dict[str, Any]] = {
    # Seconds per run: for tests and for checking that the pipeline works end to end.
    "smoke": dict(
        episodes=3, max_steps=12, batch_size=8, buffer_size=2_000, hidden=16,
        eval_every=2, eval_episodes=1, checkpoint_every=1, gif=False,
        final_eval_episodes=1,
    ),
    # The default study on a 2-core machine (see docs/profiles.md for the arithmetic).
    "quick": dict(
        episodes=200, max_steps=30, batch_size=64, buffer_size=100_000, hidden=64,
        eval_every=20, eval_episodes=3, checkpoint_every=20, final_eval_episodes=20,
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
