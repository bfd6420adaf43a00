"""Per-run metrics, per-configuration aggregates, and the report's tables.

A :class:`Table` holds a numeric frame (written as CSV) and a display frame of strings
(written as Markdown and LaTeX); :func:`write_table` is the one writer of all three.
Longer than the project's ~300 lines: the table type, its writers and the tables built
on them share the formatting helpers (``fmt``, ``fmt_ci``, ``conv_cell``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from reports import metrics
from reports.fetch import CONFIG_KEYS, GridData

ALGOS = ("ddpg", "td3", "sac")
STRATEGIES = ("random", "dynamic")
REWARDS = ("target_obstacle", "energy_time", "all")
LABELS = {"ddpg": "DDPG", "td3": "TD3", "sac": "SAC", "random": "random",
          "dynamic": "dynamic", "target_obstacle": "R_target+R_obstacle",
          "energy_time": "R_energy+R_time", "all": "R_all"}
#: per-run metrics aggregated across seeds (percent for rates)
METRICS = ("success_pct", "reached_pct", "mean_return", "std_after", "std_all",
           "conv_episode", "eval_reached_last_pct", "eval_reached_mean_pct",
           "eval_return_last", "eval_success_last_pct", "collapse_episode",
           "collapse_level", "success_guide_pct", "success_policy_pct", "guide_share_pct",
           "final_reached_pct", "final_success_pct", "final_return", "best_reached_pct",
           "best_success_pct", "best_return", "final_guide_success_pct", "final_rest_return")
#: the per-run metrics of :data:`METRICS` that describe the convergence or the split, and
#: the final evaluation (each seed's mean over its scenarios; NaN for a run without one)
CONV_METRICS, SPLIT_METRICS, FINAL_METRICS = METRICS[10:12], METRICS[12:15], METRICS[15:]
NA = "n/a"
PAPER_YAML = Path(__file__).parent / "data" / "paper.yaml"


@cache
def load_paper() -> dict:
    """The paper's Table 4 / Table 5 numbers and claim ranges (``data/paper.yaml``)."""
    return yaml.safe_load(PAPER_YAML.read_text())


def _last(df: pd.DataFrame, col: str) -> float:
    v = df[col].dropna()
    return float(v.iloc[-1]) if len(v) else math.nan


def _mean(df: pd.DataFrame, col: str) -> float:
    v = df[col].dropna()
    return float(v.mean()) if len(v) else math.nan


def final_means(table: pd.DataFrame | None) -> dict[str, float]:
    """A run's final evaluation (``final_eval.parquet``) as :data:`FINAL_METRICS` and
    ``final_episodes`` (its scenarios per policy); NaN where it has none."""
    out = dict.fromkeys((*FINAL_METRICS, "final_episodes"), math.nan)
    if table is None or table.empty:
        return out
    for who, prefix in (("final", "final"), ("best", "best")):
        rows = table[table["policy"] == who]
        if len(rows):
            out[f"{prefix}_reached_pct"] = 100 * float(rows["reached"].mean())
            out[f"{prefix}_success_pct"] = 100 * float(rows["success"].mean())
            out[f"{prefix}_return"] = float(rows["return"].mean())
    guide, rest = table[table["policy"] == "guide"], table[table["policy"] == "rest"]
    if len(guide):
        out["final_guide_success_pct"] = 100 * float(guide["success"].mean())
    if len(rest):
        out["final_rest_return"] = float(rest["return"].mean())
    out["final_episodes"] = float(len(table[table["policy"] == "final"]))
    return out


def run_metrics(data: GridData, window: int | None = None) -> pd.DataFrame:
    """One row per aggregated run: configuration, seed and the metrics of SPEC §6.

    ``window`` is the moving-average window of the convergence rule (None: the
    per-run default :func:`reports.metrics.default_window`)."""
    rows = []
    for _, run in data.used.iterrows():
        eps = data.episodes[run["run_id"]]
        ev = data.evals[run["run_id"]]
        ret = eps["return"].to_numpy(dtype=float)
        conv = metrics.convergence(ret, window)
        converged, collapsed = conv.status == "converged", conv.status == "collapsed"
        guide, policy, share = metrics.success_split(ret, eps["rate"].to_numpy(dtype=float))
        rows.append({
            "run_id": run["run_id"], "run_name": run["run_name"],
            **{k: run[k] for k in CONFIG_KEYS}, "seed": int(run["seed"]),
            "episodes": int(ret.size),
            "success_pct": 100 * metrics.success_rate(ret),
            "reached_pct": 100 * metrics.mean_flag(eps["reached"].to_numpy(dtype=float)),
            "mean_return": float(np.mean(ret)),
            "std_after": metrics.std_after(ret, conv.episode if converged else math.nan),
            "std_all": metrics.std_all(ret),
            "conv_episode": conv.episode if converged else math.nan,
            "conv_status": conv.status, "conv_direction": conv.direction,
            "window": conv.window, "conv_level": conv.level, "conv_start": conv.start,
            "collapse_episode": conv.episode if collapsed else math.nan,
            "collapse_level": conv.level if collapsed else math.nan,
            "success_guide_pct": 100 * guide, "success_policy_pct": 100 * policy,
            "guide_share_pct": 100 * share,
            "eval_reached_last_pct": 100 * _last(ev, "reached_rate"),
            "eval_reached_mean_pct": 100 * _mean(ev, "reached_rate"),
            "eval_return_last": _last(ev, "return"),
            "eval_success_last_pct": 100 * _last(ev, "success_rate"),
            "n_evals": int(ev["reached_rate"].notna().sum()),
            **final_means(data.finals.get(run["run_id"])),
        })
    cols = ["run_id", "run_name", *CONFIG_KEYS, "seed", "episodes", *METRICS[:6],
            "conv_status", "conv_direction", "window", "conv_level", "conv_start",
            *CONV_METRICS, *SPLIT_METRICS, *METRICS[6:10], "n_evals", *FINAL_METRICS,
            "final_episodes"]
    return pd.DataFrame(rows, columns=cols)


def _order(values, known: tuple[str, ...]) -> list[str]:
    vals = sorted(set(values))
    return [v for v in known if v in vals] + [v for v in vals if v not in known]


def aggregate(per_run: pd.DataFrame) -> pd.DataFrame:
    """Per configuration: mean over seeds and 95 % bootstrap interval of each metric
    (columns ``<metric>``, ``<metric>_lo``, ``<metric>_hi``), plus ``n_seeds``,
    ``n_converged``, ``n_collapsed`` and ``n_evals``. NaN values (e.g. an unconverged
    seed's convergence episode) are left out of that metric's mean. Indexed by (algo,
    strategy, reward)."""
    rows = []
    for key, grp in per_run.groupby(list(CONFIG_KEYS), sort=False):
        row: dict = dict(zip(CONFIG_KEYS, key, strict=True))
        row["n_seeds"] = len(grp)
        row["n_converged"] = int((grp["conv_status"] == "converged").sum())
        row["n_collapsed"] = int((grp["conv_status"] == "collapsed").sum())
        row["n_evals"] = int(grp["n_evals"].sum())
        finals = grp["final_episodes"].dropna()
        row["n_final"] = int(finals.count())  # seeds with a final evaluation
        row["final_episodes"] = int(finals.min()) if len(finals) else 0
        for m in METRICS:
            v = grp[m].to_numpy(dtype=float)
            row[m], row[f"{m}_lo"], row[f"{m}_hi"] = metrics.mean_ci(v)
            row[f"{m}_n"] = int(np.isfinite(v).sum())  # seeds behind the mean
        rows.append(row)
    cols = [*CONFIG_KEYS, "n_seeds", "n_converged", "n_collapsed", "n_evals", "n_final",
            "final_episodes", *[f"{m}{s}" for m in METRICS for s in ("", "_lo", "_hi", "_n")]]
    agg = pd.DataFrame(rows, columns=cols)
    if agg.empty:
        return agg.set_index(list(CONFIG_KEYS))
    order = {k: _order(agg[k], known) for k, known in
             zip(CONFIG_KEYS, (ALGOS, STRATEGIES, REWARDS), strict=True)}
    for k in CONFIG_KEYS:
        agg[k] = pd.Categorical(agg[k], categories=order[k], ordered=True)
    agg = agg.sort_values(list(CONFIG_KEYS)).reset_index(drop=True)
    for k in CONFIG_KEYS:
        agg[k] = agg[k].astype(str)
    return agg.set_index(list(CONFIG_KEYS))


def fmt(x: float, digits: int = 1) -> str:
    """A number with ``digits`` decimals, or ``n/a`` when NaN/None."""
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return NA
    return f"{x:.{digits}f}"


def fmt_ci(x: float, lo: float, hi: float, digits: int = 1, n: int | None = None) -> str:
    """``mean [lo, hi]``, or ``n/a``; the value alone when it rests on ``n`` = 1 value
    (a bootstrap of one seed is that seed: ``174``, not ``174 [174, 174]``)."""
    if x is None or math.isnan(x):
        return NA
    if n is not None and n <= 1:
        return f"{x:.{digits}f}"
    return f"{x:.{digits}f} [{fmt(lo, digits)}, {fmt(hi, digits)}]"


def conv_cell(row: pd.Series | dict, n: int) -> str:
    """The convergence cell of a configuration's aggregate ``row`` over ``n`` runs:
    ``mean [lo, hi] (converged/n)``, then, when some runs collapsed,
    ``collapsed at ~E to L (collapsed/n)`` (mean collapse episode and level)."""
    n_conv, n_col = int(row["n_converged"]), int(row.get("n_collapsed", 0))
    ci = fmt_ci(row["conv_episode"], row["conv_episode_lo"], row["conv_episode_hi"], 0,
                n_conv)
    conv = f"{ci} ({n_conv}/{n})"
    if not n_col:
        return conv
    col = (f"collapsed at ~{fmt(row['collapse_episode'], 0)} to "
           f"{fmt(row['collapse_level'], 1)} ({n_col}/{n})")
    return f"{conv}; {col}" if n_conv else col


@dataclass
class Table:
    """A report table: ``data`` (numeric, → CSV) and ``display`` (strings, → md/tex)."""

    name: str
    caption: str
    data: pd.DataFrame
    display: pd.DataFrame


def _md_cell(s: str) -> str:
    return str(s).replace("|", "\\|")


_TEX = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "_": r"\_", "#": r"\#",
        "$": r"\$", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}"}


def _tex_cell(s: str) -> str:
    return "".join(_TEX.get(c, c) for c in str(s))


#: display columns that name the group a row belongs to (the readings table's study
#: and reading): written on a group's first row only (Markdown, LaTeX), and in the PDF
#: one table per group with the group in its caption (:func:`split_groups`)
GROUP_COLUMNS = ("Study", "Reading")


def blank_repeats(d: pd.DataFrame, cols: tuple[str, ...] = GROUP_COLUMNS) -> pd.DataFrame:
    """``d`` with each of ``cols`` (those present, outermost first) blank where it and
    every column before it repeat the row above: a group is named once."""
    present = [c for c in cols if c in d.columns]
    if d.empty or not present:
        return d
    out = d.copy()
    same = pd.Series(True, index=d.index)
    for c in present:
        same &= d[c].eq(d[c].shift())
        out.loc[same, c] = ""
    return out


def split_groups(table: Table, cols: tuple[str, ...] = GROUP_COLUMNS) -> list[Table]:
    """``table`` as one table per group of its ``cols`` (in order of appearance), those
    columns dropped and their values in the caption; ``[table]`` when it has none."""
    present = [c for c in cols if c in table.display.columns]
    if not present or table.display.empty:
        return [table]
    d = table.display
    keys = list(dict.fromkeys(map(tuple, d[present].to_numpy().tolist())))
    parts = []
    for key in keys:
        mask = (d[present] == pd.Series(key, index=present)).all(axis=1).to_numpy()
        label = "; ".join(f"{c.lower()} {v}" for c, v in zip(present, key, strict=True))
        parts.append(Table(table.name, f"{table.caption} ({label})",
                           table.data[mask].reset_index(drop=True)
                           if len(table.data) == len(d) else table.data,
                           d[mask].drop(columns=present).reset_index(drop=True)))
    return parts


def _display_rows(d: pd.DataFrame) -> list[tuple]:
    """The display rows (a group named once: :func:`blank_repeats`), or one row reading
    ``(none)`` for an empty table (as the PDF shows it), so that an empty table is not
    mistaken for a truncated one."""
    rows = list(blank_repeats(d).itertuples(index=False))
    return rows or [("(none)", *([""] * (len(d.columns) - 1)))]


def to_markdown(table: Table) -> str:
    """The display frame as a GitHub Markdown table, caption first."""
    d = table.display
    lines = [f"**{table.caption}**", "", "| " + " | ".join(map(_md_cell, d.columns)) + " |",
             "|" + "|".join("---" for _ in d.columns) + "|"]
    lines += ["| " + " | ".join(_md_cell(v) for v in row) + " |" for row in _display_rows(d)]
    return "\n".join(lines) + "\n"


def to_latex(table: Table) -> str:
    """The display frame as a LaTeX ``table``/``tabular`` (booktabs rules)."""
    d = table.display
    body = [" & ".join(_tex_cell(v) for v in row) + r" \\" for row in _display_rows(d)]
    return "\n".join([
        r"\begin{table}[htbp]", r"\centering", f"\\caption{{{_tex_cell(table.caption)}}}",
        f"\\label{{tab:{table.name}}}", f"\\begin{{tabular}}{{{'l' * len(d.columns)}}}",
        r"\toprule", " & ".join(_tex_cell(c) for c in d.columns) + r" \\", r"\midrule",
        *body, r"\bottomrule", r"\end{tabular}", r"\end{table}"]) + "\n"


def write_table(table: Table, out_dir: Path) -> list[Path]:
    """Write ``<name>.md``, ``<name>.tex`` and ``<name>.csv`` into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    paths = [out_dir / f"{table.name}.{ext}" for ext in ("md", "tex", "csv")]
    paths[0].write_text(to_markdown(table))
    paths[1].write_text(to_latex(table))
    table.data.to_csv(paths[2], index=False, float_format="%.6g", lineterminator="\n")
    return paths


Key = tuple[str, str, str]
#: a column of a configuration table: (label, source, digits); source is a metric of
#: :data:`METRICS` (ours, with its interval) or ``paper:<field>`` (the paper's value)
Column = tuple[str, str, int]


def _config_table(name: str, caption: str, agg: pd.DataFrame, keys: list[Key],
                  paper: list[dict], columns: list[Column]) -> Table:
    data_rows, disp_rows = [], []
    for key, ref in zip(keys, paper, strict=True):
        have = key in agg.index
        row = agg.loc[key] if have else None
        n = int(row["n_seeds"]) if have else 0
        data = {**dict(zip(CONFIG_KEYS, key, strict=True)), "n_seeds": n,
                "n_converged": int(row["n_converged"]) if have else 0,
                "n_collapsed": int(row["n_collapsed"]) if have else 0}
        disp = {"Algorithm": LABELS.get(key[0], key[0]), "Strategy": key[1],
                "Reward": LABELS.get(key[2], key[2]), "Seeds": str(n)}
        for label, src, digits in columns:
            if src.startswith("paper:"):
                v = ref.get(src[6:], math.nan)
                v = math.nan if v is None else float(v)
                data[f"{src[6:]}_paper"] = v
                disp[label] = fmt(v, digits)
                continue
            vals = [float(row[f"{src}{s}"]) if have else math.nan for s in ("", "_lo", "_hi")]
            data.update({f"{src}{s}": v for s, v in zip(("", "_lo", "_hi"), vals,
                                                        strict=True)})
            count = int(row[f"{src}_n"]) if have and f"{src}_n" in row.index else None
            disp[label] = fmt_ci(*vals, digits=digits, n=count)
            if src == "conv_episode":
                data.update({f"{m}{x}": float(row[f"{m}{x}"]) if have else math.nan
                             for m in CONV_METRICS for x in ("", "_lo", "_hi")})
                disp[label] = conv_cell(row, n) if have else disp[label]
        data_rows.append(data)
        disp_rows.append(disp)
    return Table(name, caption, pd.DataFrame(data_rows), pd.DataFrame(disp_rows))


def _greedy_success_column(agg: pd.DataFrame, keys: list[Key]) -> Column:
    """Table 4's greedy success: the final evaluation's (N scenarios a seed, named in the
    label) where every run of the table has one, else the last periodic evaluation's."""
    have = [k for k in keys if k in agg.index]
    if have and all(int(agg.loc[k, "n_final"]) == int(agg.loc[k, "n_seeds"]) for k in have):
        n = min(int(agg.loc[k, "final_episodes"]) for k in have)
        return (f"Greedy success % (final eval, {n} ep./seed)", "final_success_pct", 1)
    return ("Greedy success % (last eval)", "eval_success_last_pct", 1)


def table4(agg: pd.DataFrame) -> Table:
    """Table 4: algorithm × strategy, reward ``all`` — success (the paper's, then split by
    who acted: guide-led and policy-led training episodes, and the greedy success),
    reached, average reward, convergence (or collapse) episode, ours [95 % CI] beside
    the paper's."""
    paper = load_paper()
    keys = [(a, s, "all") for a in ALGOS for s in STRATEGIES]
    refs = [{**paper["table4"][a][s], "convergence": paper["convergence_dynamic"][a]
             if s == "dynamic" else None} for a, s, _ in keys]
    cols: list[Column] = [
        ("Success % (ours)", "success_pct", 1), ("Success % (paper)", "paper:success_rate", 2),
        ("Success % guide-led (1-rate >= 0.5)", "success_guide_pct", 1),
        ("Success % policy-led (1-rate < 0.5)", "success_policy_pct", 1),
        _greedy_success_column(agg, keys),
        ("Reached % (ours)", "reached_pct", 1),
        ("Avg reward (ours)", "mean_return", 1),
        ("Avg reward (paper)", "paper:average_reward", 2),
        ("Conv. episode (ours, conv./seeds)", "conv_episode", 0),
        ("Conv. episode (paper, approx.)", "paper:convergence", 0)]
    t = _config_table("table4", "Table 4: action-selection strategies (reward all)", agg,
                      keys, refs, cols)
    t.display = t.display.drop(columns=["Reward"])
    return t


def table5(agg: pd.DataFrame) -> Table:
    """Table 5: algorithm × reward subset, strategy ``dynamic`` — success, reached,
    average reward, std after convergence (and over the whole run), ours beside the
    paper's."""
    paper = load_paper()
    keys = [(a, "dynamic", r) for a in ALGOS for r in REWARDS]
    refs = [paper["table5"][a][r] for a, _, r in keys]
    cols: list[Column] = [
        ("Success % (ours)", "success_pct", 1), ("Success % (paper)", "paper:success_rate", 2),
        ("Reached % (ours)", "reached_pct", 1),
        ("Avg reward (ours)", "mean_return", 1),
        ("Avg reward (paper)", "paper:average_reward", 2),
        ("Std after conv. (ours)", "std_after", 1), ("Std (paper)", "paper:std", 2),
        ("Std whole run (ours)", "std_all", 1),
        ("Conv. episode (ours, conv./seeds)", "conv_episode", 0)]
    t = _config_table("table5", "Table 5: reward subsets (strategy dynamic)", agg, keys,
                      refs, cols)
    t.display = t.display.drop(columns=["Strategy"])
    return t


def eval_table(agg: pd.DataFrame) -> Table:
    """Greedy evaluation (policy alone, no guide, no noise), every configuration run: the
    last periodic evaluation, and where the runs have one the final evaluation (final
    and best actors on N scenarios each, the guide and an arm at rest on the same)."""
    keys = list(agg.index)
    cols: list[Column] = [
        ("Eval reached % (last)", "eval_reached_last_pct", 1),
        ("Eval reached % (mean of evals)", "eval_reached_mean_pct", 1),
        ("Eval success % (last)", "eval_success_last_pct", 1),
        ("Eval return (last)", "eval_return_last", 1)]
    final = bool(len(agg)) and int(agg["n_final"].max()) > 0
    if final:
        cols += [("Final reached %", "final_reached_pct", 1),
                 ("Final success %", "final_success_pct", 1),
                 ("Final return", "final_return", 1),
                 ("Best-actor success %", "best_success_pct", 1),
                 ("Guide success %", "final_guide_success_pct", 1),
                 ("Rest return", "final_rest_return", 1)]
    t = _config_table("greedy_eval", "Greedy evaluation of the learned policies", agg, keys,
                      [{} for _ in keys], cols)
    t.data["n_evals"] = [int(agg.loc[k, "n_evals"]) for k in keys]
    t.display["Evals"] = [str(v) for v in t.data["n_evals"]]
    if final:
        t.data["final_episodes"] = [int(agg.loc[k, "final_episodes"]) for k in keys]
        t.display["Final eval episodes / seed"] = [
            f"{int(agg.loc[k, 'final_episodes'])} ({int(agg.loc[k, 'n_final'])} seeds)"
            for k in keys]
    return t


def runs_table(data: GridData, per_run: pd.DataFrame) -> Table:
    """Every run aggregated, one row each (id, seed, episodes, source, key metrics)."""
    cols = ["run_name", "run_id", *CONFIG_KEYS, "seed", "episodes", "success_pct",
            "reached_pct", "mean_return", "conv_episode", "conv_status", "collapse_episode",
            "collapse_level"]
    d = per_run[cols].merge(data.runs[["run_id", "source"]], on="run_id", how="left")
    disp = pd.DataFrame({
        "Run": d["run_name"], "Run id": d["run_id"].str[:8], "Seed": d["seed"].astype(str),
        "Episodes": d["episodes"].astype(str), "Source": d["source"],
        "Success %": [fmt(v) for v in d["success_pct"]],
        "Reached %": [fmt(v) for v in d["reached_pct"]],
        "Avg reward": [fmt(v) for v in d["mean_return"]],
        "Conv. episode": [fmt(c, 0) if math.isnan(e) else f"{e:.0f} (collapsed to {lv:.1f})"
                          for c, e, lv in zip(d["conv_episode"], d["collapse_episode"],
                                              d["collapse_level"], strict=True)],
        "Conv. status": d["conv_status"]})
    return Table("runs", "Runs aggregated", d, disp)


def excluded_table(data: GridData) -> Table:
    """The runs left out of the aggregates, with status, failure reason and why."""
    cols = ["run_name", "run_id", *CONFIG_KEYS, "seed", "status", "failure_reason", "note"]
    d = data.excluded[cols].reset_index(drop=True)
    disp = pd.DataFrame({
        "Run": d["run_name"], "Run id": d["run_id"].str[:8], "Status": d["status"],
        "Failure reason": d["failure_reason"].replace("", "-"), "Why left out": d["note"]},
        columns=["Run", "Run id", "Status", "Failure reason", "Why left out"])
    return Table("excluded_runs", "Runs left out", d, disp)
