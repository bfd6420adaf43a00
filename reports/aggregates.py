"""Aggregates for few seeds, and the effect of a grid's extra axes (``docs/report.md``).

- :func:`iqm` and :func:`prob_improvement`: the interquartile mean of per-run values and
  P(X > Y) over the pairs of runs (ties count 1/2), after Agarwal et al. (2021, "Deep RL
  at the edge of the statistical precipice"), in scipy/numpy (``rliable`` does not
  import with pandas 3); the IQM is :func:`reports.metrics.iqm_stat`, checked against
  rliable's numbers in ``tests/test_report_iqm.py``.
- Intervals: :func:`reports.metrics.bootstrap_ci`, a stratified percentile bootstrap
  (runs resampled within each configuration, each configuration on its own; 2000
  resamples, a fresh seeded generator per call), so a regenerated table is identical
  byte for byte.
- :func:`few_seeds_table` / :func:`improvement_table`: IQM beside the mean per
  configuration of Tables 4 and 5; P(dynamic > random) per algorithm (Table 4).
- :func:`axis_tables`: for every study whose runs differ on an extra axis (the tags
  ``axis.<name>``, see :func:`reports.fetch.tag_columns`), the effect of that axis.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np
import pandas as pd
from numpy.typing import ArrayLike

from harness.contract import AXIS_TAG_PREFIX
from reports import metrics
from reports.fetch import GridData
from reports.tables import ALGOS, LABELS, REWARDS, STRATEGIES, Table, fmt_ci

#: (per-run metric, label, digits) of the IQM table; the first three also get P(dyn > rnd)
IQM_METRICS: tuple[tuple[str, str, int], ...] = (
    ("success_pct", "Success %", 1), ("reached_pct", "Reached %", 1),
    ("mean_return", "Avg reward", 1), ("conv_episode", "Conv. episode", 0))
POI_METRICS = IQM_METRICS[:3]
#: (per-run metric, label, digits) of an axis table
AXIS_METRICS: tuple[tuple[str, str, int], ...] = (
    *IQM_METRICS[:3], ("std_after", "Std after conv.", 1), ("std_all", "Std whole run", 1),
    ("conv_episode", "Conv. episode", 0),
    # what the policy does without the guide or the noise (the last greedy evaluation)
    ("eval_reached_last_pct", "Greedy reached %", 1), ("eval_return_last", "Greedy return", 1))
FEW_SEEDS_TITLE = "Aggregates for few seeds"
_KNOWN = {"algo": ALGOS, "strategy": STRATEGIES, "reward": REWARDS}
NAN = math.nan


def _clean(values: ArrayLike) -> np.ndarray:
    """The values as a flat float array, NaN left out."""
    v = np.asarray(values, dtype=float).ravel()
    return v[~np.isnan(v)]


#: the interquartile mean over axis 1 (one implementation: :mod:`reports.metrics`)
iqm_stat = metrics.iqm_stat


def iqm(values: ArrayLike) -> float:
    """Interquartile mean of the non-NaN values (:func:`iqm_stat`); NaN when none."""
    v = _clean(values)
    return float(iqm_stat(v[None])[0]) if v.size else NAN


def iqm_ci(values: ArrayLike) -> tuple[float, float, float]:
    """IQM of the non-NaN values and its 95 % bootstrap interval (runs resampled)."""
    est, low, high = metrics.bootstrap_ci([_clean(values)], iqm_stat)
    return float(est), float(low), float(high)


def poi_stat(*batches: np.ndarray) -> np.ndarray:
    """P(X > Y) per resample, averaged over pairs: ``batches`` are ``x1, y1, x2, y2, ...``
    each of shape ``(B, n_i)``; for each pair it is the share of the ``n_x · n_y`` pairs
    of runs with x > y, a tie counting 1/2. Returns shape ``(B,)``."""
    if not batches or len(batches) % 2:
        raise ValueError("poi_stat needs pairs of batches (x1, y1, x2, y2, ...)")
    probs = []
    for x, y in zip(batches[::2], batches[1::2], strict=True):
        diff = x[:, :, None] - y[:, None, :]
        probs.append(np.mean((diff > 0) + 0.5 * (diff == 0), axis=(1, 2)))
    return np.mean(probs, axis=0)


def prob_improvement(x: ArrayLike, y: ArrayLike) -> float:
    """P(X > Y) over every pair of a run of ``x`` and a run of ``y`` (ties 1/2, NaN left
    out); NaN when either side is empty."""
    a, b = _clean(x), _clean(y)
    return float(poi_stat(a[None], b[None])[0]) if a.size and b.size else NAN


def poi_ci(pairs: Sequence[tuple[ArrayLike, ArrayLike]]) -> tuple[float, float, float]:
    """P(X > Y) averaged over ``pairs`` (one per algorithm) and its 95 % stratified
    bootstrap interval: each side of each pair is resampled on its own. NaN when there
    is no pair or a side is empty."""
    samples = [_clean(s) for pair in pairs for s in pair]
    if not samples:
        return NAN, NAN, NAN
    est, low, high = metrics.bootstrap_ci(samples, poi_stat)
    return float(est), float(low), float(high)


def _select(per_run: pd.DataFrame, algo: str, strategy: str, reward: str) -> pd.DataFrame:
    return per_run[(per_run["algo"] == algo) & (per_run["strategy"] == strategy)
                   & (per_run["reward"] == reward)]


#: the fewest runs whose IQM is not their mean: scipy's trim_mean cuts int(n / 4) runs
#: off each end, none for n <= 3 (docs/report.md, *Aggregates for few seeds*)
IQM_FROM = 4
SAME_AS_MEAN = "= mean (n < 4)"


def _stats(runs: pd.DataFrame, specs: Sequence[tuple[str, str, int]], iqm_too: bool,
           show_iqm: bool = True) -> tuple[dict, dict]:
    """Numeric and display cells of one row: mean [CI] (and IQM [CI]) of each metric.
    ``show_iqm`` False: the IQM in the numbers only (no display column); a row of fewer
    than :data:`IQM_FROM` runs reads :data:`SAME_AS_MEAN` in its IQM cells."""
    n = len(runs)
    n_conv = int((runs["conv_status"] == "converged").sum())
    n_col = int((runs["conv_status"] == "collapsed").sum())
    data: dict = {"n_runs": n, "n_converged": n_conv, "n_collapsed": n_col}
    disp: dict = {"Runs": str(n)}
    for m, label, digits in specs:
        kinds = (("", "mean", metrics.mean_ci), ("_iqm", "IQM", iqm_ci))
        for suffix, name, fn in kinds if iqm_too else kinds[:1]:
            values = runs[m].to_numpy(dtype=float)
            vals = fn(values)
            data.update(dict(zip((f"{m}{suffix}", f"{m}{suffix}_lo", f"{m}{suffix}_hi"),
                                 vals, strict=True)))
            have = int(np.isfinite(values).sum())
            cell = fmt_ci(*vals, digits=digits, n=have)
            if m == "conv_episode" and n and not suffix:
                cell += f" ({n_conv}/{n})" + (f"; collapsed {n_col}/{n}" if n_col else "")
            if suffix and not show_iqm:
                continue
            if suffix and 0 < have < IQM_FROM and cell != "n/a":
                cell = SAME_AS_MEAN
            disp[f"{label} {name}" if iqm_too else label] = cell
    return data, disp


def _pooled(axes: Sequence[str]) -> str:
    """The caption suffix naming the extra axes a table pools over (empty for none)."""
    return f"; runs pooled over {', '.join(axes)}" if axes else ""


def few_seeds_table(per_run: pd.DataFrame, pooled: Sequence[str] = ()) -> Table:
    """Per configuration of Tables 4 and 5: mean [95 % CI] beside IQM [95 % CI] of the
    per-run success, reached rate, mean return and convergence episode (converged runs).
    ``pooled``: extra axes on which the runs differ (named in the caption)."""
    keys = [k for a in ALGOS for k in ((a, "random", "all"), (a, "dynamic", "all"),
                                       *((a, "dynamic", r) for r in REWARDS if r != "all"))]
    data_rows, disp_rows = [], []
    most = max((len(_select(per_run, *k)) for k in keys), default=0)
    show = most >= IQM_FROM  # else every IQM is the mean: no column for it
    for algo, strategy, reward in keys:
        data, disp = _stats(_select(per_run, algo, strategy, reward), IQM_METRICS, True,
                            show)
        data_rows.append({"algo": algo, "strategy": strategy, "reward": reward, **data})
        disp_rows.append({"Algorithm": LABELS[algo], "Strategy": strategy,
                          "Reward": LABELS[reward], **disp})
    what = ("mean and interquartile mean (IQM)" if show else
            f"mean (no IQM column: with at most {most} runs a configuration the IQM is the "
            "mean, as trimming a quarter off each end leaves every run)")
    return Table("aggregates", f"{FEW_SEEDS_TITLE}: {what}, 95 % bootstrap intervals over "
                 f"runs{_pooled(pooled)}", pd.DataFrame(data_rows), pd.DataFrame(disp_rows))


def improvement_table(per_run: pd.DataFrame, pooled: Sequence[str] = ()) -> Table:
    """Table 4's P(dynamic > random) per algorithm (reward ``all``) for success, reached
    and mean return, with stratified bootstrap intervals; ``overall`` averages it over
    the algorithms that have runs of both strategies. ``pooled`` as in
    :func:`few_seeds_table`."""
    pairs: dict[str, tuple[pd.DataFrame, pd.DataFrame]] = {
        a: (_select(per_run, a, "dynamic", "all"), _select(per_run, a, "random", "all"))
        for a in ALGOS}
    have = [a for a, (d, r) in pairs.items() if len(d) and len(r)]
    data_rows, disp_rows = [], []
    for scope in (*ALGOS, "overall"):
        algos = have if scope == "overall" else [scope] if scope in have else []
        data: dict = {"scope": scope,
                      "n_dynamic": sum(len(pairs[a][0]) for a in algos),
                      "n_random": sum(len(pairs[a][1]) for a in algos)}
        disp: dict = {"Algorithm": LABELS.get(scope, scope),
                      "Runs (dynamic/random)": f"{data['n_dynamic']}/{data['n_random']}"}
        for m, label, _ in POI_METRICS:
            vals = poi_ci([(pairs[a][0][m], pairs[a][1][m]) for a in algos])
            data.update(dict(zip((f"{m}_poi", f"{m}_poi_lo", f"{m}_poi_hi"), vals,
                                 strict=True)))
            disp[f"P({label} dyn > rnd)"] = fmt_ci(*vals, digits=2)
        data_rows.append(data)
        disp_rows.append(disp)
    return Table("improvement", f"{FEW_SEEDS_TITLE}: probability that dynamic beats "
                 f"random (reward all), 95 % stratified bootstrap intervals{_pooled(pooled)}",
                 pd.DataFrame(data_rows), pd.DataFrame(disp_rows))


def axis_columns(frame: pd.DataFrame) -> list[str]:
    """The frame's ``axis.<name>`` columns, sorted."""
    return sorted(c for c in frame.columns if str(c).startswith(AXIS_TAG_PREFIX))


def with_tags(per_run: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """``per_run`` with each run's ``studies`` and ``axis.<name>`` columns (``""`` when
    the run has no such tag)."""
    cols = [c for c in ("studies", *axis_columns(runs)) if c in runs.columns]
    out = per_run.merge(runs[["run_id", *cols]], on="run_id", how="left")
    out = out.fillna(dict.fromkeys(cols, ""))
    if "studies" not in out:
        out["studies"] = ""
    return out


def _studies(value: str) -> list[str]:
    """A run's studies (its ``studies`` tag split at commas); ``all`` when untagged."""
    return [s for s in str(value).split(",") if s] or ["all"]


def in_study(tagged: pd.DataFrame, study: str) -> pd.DataFrame:
    """The runs of ``tagged`` (see :func:`with_tags`) that belong to ``study``."""
    return tagged[[study in _studies(v) for v in tagged["studies"]]]


def _varies(runs: pd.DataFrame, col: str) -> bool:
    return runs[col][runs[col] != ""].nunique() > 1


def study_axes(tagged: pd.DataFrame) -> list[tuple[str, str]]:
    """``(study, axis column)`` for every study whose runs take more than one value of an
    extra axis, studies and axes sorted by name."""
    studies = sorted({s for v in tagged["studies"] for s in _studies(v)})
    return [(s, a) for s in studies for a in axis_columns(tagged) if _varies(in_study(
        tagged, s), a)]


def _rank(col: str, value: str) -> tuple[int, float, str]:
    """Sort key of a value: known names in the paper's order, then numbers, then text."""
    known = _KNOWN.get(col, ())
    if value in known:
        return 0, float(known.index(value)), ""
    try:
        return 1, float(value), ""
    except ValueError:
        return 2, 0.0, value


def axis_table(tagged: pd.DataFrame, study: str, axis: str) -> Table:
    """Effect of extra axis ``axis`` (a column ``axis.<name>``) in ``study``: one row per
    algorithm × any other key that varies in the study (strategy, reward, other extra
    axes) × value of the axis, with mean [95 % CI] over runs of success, reached, mean
    return, std (after convergence and whole run), convergence episode, and the last
    greedy evaluation's reached rate and return. A value
    ``-`` means the axis does not apply (no tag, e.g. ``sac_alpha`` for DDPG)."""
    runs = in_study(tagged, study)
    other = [c for c in ("strategy", "reward", *axis_columns(runs))
             if c != axis and _varies(runs, c)]
    keys = ["algo", *other, axis]
    groups = sorted(runs.groupby(keys, sort=False), key=lambda kv: [
        _rank(c, v) for c, v in zip(keys, kv[0], strict=True)])
    name = {c: c.removeprefix(AXIS_TAG_PREFIX) for c in keys}
    heads = {"algo": "Algorithm", "strategy": "Strategy", "reward": "Reward"}
    data_rows, disp_rows = [], []
    for values, grp in groups:
        data, disp = _stats(grp, AXIS_METRICS, False)
        data_rows.append({"study": study, **{name[c]: v for c, v in zip(keys, values,
                                                                          strict=True)}, **data})
        disp_rows.append({**{heads.get(c, name[c]): LABELS.get(v, v) or "-"
                             for c, v in zip(keys, values, strict=True)}, **disp})
    slug = re.sub(r"[^A-Za-z0-9_-]", "_", name[axis])
    caption = (f"Effect of {name[axis]} (study {study}): mean [95 % bootstrap CI] "
               "over runs")
    return Table(f"axis_{study}_{slug}", caption, pd.DataFrame(data_rows),
                 pd.DataFrame(disp_rows))


def axis_tables(data: GridData, per_run: pd.DataFrame) -> list[Table]:
    """One :func:`axis_table` per study and extra axis on which its runs differ."""
    tagged = with_tags(per_run, data.runs)
    return [axis_table(tagged, s, a) for s, a in study_axes(tagged)]


def report_tables(data: GridData, paper: pd.DataFrame, per_run: pd.DataFrame
                  ) -> list[Table]:
    """The tables this module adds to a report: IQM and P(dynamic > random) of the runs
    of Tables 4-5 (``paper``, the runs ``reports.arm_tables.paper_ids`` picks), and the axis tables
    of all the runs (``per_run``)."""
    tagged = with_tags(paper, data.runs)
    pooled = [a.removeprefix(AXIS_TAG_PREFIX) for a in axis_columns(tagged) if _varies(tagged, a)]
    return [few_seeds_table(paper, pooled), improvement_table(paper, pooled),
            *axis_tables(data, per_run)]
