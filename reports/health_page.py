"""The report's health page: each run's verdict, the health table, leaving unhealthy runs
out, and how many runs each claim rests on.

A run's verdict is its ``health`` tag when it has one (decided while it trained); a run
recorded before the tags existed is judged here by :func:`harness.health.monitor.scan` over its
``episodes.parquet`` rows, the same rules. Either way the first episode and the values of
each broken rule come from that scan (``docs/health.md``, ``docs/report.md``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
import yaml
from pydantic import ValidationError

from harness.config import ENV_PREFIX, RunConfig
from harness.contract import HEALTHY, UNHEALTHY
from harness.health.monitor import RULES, SHOWN, Violation, scan
from reports.fetch import CONFIG_KEYS, GridData
from reports.figures import SeedSeries
from reports.paper_claims import claim_configs
from reports.tables import ALGOS, LABELS, REWARDS, STRATEGIES, Table, fmt

ACTIONS = {r.name: r.action for r in RULES}


@dataclass
class RunHealth:
    """One run's verdict (``healthy``/``unhealthy``), its broken rules in the order they
    broke, where the verdict comes from (``tag`` or ``recomputed``) and the scan's
    violations (first episode, value, threshold of each rule it found)."""

    verdict: str
    rules: tuple[str, ...]
    source: str
    violations: dict[str, Violation] = field(default_factory=dict)


def _scalar(text: str) -> object:
    if text == "None":  # how MLflow params hold an unset optional field (alpha_max)
        return None
    try:
        return yaml.safe_load(text)
    except yaml.YAMLError:
        return text


def run_config(params: dict[str, str], run: pd.Series) -> RunConfig:
    """The run's config from its MLflow params (``RunConfig.flat_params``); fields that
    are missing (an older run, a synthetic one) or do not parse keep their defaults, with
    ``algo`` and ``reward`` from the run's tags."""
    fields = {k: _scalar(v) for k, v in params.items() if k in RunConfig.model_fields
              and k != "env_options"}
    env = {k[len(ENV_PREFIX):]: _scalar(v) for k, v in params.items()
           if k.startswith(ENV_PREFIX)}
    fields |= {"algo": run["algo"], "reward": run["reward"]}
    try:
        return RunConfig(**fields, env_options=env)
    except (ValidationError, ValueError):
        keep = {k: fields[k] for k in ("gamma", "alpha_init", "r_time_far", "sac_alpha",
                                       "alpha_max") if k in fields}
        try:
            return RunConfig(algo=run["algo"], reward=run["reward"], **keep)
        except (ValidationError, ValueError):
            return RunConfig(algo=run["algo"], reward=run["reward"])


#: the columns the monitor reads (rule columns, the values shown in its messages)
READ = tuple(dict.fromkeys(("episode", "rest_return", *SHOWN,
                            *(c for r in RULES for c in r.columns))))


def _rows(episodes: pd.DataFrame) -> list[dict[str, float]]:
    """The episodes as monitor rows; a column with no value at all was not recorded (an
    older run, the metric-history fallback) and is left out rather than read as NaN."""
    cols = [c for c in READ if c in episodes.columns]
    return episodes[cols].dropna(axis=1, how="all").to_dict("records")


def grid_health(data: GridData) -> dict[str, RunHealth]:
    """Run id → :class:`RunHealth` for every run aggregated (a run tagged healthy is not
    scanned again; the others are, for the first episode and value of each rule)."""
    out: dict[str, RunHealth] = {}
    for _, run in data.used.iterrows():
        rid = run["run_id"]
        if run["health"] == HEALTHY:  # decided while it trained: nothing to look up
            out[rid] = RunHealth(HEALTHY, (), "tag")
            continue
        config = run_config(data.params.get(rid, {}), run)
        evals = data.evals.get(rid)
        _, found = scan(config, _rows(data.episodes[rid]),
                        [] if evals is None else _rows(evals))
        first = {v.rule: v for v in found}
        if run["health"] == UNHEALTHY:
            rules = tuple(r for r in str(run["health_rules"]).split(",") if r)
            out[rid] = RunHealth(run["health"], rules, "tag", first)
        else:
            out[rid] = RunHealth(UNHEALTHY if found else HEALTHY, tuple(first),
                                 "recomputed", first)
    return out


def unhealthy_ids(health: dict[str, RunHealth]) -> set[str]:
    """The run ids judged unhealthy."""
    return {rid for rid, h in health.items() if h.verdict == UNHEALTHY}


def leave_out_unhealthy(data: GridData, health: dict[str, RunHealth]) -> int:
    """Leave the unhealthy runs out of ``data.used`` (they join ``data.excluded`` with a
    note naming their rules); returns how many were left out."""
    bad = unhealthy_ids(health)
    for rid in bad:
        rules = ", ".join(health[rid].rules) or "health tag"
        data.runs.loc[data.runs["run_id"] == rid, "note"] = (
            f"unhealthy ({rules}): left out by --exclude-unhealthy")
    return len(bad)


def health_table(data: GridData, health: dict[str, RunHealth]) -> Table:
    """One row per broken rule of each run (first episode, value, threshold), and one
    row per healthy run; ``Source`` says whether the verdict is the run's tag or was
    recomputed from its episodes."""
    rows, disp = [], []
    runs = data.runs.set_index("run_id")
    for rid, h in health.items():
        run = runs.loc[rid]
        base = {"run_name": run["run_name"], "run_id": rid,
                **{k: run[k] for k in CONFIG_KEYS}, "seed": int(run["seed"]),
                "health": h.verdict, "source": h.source}
        for rule in h.rules or ("",):
            v = h.violations.get(rule)
            rows.append({**base, "rule": rule, "action": ACTIONS.get(rule, ""),
                         "episode": v.episode if v else math.nan,
                         "value": v.value if v else math.nan,
                         "threshold": v.threshold if v else math.nan,
                         "message": v.message if v else ""})
            disp.append({"Run": run["run_name"], "Run id": rid[:8], "Health": h.verdict,
                         "Source": h.source, "Rule broken": rule or "-",
                         "First episode": fmt(rows[-1]["episode"], 0) if rule else "-",
                         "Value": _g(rows[-1]["value"]) if rule else "-",
                         "Threshold": _g(rows[-1]["threshold"]) if rule else "-"})
    cols = ["Run", "Run id", "Health", "Source", "Rule broken", "First episode", "Value",
            "Threshold"]
    n_bad = len(unhealthy_ids(health))
    caption = (f"Learner health: {n_bad} of {len(health)} runs unhealthy "
               "(rules and thresholds: docs/health.md)")
    return Table("health_runs", caption, pd.DataFrame(rows), pd.DataFrame(disp, columns=cols))


def _g(x: float) -> str:
    return "n/a" if x is None or math.isnan(x) else f"{x:.4g}"


def add_run_counts(claims: Table, per_run: pd.DataFrame, data: GridData,
                   health: dict[str, RunHealth], excluded: bool,
                   among: set[str] | None = None) -> None:
    """Add to each claim row how many runs it rests on (``n_runs``: the runs of the
    configurations it compares that were aggregated) and how many were unhealthy
    (``n_unhealthy``: among them, or, with ``excluded``, left out for it). ``among``
    limits the runs counted to those ids (the runs of the studies the claims read)."""
    bad = unhealthy_ids(health)
    runs = data.runs[data.runs["run_id"].isin(health)]
    if among is not None:
        runs = runs[runs["run_id"].isin(among)]
    used = set(per_run["run_id"])
    n_runs, n_bad, text = [], [], []
    for claim, scope in zip(claims.data["claim"], claims.data["scope"], strict=True):
        keys = set(claim_configs(claim, scope))
        mine = {r.run_id for r in runs.itertuples()
                if (r.algo, r.strategy, r.reward) in keys}
        n, b = len(mine & used), len(mine & bad)
        n_runs.append(n)
        n_bad.append(b)
        text.append(f"{n} ({b} unhealthy left out)" if excluded else
                    f"{n} ({b} unhealthy)")
    claims.data["n_runs"], claims.data["n_unhealthy"] = n_runs, n_bad
    claims.display.insert(claims.display.columns.get_loc("Verdict"), "Runs (unhealthy)",
                          text)


def _rank(key: tuple[str, str, str]) -> tuple[int, ...]:
    known = (ALGOS, STRATEGIES, REWARDS)
    return tuple(k.index(v) if v in k else len(k) for k, v in zip(known, key, strict=True))


def health_series(data: GridData, health: dict[str, RunHealth]
                  ) -> list[tuple[str, list[SeedSeries]]]:
    """Per configuration (in the tables' order), each judged run's curves for
    :func:`reports.figures.health_figure`: return, α/σ, saturation and |q_policy|."""
    runs = data.runs[data.runs["run_id"].isin(health)].sort_values("seed", kind="mergesort")
    groups: dict[tuple[str, str, str], list[SeedSeries]] = {}
    for run in runs.itertuples():
        eps, h = data.episodes[run.run_id], health[run.run_id]
        bad = h.verdict == UNHEALTHY
        found = [h.violations[r].episode for r in h.rules if r in h.violations]
        flagged = float(min(found)) if bad and found else math.nan
        prefix = f"{run.algo}-{run.strategy}-{run.reward}-"  # the rest: seed, extra axes
        name = run.run_name[len(prefix):] if run.run_name.startswith(prefix) else run.run_name
        label = name + (f" unhealthy: {', '.join(h.rules)}" if bad else "")
        cols = {c: eps[c].to_numpy(dtype=float) for c in ("return", "explore", "saturation")}
        cols["q_abs"] = np.abs(eps["q_policy"].to_numpy(dtype=float))
        groups.setdefault((run.algo, run.strategy, run.reward), []).append(
            SeedSeries(label, eps["episode"].to_numpy(dtype=float), cols, bad, flagged))
    return [(" ".join(LABELS.get(k, k) for k in key), groups[key])
            for key in sorted(groups, key=_rank)]
