"""Whether a remedy acted: the remedies page's *did not act* marking (docs/remedies.md,
*When a remedy acted*).

A remedy that is on but never changes anything is no test of it. A run of a remedy arm
**did not act** when

- its engagement (``harness.contract.ENGAGEMENT``, one column per remedy that has one:
  :data:`ENGAGED_BY`) is recorded and 0 in every episode, for every remedy of the arm; or
- its return curves equal those of the no-remedy run (label ``none``) of the same
  algorithm, reward and seed: the training episodes' returns and the greedy
  evaluations', as many of each and none further from that run's than
  :data:`SAME_RETURNS` (runs recorded before the engagement columns are judged by this
  alone).

It **acted** when some engagement is above 0 or its returns differ from that run's, and
it is *unknown* when neither can be told (no engagement recorded and no such run).
An arm (remedy × algorithm) acted in k of its n runs (one a seed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import pandas as pd

from harness.contract import (
    ENGAGE_BC,
    ENGAGE_BOOTSTRAP,
    ENGAGE_CLIP,
    ENGAGE_GUIDE,
    ENGAGE_WARMUP,
)
from reports.fetch import GridData

#: a remedy of :func:`reports.remedies.remedy_of`'s labels → its engagement column (the
#: others, ``layernorm`` and ``noise_after_blend``, change every step: none to record)
ENGAGED_BY = {"bc": ENGAGE_BC, "bc_fade": ENGAGE_BC, "target_clip": ENGAGE_CLIP,
              "bootstrap_guide": ENGAGE_BOOTSTRAP, "handover": ENGAGE_GUIDE,
              "warmup": ENGAGE_WARMUP}
#: the largest |return − the no-remedy run's return| over the episodes for "equal"
SAME_RETURNS = 1e-3
NONE = "none"  # the label of the no-remedy arm (reports.remedies.remedy_of)
DID_NOT_ACT = "did not act"
RULE = (f"a run did not act when its remedy's engagement is 0 in every episode, or its "
        f"training and greedy returns equal the no-remedy run's of the same algorithm and "
        f"seed (max |difference| <= {SAME_RETURNS:g}); an arm that did not act in any "
        "seed is no test of its remedy")


NEVER_ENGAGED, SAME_CURVE = "engagement 0 in every episode", "returns equal"


@dataclass(frozen=True)
class RunActed:
    """One run's answer: ``acted`` True / False / None (unknown); when it did not act,
    ``why`` (:data:`NEVER_ENGAGED` or :data:`SAME_CURVE`), and for :data:`SAME_CURVE`
    ``gap``, the largest return difference (inf otherwise)."""

    acted: bool | None
    why: str = ""
    gap: float = math.inf


@dataclass(frozen=True)
class ArmActed:
    """An arm's runs (one a seed) judged by :func:`run_acted`."""

    runs: tuple[RunActed, ...]

    @property
    def n(self) -> int:
        """The arm's runs."""
        return len(self.runs)

    @property
    def acted(self) -> int:
        """The runs that acted."""
        return sum(r.acted is True for r in self.runs)

    @property
    def did_not(self) -> int:
        """The runs that did not act."""
        return sum(r.acted is False for r in self.runs)

    @property
    def none_acted(self) -> bool:
        """Every run of the arm is known not to have acted."""
        return self.n > 0 and self.did_not == self.n

    def reasons(self) -> str:
        """Why the runs that did not act did not (each reason counted when they differ)."""
        never = sum(r.why == NEVER_ENGAGED for r in self.runs)
        same = [r.gap for r in self.runs if r.why == SAME_CURVE]
        gap = max(same, default=0.0)
        parts = [(never, NEVER_ENGAGED),
                 (len(same), f"returns within {gap:.1g} of the no-remedy run's" if gap
                  else "returns equal to the no-remedy run's")]
        parts = [(n, text) for n, text in parts if n]
        if len(parts) == 1:
            return parts[0][1]
        return "; ".join(f"{text} in {n}" for n, text in parts)

    def cell(self) -> str:
        """The arm's *Acted* cell: ``yes (3 of 3 seeds)``, ``did not act (3 of 3 seeds:
        why)`` or ``acted in 1 of 3 seeds (not in 2: why)``, the unknown ones counted."""
        if self.none_acted:
            return f"{DID_NOT_ACT} ({self.n} of {self.n} seeds: {self.reasons()})"
        if self.acted == self.n:
            return f"yes ({self.n} of {self.n} seeds)"
        unknown = self.n - self.acted - self.did_not
        notes = [f"not in {self.did_not}: {self.reasons()}"] if self.did_not else []
        notes += [f"{unknown} unknown"] if unknown else []
        text = f"acted in {self.acted} of {self.n} seeds"
        return text + (f" ({'; '.join(notes)})" if notes else "")


def engagement_columns(remedy: str) -> list[str] | None:
    """The engagement columns of an arm's remedies (``a+b``; ``bc(alpha=1)`` is ``bc``),
    or None when one of them has none (then engagement alone cannot say it never acted)."""
    cols = [ENGAGED_BY.get(part.split("(")[0].split("=")[0]) for part in remedy.split("+")]
    return None if any(c is None for c in cols) else list(dict.fromkeys(cols))


def mean_engagement(eps: pd.DataFrame, remedy: str) -> float:
    """The run's mean engagement over its recorded episodes (several remedies: the mean
    of theirs); NaN when none is recorded or the remedy has no engagement column."""
    cols = [c for c in engagement_columns(remedy) or [] if c in eps]
    means = [float(eps[c].mean()) for c in cols if eps[c].notna().any()]
    return float(np.mean(means)) if means else math.nan


def max_return_gap(frame: pd.DataFrame, base: pd.DataFrame) -> float:
    """max |return − the baseline's return| over the rows (episodes or evaluations) of
    two runs; inf when they do not have the same ones; 0 when both have none."""
    a = frame.set_index("episode")["return"].astype(float)
    b = base.set_index("episode")["return"].astype(float)
    if len(a) != len(b) or not a.index.equals(b.index):
        return math.inf
    gap = (a - b).abs()
    return 0.0 if gap.empty else math.inf if gap.isna().any() else float(gap.max())


Curves = tuple[pd.DataFrame, pd.DataFrame]  # a run's episodes and evaluations


def run_acted(run: Curves, remedy: str, base: Curves | None) -> RunActed:
    """Whether one run of arm ``remedy`` acted (the module's rule); ``run`` and ``base``:
    the episodes and evaluations of the run and of the no-remedy run of its algorithm,
    reward and seed (None: there is none)."""
    eps = run[0]
    cols = engagement_columns(remedy)
    recorded = [eps[c].dropna() for c in cols or [] if c in eps and eps[c].notna().any()]
    if cols and len(recorded) == len(cols) and all((v == 0).all() for v in recorded):
        return RunActed(False, NEVER_ENGAGED)
    gap = math.inf if base is None else max(max_return_gap(run[0], base[0]),
                                            max_return_gap(run[1], base[1]))
    if gap <= SAME_RETURNS:
        return RunActed(False, SAME_CURVE, gap)
    if any((v > 0).any() for v in recorded) or base is not None:
        return RunActed(True)
    return RunActed(None)


def baseline_ids(frame: pd.DataFrame, keys: list[str]) -> dict[tuple, str]:
    """(key values..., seed) → the run id of the no-remedy run (``frame``: guided runs with
    a ``remedy`` column; ``keys``: the arm's keys, e.g. algo and reward)."""
    cols = [*keys, "seed"]
    none = frame[frame["remedy"] == NONE]
    return {tuple(row[c] for c in cols): row["run_id"] for _, row in none.iterrows()}


def arm_acted(data: GridData, grp: pd.DataFrame, remedy: str, keys: list[str],
              bases: dict[tuple, str]) -> ArmActed | None:
    """The runs of one arm (``grp``, its keys ``keys``) judged by :func:`run_acted`; None
    for the no-remedy arm itself."""
    if remedy == NONE:
        return None
    def curves(rid: str) -> Curves:
        return data.episodes[rid], data.evals[rid]

    found = []
    for _, row in grp.iterrows():
        base_id = bases.get(tuple(row[c] for c in [*keys, "seed"]))
        found.append(run_acted(curves(row["run_id"]), remedy,
                               None if base_id is None else curves(base_id)))
    return ArmActed(tuple(found))
