"""The mechanism page: when each run's failure shows itself, and who reaches the target.

Two tables in every report (``docs/report.md``, *Mechanism*), one row per configuration
(algorithm × strategy × reward × the values of the extra axes the runs differ on):

- ``mechanism``: the four onsets of ``harness.training.onsets`` (first episode with the actor's
  saturation above 0.9, first with Q above the return cap, the last successful training
  episode and the blend rate in it, the first evaluation at which the greedy policy
  reached the target), computed here from each run's stored episodes and evaluations
  (so runs recorded before the ``onset/*`` metrics get them too): mean [95 % CI] over
  the runs where it happened, and in how many runs it did (``never (0/n)``; ``not
  recorded`` where the runs' learner logs nothing to see it by, e.g. TorchRL's saturation);
- ``attribution``: at the last evaluation, the greedy policy alone (reached %, return)
  beside the env's IK guide alone on the same scenarios and the arm at rest.

:func:`run_frame` is the per-run frame both tables (and :mod:`reports.remedies`) read.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
import pandas as pd

from harness.config import RunConfig
from harness.contract import AXIS_TAG_PREFIX
from harness.health.rules import q_bounds
from harness.training.onsets import ONSETS, onsets, recorded
from reports import metrics
from reports.aggregates import _rank, axis_columns, with_tags
from reports.fetch import CONFIG_KEYS, GridData
from reports.health_page import run_config
from reports.tables import LABELS, NA, Table, _last, fmt_ci

NO_GUIDE = "n/a (recorded before the baseline)"
NOT_RECORDED = "not recorded"  # an onset the runs' learner logs nothing to see by
RECORDED = "recorded_"  # prefix of run_frame's per-onset "the run records it" columns
#: (onset, column label, digits) of the mechanism table
ONSET_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("saturation", "Saturation > 0.9 (episode)", 0),
    ("q_over_cap", "Q > return cap (episode)", 0),
    ("last_success", "Last training success (episode)", 0),
    ("last_success_rate", "Rate at last success", 3),
    ("greedy_reached", "First greedy reach (eval episode)", 0))
#: (per-run column, label, digits) of the attribution table
SIDE_BY_SIDE: tuple[tuple[str, str, int], ...] = (
    ("eval_reached_last_pct", "Greedy reached %", 1),
    ("guide_reached_pct", "Guide alone reached %", 1),
    ("eval_return_last", "Greedy return", 1),
    ("guide_return", "Guide alone return", 1),
    ("rest_return", "Rest return", 1))
GUIDE_COLUMNS = ("guide_reached_pct", "guide_return", "guide_success_pct")


def q_cap(params: dict[str, str], run: pd.Series) -> float:
    """The upper bound of a sound Q for the run (``harness.health.rules.q_bounds``), its
    config rebuilt from its MLflow params (:func:`reports.health_page.run_config`)."""
    return q_bounds(run_config(params, run))[1]


def run_frame(data: GridData, per_run: pd.DataFrame) -> pd.DataFrame:
    """``per_run`` (:func:`reports.tables.run_metrics`) with its runs' ``studies`` and
    ``axis.<name>`` columns, the :data:`harness.training.onsets.ONSETS`, and the last
    evaluation's guide-alone and rest baselines (``guide_reached_pct``,
    ``guide_success_pct``, ``guide_return``, ``rest_return``; NaN for a run recorded
    before the guide baseline existed), and per onset ``recorded_<onset>``: whether the
    run logs what it is seen by (:func:`harness.training.onsets.recorded`)."""
    runs = data.runs.set_index("run_id")
    rows = []
    for rid in per_run["run_id"]:
        eps, ev = data.episodes[rid], data.evals[rid]
        found = onsets(eps, ev, q_cap(data.params.get(rid, {}), runs.loc[rid]))
        seen = {f"{RECORDED}{n}": v for n, v in recorded(eps, ev).items()}
        rows.append({"run_id": rid, **found, **seen,
                     "guide_reached_pct": 100 * _last(ev, "guide_reached_rate"),
                     "guide_success_pct": 100 * _last(ev, "guide_success_rate"),
                     "guide_return": _last(ev, "guide_return"),
                     "rest_return": _last(ev, "rest_return")})
    extra = pd.DataFrame(rows, columns=["run_id", *ONSETS, *(RECORDED + n for n in ONSETS),
                                        *GUIDE_COLUMNS, "rest_return"])
    return with_tags(per_run, data.runs).merge(extra, on="run_id", how="left")


def _default(axis: str) -> str | None:
    """The text an axis tag has at the RunConfig field's default (None: not a field)."""
    field = RunConfig.model_fields.get(axis.removeprefix(AXIS_TAG_PREFIX))
    return None if field is None else str(field.default)


def variant(values: Iterable[tuple[str, str]]) -> str:
    """``name=value`` for each (axis column, tag value) off the field's default (an env
    option is always named; an axis that does not apply, ``""``, never); ``-`` when none."""
    named = [f"{a.removeprefix(AXIS_TAG_PREFIX)}={v}" for a, v in values
             if v != "" and v != _default(a)]
    return ", ".join(named) or "-"


def config_keys(frame: pd.DataFrame) -> list[str]:
    """The configuration's columns: algo, strategy, reward and each extra axis whose
    values differ among the runs of ``frame``."""
    varying = [a for a in axis_columns(frame)
               if frame[a][frame[a] != ""].nunique() > 1]
    return [*CONFIG_KEYS, *varying]


def _order(col: str, value: str) -> tuple[bool, tuple[int, float, str]]:
    """Sort key of a value: an extra axis at its field's default first, then the paper's
    order (algorithms, strategies, rewards), numbers numerically, then text."""
    off = col.startswith(AXIS_TAG_PREFIX) and value != _default(col)
    return off, _rank(col, value)


def groups(frame: pd.DataFrame, keys: Sequence[str]) -> list[tuple[tuple, pd.DataFrame]]:
    """``frame`` grouped by ``keys``, in the order of :func:`_order`."""
    grouped = frame.groupby(list(keys), sort=False)
    return sorted(((k if isinstance(k, tuple) else (k,), g) for k, g in grouped),
                  key=lambda kv: [_order(c, str(v)) for c, v in zip(keys, kv[0], strict=True)])


def onset_cell(values: np.ndarray, digits: int, seen: np.ndarray | None = None
               ) -> tuple[tuple[float, float, float], int, str]:
    """Mean [95 % CI] of the runs where an onset happened, how many did, and the cell:
    ``mean [lo, hi] (k/n)``, or ``never (0/n)``; ``n`` counts the runs that record the
    onset (``seen``, default all): ``not recorded`` when none does, and ``; m not
    recorded`` after the count when some do not."""
    v = np.asarray(values, dtype=float)
    seen = np.ones(v.size, dtype=bool) if seen is None else np.asarray(seen, dtype=bool)
    if not seen.any():
        return (math.nan, math.nan, math.nan), 0, NOT_RECORDED
    v = v[seen]
    rest = f"; {seen.size - v.size} not recorded" if v.size < seen.size else ""
    hit = int((~np.isnan(v)).sum())
    if not hit:
        return (math.nan, math.nan, math.nan), 0, f"never (0/{v.size}{rest})"
    est = metrics.mean_ci(v[~np.isnan(v)])
    return est, hit, f"{fmt_ci(*est, digits=digits, n=hit)} ({hit}/{v.size}{rest})"


def mean_cell(values: np.ndarray, digits: int, missing: str = NA
              ) -> tuple[tuple[float, float, float], str]:
    """Mean [95 % CI] over runs (NaN left out) and its cell; ``missing`` when no run has
    a value."""
    v = np.asarray(values, dtype=float)
    if np.isnan(v).all():
        return (math.nan, math.nan, math.nan), missing
    est = metrics.mean_ci(v)
    return est, fmt_ci(*est, digits=digits, n=int((~np.isnan(v)).sum()))


def _key_cells(keys: Sequence[str], values: tuple) -> tuple[dict, dict]:
    data = {k.removeprefix(AXIS_TAG_PREFIX): v for k, v in zip(keys, values, strict=True)}
    axes = [(k, v) for k, v in zip(keys, values, strict=True) if k.startswith(AXIS_TAG_PREFIX)]
    disp = {"Algorithm": LABELS.get(values[0], values[0]), "Strategy": values[1],
            "Reward": LABELS.get(values[2], values[2])}
    if axes:
        disp["Variant"] = variant(axes)
    return data, disp


def records(frame: pd.DataFrame, onset: str) -> np.ndarray:
    """Per run of ``frame`` (:func:`run_frame`): whether it logs what ``onset`` is seen by
    (all True for a frame without the ``recorded_<onset>`` column)."""
    col = RECORDED + onset
    return frame[col].ne(False).to_numpy() if col in frame else np.ones(len(frame), bool)


def onset_stats(grp: pd.DataFrame) -> tuple[dict, dict]:
    """The onsets of one group of runs: numeric (``<onset>``, ``_lo``, ``_hi``,
    ``n_<onset>``) and display cells."""
    data: dict = {}
    disp: dict = {}
    for name, label, digits in ONSET_COLUMNS:
        (est, lo, hi), hit, cell = onset_cell(grp[name].to_numpy(dtype=float), digits,
                                              records(grp, name))
        data |= {name: est, f"{name}_lo": lo, f"{name}_hi": hi, f"n_{name}": hit}
        disp[label] = cell
    return data, disp


def side_by_side_stats(grp: pd.DataFrame, columns: Sequence[tuple[str, str, int]]
                       = SIDE_BY_SIDE) -> tuple[dict, dict]:
    """Mean [95 % CI] of each column of ``columns`` over the group's runs; a guide
    column with no value reads :data:`NO_GUIDE`."""
    data: dict = {}
    disp: dict = {}
    for col, label, digits in columns:
        missing = NO_GUIDE if col in GUIDE_COLUMNS else NA
        (est, lo, hi), cell = mean_cell(grp[col].to_numpy(dtype=float), digits, missing)
        data |= {col: est, f"{col}_lo": lo, f"{col}_hi": hi}
        disp[label] = cell
    return data, disp


def _table(frame: pd.DataFrame, name: str, caption: str, stats) -> Table:
    keys = config_keys(frame)
    data_rows, disp_rows = [], []
    for values, grp in groups(frame, keys):
        kd, kdisp = _key_cells(keys, values)
        data, disp = stats(grp)
        data_rows.append({**kd, "n_runs": len(grp), **data})
        disp_rows.append({**kdisp, "Runs": str(len(grp)), **disp})
    return Table(name, caption, pd.DataFrame(data_rows), pd.DataFrame(disp_rows))


def mechanism_table(frame: pd.DataFrame) -> Table:
    """Per configuration: the onsets, mean [95 % CI] over the runs where each happened
    and how many did (``frame``: :func:`run_frame`)."""
    return _table(frame, "mechanism", "Mechanism: when the actor saturates, Q passes the "
                  "return cap, training success ends (and the blend rate then), the greedy "
                  "policy first reaches the target; mean [95 % CI] over the runs where it "
                  "happened (k/n runs)", onset_stats)


def attribution_table(frame: pd.DataFrame) -> Table:
    """Per configuration, at the last evaluation: the greedy policy alone vs the IK guide
    alone (same scenarios) vs the arm at rest, mean [95 % CI] over runs."""
    return _table(frame, "attribution", "Who reaches the target: the greedy policy alone "
                  "vs the IK guide alone (same scenarios) vs the arm at rest, at the last "
                  "evaluation; mean [95 % CI] over runs", side_by_side_stats)


def report_tables(frame: pd.DataFrame) -> list[Table]:
    """The mechanism page's tables: :func:`mechanism_table`, :func:`attribution_table`."""
    return [mechanism_table(frame), attribution_table(frame)]
