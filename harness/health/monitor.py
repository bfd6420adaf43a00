"""The health monitor: applies :data:`harness.health.rules.RULES` to a run's episodes.

A :class:`HealthMonitor` reads one ``episodes.parquet`` row per episode and reports each
rule once, at the first episode that breaks it (a :class:`Violation`); it gives the run's
MLflow tags, the ``health.md`` artifact and, for a rule whose action is ``stop``, the
reason to stop. The one place that decides health: the training loop uses it live and
the report recomputes with it the verdict of runs recorded before the health tags
existed (:func:`scan`). Rules, thresholds and why: ``docs/health.md``.
"""

from __future__ import annotations

import math
from collections.abc import Collection, Iterable, Mapping
from dataclasses import dataclass

from harness.config import DEFAULT_ENV, RunConfig
from harness.contract import HEALTHY, TAG_HEALTH, TAG_HEALTH_RULES, UNHEALTHY
from harness.health.rules import (
    DIAGNOSTICS,
    EXPECTED_WITH,
    RETURN_CAP,
    RULES,
    Rule,
    check_rules,
    q_bounds,
    step_reward_floor,
)

__all__ = ["DIAGNOSTICS", "EXPECTED_WITH", "RETURN_CAP", "RULES", "SHOWN", "HealthMonitor",
           "Rule", "Violation", "check_rules", "q_bounds", "scan", "step_reward_floor",
           "worst_return"]

#: The columns shown in ``health.md`` at a rule's first episode.
SHOWN: tuple[str, ...] = ("return", "explore", "rate", *DIAGNOSTICS)


@dataclass(frozen=True)
class Violation:
    """A rule broken at ``episode`` (its first), with the value and the threshold."""

    rule: str
    episode: int
    value: float
    threshold: float
    message: str


def _num(row: Mapping[str, float], key: str) -> float:
    """``row[key]`` as a float; NaN when absent or not a number."""
    v = row.get(key)
    if v.__class__ is float:
        return v  # type: ignore[return-value]
    try:
        return float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        return math.nan


def _fmt(x: float) -> str:
    return "n/a" if math.isnan(x) else f"{x:.4g}"


def worst_return(config: RunConfig) -> float:
    """The size of the most negative return an episode can have: ``max_steps`` × the
    most negative per-step reward of its subset (0 for another env than the UR5 one)."""
    if config.env != DEFAULT_ENV:
        return 0.0
    return config.max_steps * abs(step_reward_floor(config.reward))


def _not_improving(rule: Rule, window: list[tuple[int, float]]) -> bool:
    """The window's last value is no better than its first (lower for ``below``)."""
    first, last = window[0][1], window[-1][1]
    return last <= first if rule.check == "below" else last >= first


class HealthMonitor:
    """Applies :data:`RULES` (those of the run's algorithm family,
    :attr:`~harness.config.RunConfig.family`) episode by episode."""

    def __init__(self, config: RunConfig, unrecorded: Collection[str] = ()) -> None:
        """``unrecorded``: the diagnostics the run's learner never gives
        (``Learner.unrecorded``), which ``non_finite`` does not read."""
        self._config = config
        self._rules = tuple(r for r in RULES if config.family in r.algos)
        low, high = q_bounds(config)
        self._base = {"const": 1.0, "alpha_init": config.alpha_init, "return_cap": high,
                      "q_floor": low}
        self._worst = worst_return(config)  # the most negative return an episode can have
        self._window: dict[str, list[tuple[int, float]]] = {}  # rule → (episode, value)
        self._first: dict[str, float] = {}
        self._streak: dict[str, tuple[int, int]] = {}  # rule → (length, first episode)
        self._broken: list[Violation] = []
        self._values: dict[str, dict[str, float]] = {}
        self._stop: str | None = None
        self._episodes = 0
        self._done: set[str] = set()
        self._static = {r.name: self._threshold(r) for r in self._rules
                        if r.bound not in ("first", "rest_return")}
        self._first_columns = tuple({c for r in self._rules if r.bound == "first"
                                     for c in r.columns})
        # (column, the loss column that says whether it must be finite); entropy: SAC only
        self._nf_columns = tuple((c, EXPECTED_WITH.get(c)) for r in self._rules
                                 if r.check == "non_finite" for c in r.columns
                                 if (c != "entropy" or config.family == "sac")
                                 and c not in unrecorded)

    def _threshold(self, rule: Rule, row: Mapping[str, float] | None = None) -> float:
        if rule.bound == "first":
            base = self._first.get(rule.columns[0], math.nan)
            return rule.factor * base if base > 0 else math.nan
        if rule.bound == "rest_return":  # the evaluation row's own baseline, less margin
            rest = _num(row or {}, "rest_return")
            return rest - max(rule.factor * abs(rest), rule.worst_fraction * self._worst)
        return rule.factor * self._base[rule.bound]

    def _non_finite(self, row: Mapping[str, float]) -> tuple[float, str] | None:
        """(value, column) of the first non-finite value that should be finite, or None.

        A column the row lacks is not checked (not recorded); NaN counts only where the
        column's :data:`EXPECTED_WITH` loss is finite (its group stepped) or always."""
        for col, guard in self._nf_columns:
            if col not in row:
                continue
            v = _num(row, col)
            if v - v == 0.0:  # finite (inf - inf and NaN - NaN are NaN)
                continue
            if math.isinf(v) or guard is None or (
                    guard != col and math.isfinite(_num(row, guard))):
                return v, col
        return None

    def _test(self, rule: Rule, row: Mapping[str, float]) -> tuple[bool, float, str] | None:
        """(breaks, value, column) at this row, or None when the row has no value."""
        if rule.check == "non_finite":
            hit = self._non_finite(row)
            return (True, *hit) if hit else (False, 0.0, "")
        best, col = math.nan, ""
        low = rule.check == "below"
        for c in rule.columns:
            v = row.get(c)
            if v is None or (v := float(v)) - v != 0.0:  # absent, NaN or inf
                continue
            if not col or (v < best if low else v > best):
                best, col = v, c
        if not col:
            return None
        t = self._static.get(rule.name)
        if t is None:
            t = self._threshold(rule, row)
        if math.isnan(t) and rule.bound == "rest_return":  # no baseline recorded
            return None
        breaks = best < t if low else best >= t if rule.check == "at_least" else best > t
        return breaks, best, col

    def observe(self, row: dict[str, float]) -> list[Violation]:
        """Check one episode's row; return the rules broken for the first time here."""
        self._episodes += 1
        ep = _num(row, "episode")
        episode = int(ep) if math.isfinite(ep) else self._episodes
        for col in self._first_columns:
            if col not in self._first and math.isfinite(v := _num(row, col)):
                self._first[col] = v
        return self._apply("episode", row, episode)

    def observe_eval(self, row: dict[str, float]) -> list[Violation]:
        """Check one greedy evaluation's row (``episode``: the training episode it
        followed; ``return``, ``rest_return``, …); the rules broken for the first time."""
        ep = _num(row, "episode")
        return self._apply("eval", row, int(ep) if math.isfinite(ep) else self._episodes)

    def _apply(self, source: str, row: dict[str, float], episode: int) -> list[Violation]:
        new: list[Violation] = []
        for rule in self._rules:
            if rule.source != source:
                continue
            if rule.name in self._done or (got := self._test(rule, row)) is None:
                continue
            breaks, value, col = got
            n, since = self._streak.get(rule.name, (0, episode))
            n, since = (n + 1, since if n else episode) if breaks else (0, episode)
            self._streak[rule.name] = (n, since)
            window = self._window.setdefault(rule.name, [])  # the streak's last rows
            window[:] = [*window, (episode, value)][-rule.episodes:] if breaks else []
            if n >= rule.episodes and (not rule.falling or _not_improving(rule, window)):
                since = window[0][0]
                new.append(self._violation(rule, row, episode, value, col, since))
                self._done.add(rule.name)
        self._broken += new
        return new

    def _violation(self, rule: Rule, row: Mapping[str, float], episode: int, value: float,
                   col: str, since: int) -> Violation:
        t = self._threshold(rule, row)
        op = {"above": ">", "at_least": ">=", "below": "<"}.get(rule.check, "")
        if rule.check == "non_finite":
            t = math.nan
            msg = f"{col} = {value} at episode {episode}"
        else:
            msg = f"{col} = {_fmt(value)} {op} {_fmt(t)}"
            if rule.bound == "first":
                msg += f" ({rule.factor:g} x the first {col}, {_fmt(self._first[col])})"
            if rule.bound == "rest_return":
                msg = f"greedy {msg} (the return at rest)"
            unit = "evaluations after episodes" if rule.source == "eval" else "episodes"
            if rule.episodes > 1:
                msg += f" in each of the {rule.episodes} {unit} {since}-{episode}"
            if rule.falling:
                msg += ", not improving"
        shown = ("return", "rest_return", "reached_rate") if rule.source == "eval" else SHOWN
        self._values[rule.name] = {c: _num(row, c) for c in shown if c in row}
        if rule.action == "stop" and self._stop is None:
            self._stop = f"health rule {rule.name}: {msg}"
        return Violation(rule.name, episode, value, t, msg)

    @property
    def stop_reason(self) -> str | None:
        """Why the run should stop (a rule whose action is ``stop`` broke), else None."""
        return self._stop

    def tags(self) -> dict[str, str]:
        """MLflow tags: ``health`` (healthy | unhealthy) and ``health_rules`` (broken
        rules in the order they broke, comma-separated; only when unhealthy)."""
        if not self._broken:
            return {TAG_HEALTH: HEALTHY}
        return {TAG_HEALTH: UNHEALTHY,
                TAG_HEALTH_RULES: ",".join(v.rule for v in self._broken)}

    def report_md(self) -> str:
        """Markdown for ``health.md``: the verdict, each broken rule (first episode, value,
        threshold, the diagnostics at that episode, what it means), the rules checked."""
        c = self._config
        verdict = UNHEALTHY if self._broken else HEALTHY
        lines = [f"# Health of {c.run_name}: {verdict}", "",
                 f"{self._episodes} episodes checked against {len(self._rules)} rules "
                 "(docs/health.md).", ""]
        by_name = {r.name: r for r in self._rules}
        for v in self._broken:
            rule = by_name[v.rule]
            lines += [f"## {v.rule} (episode {v.episode}, action: {rule.action})", "",
                      f"- {v.message}", f"- value {_fmt(v.value)}, threshold "
                      f"{_fmt(v.threshold)}", f"- what it means: {rule.meaning}", "",
                      "| column | value at that episode |", "|---|---|"]
            lines += [f"| {k} | {_fmt(x)} |" for k, x in self._values[v.rule].items()]
            lines.append("")
        lines += ["## Rules checked", "", "| rule | columns | check | threshold | "
                  "episodes | action |", "|---|---|---|---|---|---|"]
        for r in self._rules:
            t = ("inf, or NaN where computed" if r.check == "non_finite" else
                 f"{r.factor:g} x first value" if r.bound == "first" else
                 f"return at rest - max({r.factor:g} x its size, {r.worst_fraction:g} x "
                 f"{_fmt(self._worst)}), not improving" if r.bound == "rest_return" else
                 _fmt(self._threshold(r)))
            lines.append(f"| {r.name} | {', '.join(r.columns)} | {r.check} | {t} | "
                         f"{r.episodes} | {r.action} |")
        return "\n".join(lines) + "\n"


def scan(config: RunConfig, rows: Iterable[Mapping[str, float]],
         evals: Iterable[Mapping[str, float]] = ()
         ) -> tuple[HealthMonitor, list[Violation]]:
    """Run a :class:`HealthMonitor` over a run's episode rows and its evaluation rows,
    in training order (an evaluation after the episode it followed); the monitor and
    every violation."""
    monitor = HealthMonitor(config)
    found: list[Violation] = []
    pending = sorted((dict(e) for e in evals), key=lambda e: _num(e, "episode"))
    for row in rows:
        found += monitor.observe(dict(row))
        ep = _num(row, "episode")
        while pending and _num(pending[0], "episode") <= ep:
            found += monitor.observe_eval(pending.pop(0))
    for e in pending:
        found += monitor.observe_eval(e)
    return monitor, found
