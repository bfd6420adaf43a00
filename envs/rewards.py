"""Reward terms of Eq. 6-11 (paper §4.4), the Table 5 subsets and the episode cap.

Every distance here is in **centimetres**; ``a_norm`` is the 2-norm of the normalised
action a ∈ [-1, 1]^6 (SPEC §3: A is the normalised action).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

TERMS = ("target", "obstacle", "energy", "time")
# The one place that says which terms each reward subset sums (paper Table 5).
SUBSETS: dict[str, tuple[str, ...]] = {
    "all": TERMS,
    "target_obstacle": ("target", "obstacle"),
    "energy_time": ("energy", "time"),
}
# Readings of Eq. 11's far branch (docs/readings.md): ``equation`` is the formula as
# printed, 1 / (1 + e^‖A‖); ``prose`` is §4.4's "positively correlated with the
# amplitude", 1 / (1 + e^−‖A‖).
R_TIME_FAR: tuple[str, ...] = ("equation", "prose")
# How the step that reaches the return cap ends the episode: ``terminate`` (a terminal
# state, no bootstrap) or ``truncate`` (a time-limit-like end, the learner bootstraps).
RETURN_CAP: tuple[str, ...] = ("terminate", "truncate")


@dataclass(frozen=True)
class RewardParams:
    """Constants of Eq. 7-11 (paper Table 3) plus the R_target guard.

    ``d_target_floor`` (cm): R_target is evaluated at max(d_target, floor), so it never
    exceeds 2 / floor² (2 per step with the default 1 cm) as d_target → 0.
    ``r_time_far``: which reading of Eq. 11's far branch R_time uses (:data:`R_TIME_FAR`).
    """

    delta: float = 8.0
    d_ref1: float = 15.0
    p: float = 0.5
    d_ref2: float = 5.0
    d_target_floor: float = 1.0
    r_time_far: str = "equation"

    def __post_init__(self) -> None:
        _check_r_time_far(self.r_time_far)
        for name in ("delta", "d_ref1", "p"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")
        if not self.d_ref2 >= 0:
            raise ValueError(f"d_ref2 must be >= 0, got {self.d_ref2}")
        if not 0 < self.d_target_floor < self.delta:
            raise ValueError(
                f"d_target_floor must lie in (0, delta={self.delta}), got {self.d_target_floor}"
            )


def r_target(d_target: float, delta: float = 8.0, d_floor: float = 1.0) -> float:
    """Eq. 7, attraction (Huber-shaped): 2/d² if d < δ else 1/(δ(d − δ/2)); d ≥ d_floor."""
    d = max(abs(d_target), d_floor)
    if d < delta:
        return 2.0 / (d * d)
    return 1.0 / (delta * (d - 0.5 * delta))


def r_obstacle(
    d_obstacle1: float, d_obstacle2: float, d_ref1: float = 15.0, p: float = 0.5
) -> float:
    """Eq. 8-9, repulsion: −(d_ref1 / (d_obstacle + d_ref1))^p, d_obstacle = min(d1, d2).

    A penetration (negative distance) counts as 0, which keeps the term in [-1, 0).
    """
    d = max(min(d_obstacle1, d_obstacle2), 0.0)
    return -((d_ref1 / (d + d_ref1)) ** p)


def r_energy(a_norm: float) -> float:
    """Eq. 10: −tanh(‖A‖₂)."""
    return -math.tanh(a_norm)


def _check_r_time_far(far: str) -> None:
    if far not in R_TIME_FAR:
        raise ValueError(f"r_time_far must be one of {', '.join(R_TIME_FAR)}, got {far!r}")


def r_time(a_norm: float, d_target: float, d_ref2: float = 5.0, far: str = "equation") -> float:
    """Eq. 11: e^(−‖A‖₂) − 1 if d_target < d_ref2, else the far branch.

    The far branch is 1 / (1 + e^(‖A‖₂)) with ``far="equation"`` (Eq. 11 as printed:
    falls with ‖A‖, 0.5 at rest) and 1 / (1 + e^(−‖A‖₂)) with ``far="prose"`` (§4.4's
    "positively correlated with the amplitude": rises with ‖A‖, also 0.5 at rest).
    """
    if d_target < d_ref2:
        return math.exp(-a_norm) - 1.0
    if far == "equation":
        return 1.0 / (1.0 + math.exp(a_norm))
    _check_r_time_far(far)
    return 1.0 / (1.0 + math.exp(-a_norm))


def compute_terms(
    d_target: float,
    d_obstacle1: float,
    d_obstacle2: float,
    a_norm: float,
    params: RewardParams,
) -> dict[str, float]:
    """All four terms for one step (distances in cm), whatever the subset."""
    return {
        "target": r_target(d_target, params.delta, params.d_target_floor),
        "obstacle": r_obstacle(d_obstacle1, d_obstacle2, params.d_ref1, params.p),
        "energy": r_energy(a_norm),
        "time": r_time(a_norm, d_target, params.d_ref2, params.r_time_far),
    }


def combine(terms: dict[str, float], subset: str) -> float:
    """Sum of the terms that ``subset`` (a key of :data:`SUBSETS`) selects."""
    try:
        names = SUBSETS[subset]
    except KeyError:
        raise ValueError(
            f"unknown reward_subset {subset!r}; choose from {sorted(SUBSETS)}"
        ) from None
    return float(sum(terms[n] for n in names))


def cap_reward(reward: float, episode_return: float, max_return: float) -> tuple[float, bool]:
    """Clip this step's reward so the return lands exactly on ``max_return``.

    Returns ``(reward, capped)``; ``capped`` means the return has reached the cap and the
    episode ends: as terminated or as truncated, by the env's ``return_cap``
    (:data:`RETURN_CAP`).
    """
    if episode_return + reward >= max_return:
        return max_return - episode_return, True
    return reward, False


def succeeded(episode_return: float) -> bool:
    """The paper's success (§5.2): "when the reward exceeds 0, the trajectory planning task
    is considered completed" — an episode whose return is above 0."""
    return episode_return > 0
