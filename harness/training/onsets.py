"""When a run's mechanism shows itself: four onsets read from what every run logs.

The dynamic runs fail in a sequence — the actor saturates, its critic
then rates its own corner of the action box above any return the task can give, the
training episodes stop succeeding once the guide's weight fades, and the greedy policy
never reaches the target alone. These onsets time each step for one run, from its
per-episode rows and its evaluations; the recorder logs them as ``onset/<name>`` when the
run ends, and the report computes them again from the stored tables (so runs recorded
before the metrics existed get them too).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import pandas as pd

SATURATED = 0.9  # share of action components within 1 % of ±1 (learner/saturation)
ONSETS: tuple[str, ...] = ("saturation", "q_over_cap", "last_success", "last_success_rate",
                           "greedy_reached")
"""- ``saturation``: the first episode whose mean actor saturation exceeds 0.9;
- ``q_over_cap``: the first episode whose mean Q (on the batch or at π(s)) exceeds the
  upper bound of a sound Q (``harness.health.rules.q_bounds``: the return cap, plus SAC's
  entropy bonus);
- ``last_success``: the last training episode that succeeded, and ``last_success_rate``
  the blend rate in it (the policy's weight; 1 − rate was the guide's);
- ``greedy_reached``: the first evaluation at which the greedy policy alone reached the
  target in at least one scenario.
NaN where it never happened, or where the run logs no value to see it by
(:func:`recorded` tells the two apart)."""

#: the columns each onset is read from (episode rows; ``greedy_reached``: evaluations)
SOURCES: dict[str, tuple[str, ...]] = {
    "saturation": ("saturation",), "q_over_cap": ("q_batch", "q_policy"),
    "last_success": ("success",), "last_success_rate": ("success", "rate"),
    "greedy_reached": ("reached_rate",)}


def _first(episodes: pd.Series, where: pd.Series) -> float:
    hit = episodes[where.fillna(False).astype(bool)]
    return float(hit.iloc[0]) if len(hit) else math.nan


def onsets(episodes: pd.DataFrame, evals: pd.DataFrame, q_cap: float) -> dict[str, float]:
    """The :data:`ONSETS` of one run from its episode rows and its evaluations."""
    nan = pd.Series(math.nan, index=episodes.index)
    ep = episodes["episode"] if "episode" in episodes else pd.Series(range(1, len(episodes) + 1))
    q = pd.concat([episodes.get("q_batch", nan), episodes.get("q_policy", nan)],
                  axis=1).max(axis=1)
    success = episodes.get("success", nan).fillna(0) > 0
    last = episodes[success]
    reached = evals["reached_rate"] > 0 if "reached_rate" in evals else pd.Series(dtype=bool)
    return {
        "saturation": _first(ep, episodes.get("saturation", nan) > SATURATED),
        "q_over_cap": _first(ep, q > q_cap),
        "last_success": float(last["episode"].iloc[-1]) if len(last) else math.nan,
        "last_success_rate": float(last["rate"].iloc[-1]) if len(last) and "rate" in last
        else math.nan,
        "greedy_reached": _first(evals["episode"], reached) if len(reached) else math.nan,
    }


def _has(frame: pd.DataFrame, column: str) -> bool:
    return column in frame and bool(frame[column].notna().any())


def recorded(episodes: pd.DataFrame, evals: pd.DataFrame) -> dict[str, bool]:
    """Per onset of :data:`ONSETS`: whether the run logs a value it can be seen by (a
    TorchRL learner gives no ``saturation``: its onset is unrecorded, not "never")."""
    out = {}
    for name, columns in SOURCES.items():
        frame = evals if name == "greedy_reached" else episodes
        seen = [_has(frame, c) for c in columns]
        out[name] = any(seen) if name == "q_over_cap" else all(seen)
    return out


def from_rows(rows: Sequence[dict[str, float]], evals: Sequence[dict[str, float]],
              q_cap: float) -> dict[str, float]:
    """:func:`onsets` of a member's rows and evaluations as the recorder keeps them."""
    return onsets(pd.DataFrame(list(rows)), pd.DataFrame(list(evals)), q_cap)
