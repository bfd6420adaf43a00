"""What a table or figure rests on: its horizon (episodes × steps a run, beside the
paper's 5000 × 300) and its evidence (runs a configuration, greedy evaluation episodes),
read from the runs' MLflow params; every caption of the report says it
(:meth:`Horizon.caption`), and the first page's budget paragraph (:mod:`reports.story`)."""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import pandas as pd

from reports.tables import load_paper

#: the paper's schedule (§5.1: "5000 episodes, with each episode having 300 steps")
PAPER_EPISODES = int(load_paper()["episodes"])
PAPER_STEPS = int(load_paper()["max_steps"])
DASH = "\u2013"  # an en dash between the two ends of a range


def _ints(values: Iterable[object]) -> tuple[int, ...]:
    """The distinct positive integers among ``values`` (text or numbers), sorted."""
    out = set()
    for v in values:
        try:
            f = float(v)  # type: ignore[arg-type]
        except (TypeError, ValueError):
            continue
        if math.isfinite(f) and f > 0:
            out.add(int(round(f)))
    return tuple(sorted(out))


def span(values: Sequence[float], digits: int = 0, unit: str = "") -> str:
    """``a`` or ``a–b`` (min and max of the finite ``values``), ``n/a`` for none."""
    v = [float(x) for x in values if x is not None and math.isfinite(float(x))]
    if not v:
        return "n/a"
    lo, hi = f"{min(v):.{digits}f}", f"{max(v):.{digits}f}"
    joint = " to " if min(v) < 0 else DASH  # "-565 to -175", not "-565–-175"
    return (lo if lo == hi else f"{lo}{joint}{hi}") + unit


def signed_pct(x: float, digits: int = 0) -> str:
    """A gain ratio as a signed percentage: 0.07 → ``+7 %``, -0.5 → ``-50 %``."""
    if x is None or not math.isfinite(x):
        return "n/a"
    return f"{100 * x:+.{digits}f} %"


@dataclass(frozen=True)
class Horizon:
    """How long the runs of a table trained and on how much evidence it rests: episodes
    a run, steps an episode (the ``max_steps`` param), the paper-schedule length where a
    run is a prefix of a longer schedule, runs a configuration, the greedy evaluation's
    episodes and period, and the final evaluation's scenarios a run (0: none)."""

    episodes: tuple[int, ...]
    steps: tuple[int, ...]
    schedule: tuple[int, ...]
    seeds: tuple[int, ...]
    eval_episodes: tuple[int, ...]
    eval_every: tuple[int, ...]
    final_episodes: tuple[int, ...]

    @staticmethod
    def _range(values: tuple[int, ...]) -> str:
        return span(values) if values else "n/a"

    def budget(self) -> str:
        """``500 episodes × 300 steps`` (``of a 5000-episode schedule`` for a prefix)."""
        eps = f"{self._range(self.episodes)} episodes"
        if self.schedule:
            eps += f" (of a {self._range(self.schedule)}-episode schedule)"
        return f"{eps} \u00d7 {self._range(self.steps)} steps" if self.steps else \
            f"{eps} (steps per episode not recorded)"

    def seeds_text(self) -> str:
        """``5 seeds a configuration`` (or ``3–5``)."""
        n = self._range(self.seeds)
        return f"{n} seed{'s' * (n != '1')} a configuration"

    def greedy(self) -> str:
        """The greedy evaluation's evidence: episodes a seed, how often; a percentage of
        ``k`` episodes moves in steps of 100/k."""
        if not self.eval_episodes:
            return "greedy evaluation: episodes not recorded"
        k = self._range(self.eval_episodes)
        text = f"a greedy evaluation: {k} episode{'s' * (k != '1')} a seed"
        if self.eval_every:
            text += f" every {self._range(self.eval_every)} training episodes"
        if len(self.eval_episodes) == 1 and self.eval_episodes[0] < 20:
            text += f" (a seed's % moves in steps of {100 / self.eval_episodes[0]:.1f})"
        return text

    def final(self) -> str:
        """The final evaluation's scenarios a run, or empty when no run has one."""
        n = [x for x in self.final_episodes if x > 0]
        return f"the final evaluation: {span(n)} scenarios a run" if n else ""

    def caption(self, greedy: bool = False) -> str:
        """What a caption says of its table or figure: the horizon beside the paper's,
        the seeds, and (``greedy``) the evaluation episodes behind its greedy numbers."""
        parts = [f"{self.budget()} a run (the paper: {PAPER_EPISODES} \u00d7 {PAPER_STEPS})",
                 self.seeds_text()]
        if greedy:
            parts += [x for x in (self.greedy(), self.final()) if x]
        return "; ".join(parts)

    @property
    def env_steps(self) -> float:
        """Env steps a run (the largest episodes × steps), NaN when steps are unknown."""
        if not self.episodes or not self.steps:
            return math.nan
        return float(max(self.episodes) * max(self.steps))


def _param(params: dict[str, str], key: str) -> str:
    v = params.get(key, "")
    return "" if v in ("", "None") else v


def horizon(frame: pd.DataFrame, params: dict[str, dict[str, str]],
            keys: Sequence[str] = ("algo", "strategy", "reward")) -> Horizon:
    """The :class:`Horizon` of the runs of ``frame`` (one row a run: ``run_id``,
    ``episodes``, the configuration ``keys``, optionally ``final_episodes``), their
    schedule read from their MLflow ``params``."""
    ps = [params.get(r, {}) for r in frame["run_id"]]
    episodes = _ints(frame["episodes"]) if "episodes" in frame else _ints(
        _param(p, "episodes") for p in ps)
    schedule = tuple(s for s in _ints(_param(p, "schedule_episodes") for p in ps)
                     if s not in episodes)
    keys = [k for k in keys if k in frame.columns]
    seeds = _ints(frame.groupby(keys, sort=False).size()) if keys and len(frame) else ()
    finals = tuple(sorted({int(v) if math.isfinite(v) else 0 for v in
                           frame.get("final_episodes", pd.Series(dtype=float))}))
    return Horizon(episodes, _ints(_param(p, "max_steps") for p in ps), schedule, seeds,
                   _ints(_param(p, "eval_episodes") for p in ps),
                   _ints(_param(p, "eval_every") for p in ps), finals)
