"""The report's first page: what the runs say, in sentences built from the numbers.

Six short paragraphs, each computed from the tables the report prints (no hard-coded
text about a result; ``docs/report.md``, *The first page*): **budget** (episodes × steps
a run trained against the paper's 5000 × 300, and the evidence: runs, seeds, greedy
evaluation episodes); **claims** (how many of the paper's claims hold, each claim's
numbers beside its); **why** (the mechanism's onsets: actor saturation, Q past the
return cap, the last successful training episode and its blend rate; the collapses);
**policy alone** (the greedy policy without guide and noise, beside the guide alone and
an arm at rest on the same scenarios); **health** (the runs the learner rules flag);
**completeness** (the grid's configurations that finished). Horizon and evidence:
:class:`reports.horizon.Horizon`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np
import pandas as pd

from reports.completeness import Completeness
from reports.horizon import PAPER_EPISODES, PAPER_STEPS, Horizon, signed_pct, span
from reports.mechanism import NOT_RECORDED, records
from reports.tables import ALGOS, LABELS, Table, load_paper


# -- the paragraphs ----------------------------------------------------------------------
def budget_text(h: Horizon, n_runs: int, n_configs: int, n_all: int) -> str:
    """The runs' budget beside the paper's, and the evidence."""
    paper = PAPER_EPISODES * PAPER_STEPS
    out = f"Each run trained {h.budget()}"
    if math.isfinite(h.env_steps):
        out += (f" ({h.env_steps:,.0f} env steps, {100 * h.env_steps / paper:.1f} % of the "
                f"paper's {PAPER_EPISODES} \u00d7 {PAPER_STEPS} = {paper:,})")
    else:
        out += f" (the paper: {PAPER_EPISODES} \u00d7 {PAPER_STEPS})"
    out += "."
    if h.steps and max(h.steps) != PAPER_STEPS:
        out += (f" An episode here has {Horizon._range(h.steps)} steps, the paper's "
                f"{PAPER_STEPS}: a return sums {PAPER_STEPS / max(h.steps):.0f} times "
                "fewer step rewards, so our returns are not on the paper's scale; success "
                "and reach are shares of episodes and compare.")
    if h.episodes and max(h.episodes) < PAPER_EPISODES:
        out += (f" The paper's numbers are means over its {PAPER_EPISODES} episodes, ours "
                f"over our {Horizon._range(h.episodes)}.")
    out += (f" Tables 4-5 and the claims rest on {n_runs} runs, {h.seeds_text()} "
            f"({n_configs} configurations)")
    out += f"; the report holds {n_all} runs in all." if n_all != n_runs else "."
    return out


def _claim_rows(claims: pd.DataFrame, claim: str) -> tuple[pd.DataFrame, pd.Series | None]:
    rows = claims[claims["claim"] == claim]
    overall = rows[rows["scope"] == "overall"]
    return rows[rows["scope"] != "overall"], (overall.iloc[0] if len(overall) else None)


def _algos_with(rows: pd.DataFrame, verdict: str) -> list[str]:
    return [LABELS.get(s, s) for s, v in zip(rows["scope"], rows["verdict"], strict=True)
            if v == verdict]


def _collapses(agg: pd.DataFrame, keys: Sequence[tuple[str, str, str]]) -> str:
    """``DDPG at ~333 to -526 (5/5), …`` for the configurations with collapsed seeds."""
    parts = []
    for key in keys:
        if key in agg.index and int(agg.loc[key, "n_collapsed"]):
            row = agg.loc[key]
            parts.append(f"{LABELS[key[0]]} at ~{row['collapse_episode']:.0f} to "
                         f"{row['collapse_level']:.0f} ({int(row['n_collapsed'])}/"
                         f"{int(row['n_seeds'])} seeds)")
    return ", ".join(parts)


def claims_text(claims: pd.DataFrame, agg: pd.DataFrame) -> list[str]:
    """How many claims hold, then each claim's numbers beside the paper's (a line each)."""
    spec = load_paper()["claims"]
    overall = claims[claims["scope"] == "overall"]
    if overall.empty:
        return ["No claim is measurable: the runs lack the configurations they compare."]
    held = [c for c, v in zip(overall["claim"], overall["verdict"], strict=True)
            if v == "holds"]
    n = len(overall)
    head = (f"{'None' if not held else len(held)} of the paper's {n} headline claims "
            f"hold{'s' if len(held) == 1 else ''}.")
    parts = [head]
    for claim in overall["claim"]:
        rows, total = _claim_rows(claims, claim)
        lo, hi = spec[claim]["low"], spec[claim]["high"]
        verdict = total["verdict"] if total is not None else "not measurable"
        if claim == "convergence_speedup":
            fell = _algos_with(rows, "does not hold: collapsed")
            text = f"Convergence {lo:g}-{hi:g}\u00d7 faster (reward all): {verdict}"
            if fell:
                text += (": no speed-up to time, the dynamic curves collapse (settle below "
                         "their start): " + _collapses(agg, [(a, "dynamic", "all") for a in
                                                             ALGOS]))
            elif total is not None and math.isfinite(total["ours"]):
                text += f", ours {total['ours']:.2f}-{total['ours_hi']:.2f}\u00d7"
        elif claim == "success_gain":
            points = _per_scope(rows, lambda v: f"{v:+.1f}")
            text = (f"Success rate, dynamic \u2212 random: {points} points against "
                    f"the paper's +{lo:.2f} to +{hi:.2f}: {verdict}")
            guide = [v for v in rows.get("dynamic_success_guide_pct", []) if np.isfinite(v)]
            policy = [v for v in rows.get("dynamic_success_policy_pct", []) if np.isfinite(v)]
            if guide:
                text += (f". The dynamic runs succeed in {span(guide, 1)} % of their "
                         "guide-led training episodes (guide weight 1 \u2212 rate \u2265 0.5)"
                         f" and {span(policy, 1)} % of their policy-led ones")
        elif claim == "reward_gain":
            text = (f"Mean reward gain, (dynamic \u2212 random) / |random|: "
                    f"{_per_scope(rows, signed_pct)} against the paper's {signed_pct(lo)} to "
                    f"{signed_pct(hi)}: {verdict}")
        else:  # std_reduction
            fell = int((rows["verdict"] == "does not hold: collapsed").sum())
            text = (f"Std of the return down {lo:.2f}-{hi:.2f} % (reward all vs the other "
                    f"subsets): {verdict}")
            if fell:
                text += (f": {fell} of {len(rows)} comparisons have a collapsed curve (no "
                         "std after convergence)")
            measured = [v for v in rows["ours"] if math.isfinite(v)]
            if measured:
                text += f"; measured: {span(measured, 1)} %"
        parts.append(text + ".")
    return parts


def _per_scope(rows: pd.DataFrame, fmt: Callable[[float], str]) -> str:
    """``DDPG +1.0, TD3 -2.0``: each scope's finite ``ours`` through ``fmt``, or ``n/a``."""
    return ", ".join(f"{LABELS.get(s, s)} {fmt(v)}" for s, v in
                     zip(rows["scope"], rows["ours"], strict=True) if math.isfinite(v)) or "n/a"


def _onset(frame: pd.DataFrame, col: str, digits: int = 0) -> str:
    """``at episode a–b (DDPG), c–d (TD3) (k of n runs)``: the range over the runs where
    it happened, of the n that record it; ``never (0 of n runs)``; ``not recorded``."""
    frame = frame[records(frame, col)]
    if frame.empty:
        return NOT_RECORDED
    hit = frame[np.isfinite(frame[col].to_numpy(dtype=float))]
    if hit.empty:
        return f"never (0 of {len(frame)} runs)"
    per = [f"{span(g[col], digits)} ({LABELS.get(a, a)})"
           for a in ALGOS for g in [hit[hit["algo"] == a]] if len(g)]
    return f"at episode {', '.join(per)} ({len(hit)} of {len(frame)} runs)"


def why_text(frame: pd.DataFrame) -> str:
    """The mechanism: onsets of the dynamic runs (and the random ones' for contrast),
    from the per-run frame :func:`reports.mechanism.run_frame`; and the collapses."""
    dyn = frame[frame["strategy"] == "dynamic"]
    if dyn.empty:
        return "No dynamic-strategy run: the mechanism page has no guided run to trace."
    rate = dyn["last_success_rate"].to_numpy(dtype=float)
    rate = rate[np.isfinite(rate)]
    out = (f"In the dynamic runs the actor saturates (share of its action components at "
           f"\u00b11 above 0.9) {_onset(dyn, 'saturation')}; Q passes the return cap "
           f"{_onset(dyn, 'q_over_cap')}; the last successful training episode comes "
           f"{_onset(dyn, 'last_success')}")
    if rate.size:
        out += (f", when the guide still carries {span(100 * (1 - rate))} % of the action "
                f"(blend rate {span(rate, 2)})")
    out += "."
    fell = dyn[dyn["conv_status"] == "collapsed"]
    if len(fell):
        out += (f" {len(fell)} of {len(dyn)} dynamic curves collapse (settle below their "
                f"start) at episode ~{span(fell['collapse_episode'])}, to levels "
                f"{span(fell['collapse_level'])}.")
    rnd = frame[frame["strategy"] == "random"]
    if len(rnd):
        sat = int(np.isfinite(rnd["saturation"].to_numpy(dtype=float)).sum())
        cap = int(np.isfinite(rnd["q_over_cap"].to_numpy(dtype=float)).sum())
        out += (f" Of the {len(rnd)} random-strategy runs, {sat} saturate and {cap} pass "
                "the Q cap.")
    return out


def _finite(frame: pd.DataFrame, col: str) -> np.ndarray:
    v = frame[col].to_numpy(dtype=float) if col in frame else np.array([])
    return v[np.isfinite(v)]


def _mean(frame: pd.DataFrame, col: str) -> float:
    v = _finite(frame, col)
    return float(v.mean()) if v.size else math.nan


def _pct(x: float) -> str:
    return "n/a" if not math.isfinite(x) else f"{x:.1f} %"


def _share(frame: pd.DataFrame, col: str, what: str = "") -> str:
    """``0.0 %`` (the mean over runs), and with ``what`` in how many runs it is above 0:
    ``0.0 % (0 of 45 runs reach it at all)``."""
    v = _finite(frame, col)
    if not v.size:
        return "n/a"
    return f"{v.mean():.1f} %" + (f" ({int((v > 0).sum())} of {v.size} runs {what})"
                                  if what else "")


def _runs_with(frame: pd.DataFrame, col: str) -> str:
    """``k of n runs``: the runs whose ``col`` is above 0, among those that have it."""
    v = _finite(frame, col)
    return f"{int((v > 0).sum())} of {v.size} runs"


def alone_text(frame: pd.DataFrame, h: Horizon) -> str:
    """What the greedy policy does without the guide and the noise: the final
    evaluation where the runs have one, and the last periodic one; beside the guide
    alone and an arm at rest on the same scenarios."""
    if frame.empty:
        return "No run to evaluate."
    parts = []
    finals = frame[np.isfinite(frame["final_reached_pct"].to_numpy(dtype=float))]
    if len(finals):
        parts.append(
            f"In the final evaluation ({h.final().removeprefix('the final evaluation: ')}"
            f", {len(finals)} runs) the policy alone reaches the target in "
            f"{_share(finals, 'final_reached_pct')} of episodes and succeeds in "
            f"{_share(finals, 'final_success_pct', 'succeed at all')}; the guide alone "
            "succeeds in "
            f"{_pct(_mean(finals, 'final_guide_success_pct'))}; the policy's return is "
            f"{_mean(finals, 'final_return'):.1f}, an arm at rest's "
            f"{_mean(finals, 'final_rest_return'):.1f}.")
    k = Horizon._range(h.eval_episodes)
    where = f"{k} episode{'s' * (k != '1')} a seed, " if h.eval_episodes else ""
    evaluated = np.isfinite(frame["eval_reached_last_pct"].to_numpy(dtype=float))
    groups = [(s, g) for s in ("dynamic", "random")
              for g in [frame[evaluated & (frame["strategy"] == s).to_numpy()]] if len(g)]
    if not groups:
        return " ".join([*parts, "No run recorded a greedy evaluation."])
    said = [f"the {s}-strategy policies reach the target in "
            f"{_share(g, 'eval_reached_last_pct')} of episodes and succeed in "
            f"{_share(g, 'eval_success_last_pct')} "
            f"({_runs_with(g, 'eval_reached_last_pct')} reach it at all)" for s, g in groups]
    text = f"At the last greedy evaluation ({where}no guide, no noise) " + "; ".join(said)
    guide = _mean(frame, "guide_reached_pct")
    text += (f". The guide alone, on the same scenarios, reaches it in "
             f"{_share(frame, 'guide_reached_pct')} of episodes and succeeds in "
             f"{_share(frame, 'guide_success_pct')}" if math.isfinite(guide) else
             ". The guide alone was not recorded (these runs predate that baseline)")
    rest = []
    for s_, g in groups:
        r, ret = g["rest_return"].to_numpy(dtype=float), g["eval_return_last"].to_numpy(
            dtype=float)
        both = np.isfinite(r) & np.isfinite(ret)
        if both.any():
            rest.append(f"{int((ret < r)[both].sum())} of {int(both.sum())} {s_} runs "
                        f"(mean {np.mean(ret[both]):.1f} against {np.mean(r[both]):.1f})")
    if rest:
        text += ". The greedy return is below an arm at rest's in " + " and ".join(rest)
    parts.append(text + ".")
    return " ".join(parts)


def health_text(n_bad: int, n: int, dynamic_bad: int, random_bad: int,
                excluded: bool) -> str:
    """How many runs the learner rules flag, and whether the numbers above include them."""
    how = ("left out of the tables and claims (--exclude-unhealthy)" if excluded else
           "included in every number above")
    return (f"{n_bad} of {n} runs are unhealthy by the learner rules ({dynamic_bad} "
            f"dynamic-strategy, {random_bad} random-strategy; Figure H, Appendix), {how}.")


def completeness_text(done: Completeness | None) -> str:
    """What of the grid finished: ``84 of 84 configurations finished, complete`` or
    ``INCOMPLETE: k missing``, the missing named below."""
    if done is None:
        return "Not checked: no grid was given to check the runs against."
    if done.complete:
        return f"{done.finished} of {done.expected} configurations finished, complete."
    return (f"{done.finished} of {done.expected} configurations finished, INCOMPLETE: "
            f"{len(done.missing)} missing (named below); every number above rests on "
            "what finished.")


def story(claims: Table, agg: pd.DataFrame, frame: pd.DataFrame, h: Horizon,
          n_all: int, health: tuple[int, int, int, int], excluded: bool,
          done: Completeness | None = None) -> list[tuple[str, str]]:
    """The first page's paragraphs, ``(key, text)``: ``claims`` and ``agg`` of the runs
    of Tables 4-5 (``frame``: their :func:`reports.mechanism.run_frame`), ``h`` their
    horizon, ``n_all`` the runs aggregated in all, ``health`` (unhealthy, judged,
    unhealthy dynamic, unhealthy random), ``done`` the grid's completeness (None: not
    checked)."""
    n_configs = int(frame.groupby(["algo", "strategy", "reward"]).ngroups) if len(frame) else 0
    first, *each = claims_text(claims.data, agg)
    return [("budget", budget_text(h, len(frame), n_configs, n_all)),
            ("claims", first), *(("", line) for line in each),
            ("why", why_text(frame)),
            ("policy alone", alone_text(frame, h)),
            ("health", health_text(*health, excluded)),
            ("completeness", completeness_text(done))]
