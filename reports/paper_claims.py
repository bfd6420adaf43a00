"""The paper's headline claims beside what we measured (SPEC §6).

Each claim is checked per algorithm (and, for the std, per comparison) and overall.
Rules (written down in ``docs/report.md``):

- A row **holds** when our point estimate reaches at least the low end of the paper's
  range (the paper reports "up to / by X–Y" improvements); the note says whether it is
  inside, above or below the range and whether the whole 95 % interval clears the low
  end. It **does not hold** otherwise, and is **not measurable** when a configuration is
  missing or the statistic is undefined (see each claim).
- Overall: not measurable when no row is; holds when every measurable row holds; does
  not hold otherwise.
- Mean-reward gain: the paper's "×1.47–2.70" is ``(dynamic − random) / |random|``
  (its random means are negative; a plain ratio would be negative). We use the same rule
  and call it not measurable when the interval of the random mean includes 0.
- Convergence speed-up: ``mean episode random / mean episode dynamic``; not measurable
  unless every seed of both converged; when random seeds did not converge the note
  gives the lower bound with those seeds censored at their run length. A collapse is
  not a convergence: when a seed of either side collapsed (settled below its start),
  the row reads "does not hold: collapsed", and so does a std row whose configurations
  have a collapsed seed (no std "after convergence" exists for it).
- Success: the note splits each side's training success by who acted (guide-led:
  guide weight 1 − rate ≥ 0.5; policy-led: < 0.5) and gives the greedy success.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pandas as pd

from reports import metrics
from reports.tables import ALGOS, LABELS, NA, Table, fmt, fmt_ci, load_paper

HOLDS, FAILS, NOT_MEASURABLE = "holds", "does not hold", "not measurable"
#: the success note's head (the CSV's note; the display says it once, in the caption)
SPLIT_HEAD = "success guide-led / policy-led (1 - rate >= / < 0.5)"
#: the claims table's caption: the success note's terms, said once
SPLIT_KEY = ("a success note: training success % over the guide-led / policy-led "
             "episodes (guide-led: guide weight 1 - rate >= 0.5), the share of guide-led "
             "episodes, and the greedy success % at the last evaluation, dynamic then "
             "random; a mean-reward gain is (dynamic - random) / |random|, +100 % = "
             "twice the random level's distance from 0")
COLLAPSED = "does not hold: collapsed"
OTHERS = ("target_obstacle", "energy_time")
MISSING = "configuration missing"


def claim_configs(claim: str, scope: str) -> list[tuple[str, str, str]]:
    """The configurations (algo, strategy, reward) that a claims row compares: for the
    std, ``dynamic`` with reward ``all`` and the other subset(s); otherwise ``random``
    and ``dynamic`` with reward ``all``. Scope ``overall`` covers every algorithm."""
    algos = ALGOS if scope == "overall" else (scope.split(" vs ")[0],)
    if claim == "std_reduction":
        others = (scope.split(" vs ")[1],) if " vs " in scope else OTHERS
        return ([(a, "dynamic", "all") for a in algos]
                + [(a, "dynamic", o) for a in algos for o in others])
    return [(a, s, "all") for a in algos for s in ("random", "dynamic")]


def paper_values() -> dict[str, dict[str, float]]:
    """Per-scope values of each claim derived from the paper's own tables by the rules
    above (convergence: from the text, random never converged → not derivable)."""
    p = load_paper()
    t4, t5 = p["table4"], p["table5"]
    out: dict[str, dict[str, float]] = {"convergence_speedup": {}, "success_gain": {},
                                        "reward_gain": {}, "std_reduction": {}}
    for a in ALGOS:
        d, r = t4[a]["dynamic"], t4[a]["random"]
        out["success_gain"][a] = d["success_rate"] - r["success_rate"]
        out["reward_gain"][a] = ((d["average_reward"] - r["average_reward"])
                                 / abs(r["average_reward"]))
        for o in OTHERS:
            s_o, s_a = t5[a][o]["std"], t5[a]["all"]["std"]
            out["std_reduction"][f"{a} vs {o}"] = 100 * (s_o - s_a) / s_o
    return out


def _seeds(per_run: pd.DataFrame, algo: str, strategy: str, reward: str, col: str
           ) -> np.ndarray:
    sel = ((per_run["algo"] == algo) & (per_run["strategy"] == strategy)
           & (per_run["reward"] == reward))
    return per_run.loc[sel, col].to_numpy(dtype=float)


def _collapses(per_run: pd.DataFrame, configs: dict[str, tuple[str, str, str]]) -> str:
    """The note naming each configuration (label → key) with collapsed seeds, e.g.
    ``dynamic collapsed in 3/3 seeds (at ~333, to -250.1)``; empty when none did."""
    parts = []
    for label, (algo, strategy, reward) in configs.items():
        status = per_run.loc[(per_run["algo"] == algo) & (per_run["strategy"] == strategy)
                             & (per_run["reward"] == reward), "conv_status"]
        k = int((status == "collapsed").sum())
        if k:
            ep = _seeds(per_run, algo, strategy, reward, "collapse_episode")
            lv = _seeds(per_run, algo, strategy, reward, "collapse_level")
            parts.append(f"{label} collapsed in {k}/{len(status)} seeds (at "
                         f"~{np.nanmean(ep):.0f}, to {np.nanmean(lv):.1f})")
    return "; ".join(parts)


def _fewest(*samples: np.ndarray) -> int:
    """The seeds of the smallest side (an interval needs two of each)."""
    return min(int(np.isfinite(np.asarray(x, dtype=float)).sum()) for x in samples)


def _ci(samples: list[np.ndarray], stat: Callable[..., np.ndarray]) -> tuple[float, ...]:
    def safe(*xs: np.ndarray) -> np.ndarray:
        v = np.asarray(stat(*[metrics.mean_stat(x) for x in xs]), dtype=float)
        return np.where(np.isfinite(v), v, np.nan)

    est, lo, hi = metrics.bootstrap_ci(samples, safe)
    return float(est), float(lo), float(hi)


def _row(claim: str, scope: str, paper: float, est: float = math.nan, lo: float = math.nan,
         hi: float = math.nan, note: str = "", collapsed: bool = False) -> dict:
    spec = load_paper()["claims"][claim]
    low, high = float(spec["low"]), float(spec["high"])
    if collapsed:
        verdict = COLLAPSED
    elif math.isnan(est):
        verdict = NOT_MEASURABLE
    else:
        verdict = HOLDS if est >= low else FAILS
        where = "inside" if low <= est <= high else ("above" if est > high else "below")
        clears = "clears" if lo >= low else "does not clear"
        note = "; ".join(x for x in (note, f"{where} the paper's range",
                                     f"interval {clears} its low end") if x)
    return {"claim": claim, "scope": scope, "paper_value": paper, "paper_low": low,
            "paper_high": high, "ours": est, "ours_lo": lo, "ours_hi": hi,
            "verdict": verdict, "note": note}


def _convergence(per_run: pd.DataFrame, algo: str) -> dict:
    rand = _seeds(per_run, algo, "random", "all", "conv_episode")
    dyn = _seeds(per_run, algo, "dynamic", "all", "conv_episode")
    c = "convergence_speedup"
    if rand.size == 0 or dyn.size == 0:
        return _row(c, algo, math.nan, note=MISSING)
    fell = _collapses(per_run, {"random": (algo, "random", "all"),
                                "dynamic": (algo, "dynamic", "all")})
    if fell:
        return _row(c, algo, math.nan, note=f"{fell}: a collapse is no convergence",
                    collapsed=True)
    n_r, n_d = int(np.sum(~np.isnan(rand))), int(np.sum(~np.isnan(dyn)))
    if n_d < dyn.size:
        return _row(c, algo, math.nan,
                    note=f"dynamic converged in {n_d}/{dyn.size} seeds")
    if n_r < rand.size:
        length = _seeds(per_run, algo, "random", "all", "episodes")
        bound = float(np.mean(np.where(np.isnan(rand), length, rand)) / np.mean(dyn))
        return _row(c, algo, math.nan, note=f"random converged in {n_r}/{rand.size} seeds;"
                    f" speed-up >= {bound:.2f}x with those censored at their run length")
    return {**_row(c, algo, math.nan, *_ci([rand, dyn], lambda r, d: r / d)),
            "_n": _fewest(rand, dyn)}


def _gain(per_run: pd.DataFrame, algo: str, claim: str, paper: float) -> dict:
    col = "success_pct" if claim == "success_gain" else "mean_return"
    rand = _seeds(per_run, algo, "random", "all", col)
    dyn = _seeds(per_run, algo, "dynamic", "all", col)
    if rand.size == 0 or dyn.size == 0:
        return _row(claim, algo, paper, note=MISSING)
    if claim == "success_gain":
        row = _row(claim, algo, paper, *_ci([dyn, rand], lambda d, r: d - r))
        return {**row, **_split(per_run, algo, row), "_n": _fewest(dyn, rand)}
    _, r_lo, r_hi = metrics.mean_ci(rand)
    if r_lo <= 0 <= r_hi:
        return _row(claim, algo, paper, note=f"random mean reward interval [{r_lo:.1f}, "
                    f"{r_hi:.1f}] includes 0: the gain is undefined")
    return {**_row(claim, algo, paper, *_ci([dyn, rand], lambda d, r: (d - r) / np.abs(r))),
            "_n": _fewest(dyn, rand)}


def _split(per_run: pd.DataFrame, algo: str, row: dict) -> dict:
    """The success row's split by who acted (CSV columns ``<strategy>_<metric>``, mean
    over seeds) and its note: ``... dynamic 98.0 / 40.1 % (guide-led 50 % of
    episodes), greedy 0.0 %; random ...``."""
    out, words, brief = {}, [], []
    for strategy in ("dynamic", "random"):
        m = {k: float(np.nanmean(v)) if np.any(~np.isnan(v)) else math.nan
             for k in ("success_guide_pct", "success_policy_pct", "guide_share_pct",
                       "eval_success_last_pct")
             for v in [_seeds(per_run, algo, strategy, "all", k)]}
        out.update({f"{strategy}_{k}": v for k, v in m.items()})
        words.append(f"{strategy} {fmt(m['success_guide_pct'])} / "
                     f"{fmt(m['success_policy_pct'])} % (guide-led "
                     f"{fmt(m['guide_share_pct'], 0)} % of episodes), greedy "
                     f"{fmt(m['eval_success_last_pct'])} %")
        brief.append(f"{strategy} {fmt(m['success_guide_pct'])} / "
                     f"{fmt(m['success_policy_pct'])} % ({fmt(m['guide_share_pct'], 0)} % "
                     f"guide-led), greedy {fmt(m['eval_success_last_pct'])} %")
    note = f"{SPLIT_HEAD}: " + "; ".join(words)
    # the PDF and Markdown say the split's definition once, in the caption
    return {**out, "note": f"{note}; {row['note']}",
            "_shown": "; ".join([*brief, row["note"]])}


def _std(per_run: pd.DataFrame, algo: str, other: str, paper: float) -> dict:
    c, scope = "std_reduction", f"{algo} vs {other}"
    s_all = _seeds(per_run, algo, "dynamic", "all", "std_after")
    s_oth = _seeds(per_run, algo, "dynamic", other, "std_after")
    if s_all.size == 0 or s_oth.size == 0:
        return _row(c, scope, paper, note=MISSING)
    fell = _collapses(per_run, {LABELS["all"]: (algo, "dynamic", "all"),
                                LABELS[other]: (algo, "dynamic", other)})
    if fell:
        return _row(c, scope, paper, note=f"{fell}: no std after convergence",
                    collapsed=True)
    s_all, s_oth = s_all[~np.isnan(s_all)], s_oth[~np.isnan(s_oth)]
    if s_all.size == 0 or s_oth.size == 0 or np.mean(s_oth) == 0:
        return _row(c, scope, paper, note="no converged seed (std after convergence "
                    "undefined)")
    return {**_row(c, scope, paper, *_ci([s_oth, s_all], lambda o, a: 100 * (o - a) / o)),
            "_n": _fewest(s_oth, s_all)}


def _overall(rows: list[dict], claim: str) -> dict:
    spec = load_paper()["claims"][claim]
    mine = [r for r in rows if r["claim"] == claim]
    meas = [r for r in mine if r["verdict"] != NOT_MEASURABLE]
    if not meas:
        verdict = NOT_MEASURABLE
    else:
        verdict = HOLDS if all(r["verdict"] == HOLDS for r in meas) else FAILS
    vals = [r["ours"] for r in meas if not math.isnan(r["ours"])]
    fell = sum(r["verdict"] == COLLAPSED for r in meas)
    return {"claim": claim, "scope": "overall", "paper_value": math.nan,
            "paper_low": float(spec["low"]), "paper_high": float(spec["high"]),
            "ours": min(vals) if vals else math.nan, "ours_lo": math.nan,
            "ours_hi": max(vals) if vals else math.nan, "verdict": verdict,
            "note": f"{sum(r['verdict'] == HOLDS for r in meas)} of {len(meas)} measurable "
                    f"rows hold ({fell} collapsed, {len(mine) - len(meas)} not measurable)"}


def claims_table(per_run: pd.DataFrame, skip_missing: bool = False) -> Table:
    """The claims table: one row per claim and scope, then one overall row per claim.
    ``skip_missing`` leaves out the rows whose configurations ``per_run`` lacks (and a
    claim left with none), for a study built for some claims only."""
    pv = paper_values()
    rows: list[dict] = []
    for a in ALGOS:
        rows.append(_convergence(per_run, a))
    for claim in ("success_gain", "reward_gain"):
        rows += [_gain(per_run, a, claim, pv[claim][a]) for a in ALGOS]
    rows += [_std(per_run, a, o, pv["std_reduction"][f"{a} vs {o}"])
             for a in ALGOS for o in OTHERS]
    if skip_missing:
        rows = [r for r in rows if r["note"] != MISSING]
    claims = load_paper()["claims"]
    ordered: list[dict] = []
    for claim in claims:
        mine = [r for r in rows if r["claim"] == claim]
        ordered += mine + [_overall(rows, claim)] if mine or not skip_missing else []
    shown = [r.pop("_shown", r["note"]) for r in ordered]
    seeds = [r.pop("_n", None) for r in ordered]
    data = pd.DataFrame(ordered)
    disp = []
    for i, r in enumerate(ordered):
        first = i == 0 or ordered[i - 1]["claim"] != r["claim"]
        unit = claims[r["claim"]]["unit"]
        scope = r["scope"]
        for a in ALGOS:
            scope = scope.replace(a, LABELS[a])
        if r["scope"] == "overall":
            paper = _range(r["claim"], r["paper_low"], r["paper_high"], unit)
            ours = _range(r["claim"], r["ours"], r["ours_hi"], unit)
        else:
            paper = _value(r["claim"], r["paper_value"])
            ours = _value(r["claim"], r["ours"], r["ours_lo"], r["ours_hi"], seeds[i])
        text = claims[r["claim"]]["text"] if first else ""
        disp.append({"Claim": text, "Scope": scope, "Paper": paper, "Ours [95% CI]": ours,
                     "Verdict": r["verdict"], "Note": shown[i]})
    return Table("claims", f"Headline claims: the paper beside our measurements ({SPLIT_KEY})",
                 data, pd.DataFrame(disp))


def _pct(x: float) -> str:
    """A gain ratio as a signed whole percentage (0.07 → ``+7``)."""
    return f"{100 * x:+.0f}"


def _value(claim: str, x: float, lo: float = math.nan, hi: float = math.nan,
           n: int | None = None) -> str:
    """A row's value: a mean-reward gain as ``+7 % [+2, +10]`` (a ratio read as a
    multiplier misleads: 0.07 is +7 %, not 0.07 times), the others as ``5.17 [5.00,
    5.50]``; no interval when a side has one seed; ``n/a`` for NaN."""
    if x is None or math.isnan(x):
        return NA
    if claim != "reward_gain":
        alone = (n is not None and n <= 1) or (math.isnan(lo) and math.isnan(hi))
        return fmt(x, 2) if alone else fmt_ci(x, lo, hi, 2)
    if (n is not None and n <= 1) or math.isnan(lo) or math.isnan(hi):
        return f"{_pct(x)} %"
    return f"{_pct(x)} % [{_pct(lo)}, {_pct(hi)}]"


def _range(claim: str, lo: float, hi: float, unit: str) -> str:
    """An overall row's range: ``+147 to +270 %`` for the gain, ``72.72 to 82.62 points``."""
    if lo is None or math.isnan(lo):
        return NA
    if claim == "reward_gain":
        return f"{_pct(lo)} to {_pct(hi)} %"
    return f"{fmt(lo, 2)} to {fmt(hi, 2)} {unit}"
