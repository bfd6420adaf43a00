"""The health rules of a run's learner, as data, and the bounds their thresholds use.

:data:`RULES` is the one list of rules (``docs/health.md`` explains each rule, its
threshold and why); :func:`check_rules` checks a list against the schema of
:class:`Rule`; :func:`q_bounds` derives the Q bounds from the config and
``envs/rewards.py``. :class:`harness.health.monitor.HealthMonitor` applies the rules.

A diagnostic is NaN where it was not computed (before the first update; the actor's
columns in an episode with no actor update; ``entropy`` outside SAC): NaN is "absent",
never a value, except in the ``non_finite`` rule (see :data:`EXPECTED_WITH`).
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Literal

from envs import rewards
from harness.config import DEFAULT_ENV, RunConfig
from harness.contract import LEARNER_COLUMNS

Check = Literal["above", "at_least", "below", "non_finite"]
Bound = Literal["const", "alpha_init", "first", "return_cap", "q_floor", "rest_return"]
Source = Literal["episode", "eval"]
Action = Literal["tag", "stop"]
CHECKS: tuple[str, ...] = ("above", "at_least", "below", "non_finite")
BOUNDS: tuple[str, ...] = ("const", "alpha_init", "first", "return_cap", "q_floor",
                           "rest_return")
SOURCES: tuple[str, ...] = ("episode", "eval")
ACTIONS: tuple[str, ...] = ("tag", "stop")
ALL_ALGOS: tuple[str, ...] = ("ddpg", "td3", "sac")

#: The episode return cap (``envs.env.UR5ReachEnv(max_return=200.0)``; ``env.max_return``).
RETURN_CAP = 200.0
#: The learner diagnostics of an ``episodes.parquet`` row (docs/mlflow_schema.md).
DIAGNOSTICS: tuple[str, ...] = LEARNER_COLUMNS
#: Column → the loss column that is finite whenever the column must be: a diagnostic of
#: an optimiser group exists in every episode in which that group stepped. Columns mapped
#: to None must be finite in every row that has them. ``entropy`` only for SAC.
EXPECTED_WITH: dict[str, str | None] = {
    "q_batch": "loss_critic", "td_error": "loss_critic", "grad_critic": "loss_critic",
    "q_policy": "loss_actor", "saturation": "loss_actor", "grad_actor": "loss_actor",
    "entropy": "loss_actor", "loss_actor": "loss_actor", "loss_critic": "loss_critic",
    "buffer_fill": None, "explore": None, "return": None}


@dataclass(frozen=True)
class Rule:
    """One health rule.

    The threshold is ``factor × base``, ``base`` by ``bound``: ``const`` 1;
    ``alpha_init`` the config's α at start; ``first`` the column's first finite value in
    the run; ``return_cap`` :func:`q_bounds`' upper bound; ``q_floor`` its lower bound.
    ``check``: ``above`` (value > threshold), ``at_least`` (≥), ``below`` (<) or
    ``non_finite`` (see :data:`EXPECTED_WITH`; no threshold). With several ``columns``
    the most extreme finite value counts. The rule breaks when the check holds in
    ``episodes`` consecutive episodes that have a value (NaN neither counts nor resets).
    ``source``: the rows it reads, the training episodes' (``episode``) or the greedy
    evaluations' (``eval``: ``episodes`` then counts evaluations). Bound ``rest_return``
    is not a product: the threshold is ``rest − max(factor × |rest|, worst_fraction ×
    worst)`` with ``rest`` the evaluation row's own ``rest_return`` (an arm at rest on
    the same scenarios, :class:`harness.training.evaluation.Evaluator`) and ``worst`` the most
    negative return an episode can have (``max_steps`` × :func:`step_reward_floor`'s
    size), so the margin scales with the episode length at every budget. ``falling``:
    the rule also needs the value not to improve over the ``episodes`` rows of the
    streak (the last no better than the first), so a policy that is still learning is
    not flagged however low it starts.
    """

    name: str
    columns: tuple[str, ...]
    check: Check
    bound: Bound
    factor: float
    meaning: str
    episodes: int = 1
    action: Action = "tag"
    algos: tuple[str, ...] = ALL_ALGOS
    source: Source = "episode"
    worst_fraction: float = 0.0
    falling: bool = False


RULES: tuple[Rule, ...] = (
    Rule("alpha_above_bound", ("explore",), "above", "alpha_init", 10.0, algos=("sac",),
         meaning="SAC's entropy coefficient α rose above 10 × alpha_init: the entropy "
         "term outweighs Q in the actor's loss and the policy is pushed towards noise"),
    Rule("alpha_growth", ("explore",), "at_least", "first", 100.0, algos=("sac",),
         meaning="α grew by two orders of magnitude over the run's first α: the α loss "
         "keeps raising it (entropy stays below its target) and nothing bounds it"),
    Rule("q_above_cap", ("q_batch", "q_policy"), "above", "return_cap", 1.0,
         meaning="the critic values a state-action above the return cap, which no "
         "episode return can exceed: the critic over-estimates (diverges upwards)"),
    Rule("q_below_floor", ("q_batch", "q_policy"), "below", "q_floor", 1.0,
         meaning="the critic values a state-action below the most negative per-step "
         "reward / (1 − γ), the value of the worst reward forever: it diverges downwards"),
    Rule("saturation", ("saturation",), "above", "const", 0.9, episodes=20,
         meaning="over 90 % of the greedy policy's action components sit within 1 % of "
         "the bounds for 20 episodes in a row: a bang-bang policy (all joints at full "
         "speed), its tanh saturated and its gradient vanishing"),
    Rule("worse_than_rest", ("return",), "below", "rest_return", 1.0, episodes=3,
         source="eval", worst_fraction=0.25, falling=True,
         meaning="at 3 greedy evaluations in a row the learned policy (no guide, no "
         "noise) does worse than an arm held at rest on the same scenarios, by more than "
         "the rest return's size and a quarter of the worst possible return, and is not "
         "improving (the third no better than the first): not a policy that has not "
         "learned yet (an untrained policy's small actions score about the rest return) "
         "nor one still climbing, but one that learned to do worse than doing nothing, "
         "such as all joints at full speed"),
    Rule("non_finite", tuple(EXPECTED_WITH), "non_finite", "const", 1.0, action="stop",
         meaning="a diagnostic is inf, or NaN where the update computed it: the "
         "networks hold non-finite numbers and nothing after this is meaningful"),
)


def check_rules(rules: Iterable[Rule]) -> tuple[Rule, ...]:
    """``rules`` as a tuple, after checking the schema; ``ValueError`` names the rule."""
    out = tuple(rules)
    names = [r.name for r in out]
    for r in out:
        problem = (f"check {r.check!r} is not one of {CHECKS}" if r.check not in CHECKS else
                   f"bound {r.bound!r} is not one of {BOUNDS}" if r.bound not in BOUNDS else
                   f"action {r.action!r} is not one of {ACTIONS}" if r.action not in ACTIONS
                   else "no columns" if not r.columns else
                   f"episodes must be >= 1, got {r.episodes}" if r.episodes < 1 else
                   f"factor must be finite and > 0, got {r.factor}"
                   if not (math.isfinite(r.factor) and r.factor > 0) else
                   f"unknown algo in {r.algos}" if set(r.algos) - set(ALL_ALGOS) else
                   f"worst_fraction must be in [0, 1], got {r.worst_fraction}"
                   if not 0.0 <= r.worst_fraction <= 1.0 else
                   "worst_fraction is a margin of bound rest_return only"
                   if r.worst_fraction and r.bound != "rest_return" else
                   f"source {r.source!r} is not one of {SOURCES}" if r.source not in SOURCES
                   else "bound rest_return reads evaluation rows (source eval)"
                   if (r.bound == "rest_return") != (r.source == "eval") else
                   "name used twice" if names.count(r.name) > 1 else None)
        if problem:
            raise ValueError(f"health rule {r.name!r}: {problem}")
    return out


check_rules(RULES)


def step_reward_floor(reward: str, params: rewards.RewardParams | None = None) -> float:
    """The most negative per-step reward of a reward subset (each term's minimum, summed).

    For a ∈ [−1, 1]^6 the action's 2-norm lies in [0, √6]. R_target > 0 (Eq. 7 is
    positive and tends to 0 far away); R_obstacle ≥ −1 (at contact); R_energy ≥
    −tanh(√6); R_time ≥ e^(−√6) − 1 (near branch, full speed). Each term's minimum is
    evaluated with ``envs.rewards`` at these extremes; the sum is a bound (the terms do
    not all reach their minima at one step), never an over-estimate.
    """
    p = params or rewards.RewardParams()
    top = math.sqrt(6.0)
    floor = {
        "target": 0.0,
        "obstacle": rewards.r_obstacle(0.0, 0.0, p.d_ref1, p.p),
        "energy": min(rewards.r_energy(a) for a in (0.0, top)),
        "time": min(rewards.r_time(a, d, p.d_ref2, p.r_time_far)
                    for a in (0.0, top) for d in (0.0, p.d_ref2)),
    }
    try:
        terms = rewards.SUBSETS[reward]
    except KeyError:
        raise ValueError(f"unknown reward subset {reward!r}; choose from "
                         f"{sorted(rewards.SUBSETS)}") from None
    return float(sum(floor[t] for t in terms))


ACTION_DIM = 6  # the UR5's joints: the dimension of every action


def q_bounds(config: RunConfig) -> tuple[float, float]:
    """(lower, upper) bound of a sound Q: (:func:`step_reward_floor` / (1 − γ), return cap).

    The cap is ``env.max_return`` when the run sets it, else :data:`RETURN_CAP`; the
    floor is −inf for γ = 1 (no bound). SAC's Q is a *soft* value: it also sums the
    discounted entropy bonus −α log π (so do its family's, ``RunConfig.family``: REDQ,
    CrossQ, the peers' and TorchRL's SAC). That bonus is at most α · |A| · log 2 a step (the
    entropy of the uniform policy on [-1, 1]^|A|, the largest a bounded action can have),
    so SAC's cap is raised by α_max · |A| · log 2 / (1 − γ) (α_max: ``alpha_max`` if set,
    else ``alpha_init``, or 10 × ``alpha_init`` when α is tuned without a bound); and it
    has no floor, since a near-deterministic policy's log π, hence −α log π, is
    unbounded below. Another env than the UR5 one has no known reward bounds: (−inf, inf)."""
    if config.env != DEFAULT_ENV:
        return -math.inf, math.inf
    low, high = _reward_q_bounds(config)
    if config.family == "sac":
        alpha = config.alpha_init
        if config.tunes_alpha:
            alpha = config.alpha_max or 10.0 * config.alpha_init
        bonus = alpha * ACTION_DIM * math.log(2.0)
        high += bonus / (1.0 - config.gamma) if config.gamma < 1 else math.inf
        low = -math.inf
    return low, high


def _reward_q_bounds(config: RunConfig) -> tuple[float, float]:
    opts = config.env_options
    keys = ("delta", "d_ref1", "p", "d_ref2", "d_target_floor")
    params = rewards.RewardParams(**{k: float(opts[k]) for k in keys if k in opts},
                                  r_time_far=config.r_time_far)
    r_min = step_reward_floor(config.reward, params)
    low = r_min / (1.0 - config.gamma) if config.gamma < 1 else -math.inf
    return low, float(opts.get("max_return", RETURN_CAP))
