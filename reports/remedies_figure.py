"""The remedies figure: per algorithm (a column), the training return of each remedy arm
(IQM over seeds with its 95 % bootstrap band, smoothed as Figures 9-10) and, below, its
greedy reach (the periodic evaluations' ``reached_rate`` in %, the mean over seeds with
its band, as the tables give it; a star at the last episode where the runs have a final evaluation,
``final_eval.parquet``: the mean over seeds of its reached %). One colour per arm, fixed
by the arm's name (:func:`reports.figure_style.arm_color`), the same in every panel and
in the health figure; a random-strategy arm dashed; lines that coincide take turns along
their path. An arm is :func:`reports.remedies.remedy_labels`' label."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd
from matplotlib.figure import Figure, FigureBase
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

from reports import metrics
from reports.figure_style import ARM_COLORS, Rect, arm_color, coincide, shared_style
from reports.figures import BAND_RESAMPLES, curve_band, key_legend
from reports.tables import ALGOS, LABELS

#: rows in inches, alone: the return panels, their x labels, the reach panels, their x
#: labels, one row of the arms' legend, the key
ROWS_IN = (2.6, 0.42, 2.0, 0.42, 0.17, 0.34)
ARMS_PER_ROW = 5
TOP_IN, BOTTOM_IN = 0.65, 0.08  # alone: the title, the bottom margin
STAR = "*"


@dataclass
class ArmCurve:
    """One arm's runs in one panel: their per-seed return curves and greedy reach."""

    arm: str
    strategy: str
    returns: list[np.ndarray]
    #: per seed: (evaluation episodes, reached %)
    reach: list[tuple[np.ndarray, np.ndarray]] = field(default_factory=list)
    #: per seed: the final evaluation's reached % (NaN: the run has none)
    final: list[float] = field(default_factory=list)
    reward: str = ""

    @property
    def label(self) -> str:
        """The arm, with the strategy when random (a random-strategy arm, e.g. of the
        sound grid) and the reward when the figure's runs differ in it."""
        tail = [*(["random strategy"] if self.strategy == "random" else []),
                *([LABELS.get(self.reward, self.reward)] if self.reward else [])]
        return ", ".join([self.arm, *tail])


#: algorithm → its arms
ArmPanels = dict[str, list[ArmCurve]]


def _rank(arm: str) -> tuple[int, str]:
    order = list(ARM_COLORS)
    return (order.index(arm), "") if arm in order else (len(order), arm)


def arm_panels(episodes: dict[str, pd.DataFrame], evals: dict[str, pd.DataFrame],
               per_run: pd.DataFrame, labels: pd.Series) -> ArmPanels:
    """Per algorithm (the paper's order), per arm (``labels``, by row of ``per_run``),
    strategy and reward (named only where they differ): its seeds' curves."""
    runs = per_run.assign(arm=labels).sort_values("seed", kind="mergesort")
    many = runs["reward"].nunique() > 1
    out: ArmPanels = {}
    algos = [a for a in ALGOS if a in set(runs["algo"])]
    algos += sorted(set(runs["algo"]) - set(ALGOS))
    for algo in algos:
        mine = runs[runs["algo"] == algo]
        keys = sorted({(r.arm, r.strategy, r.reward) for r in mine.itertuples()},
                      key=lambda k: (_rank(k[0]), k[1] == "random", k[2]))
        curves = []
        for arm, strategy, reward in keys:
            sel = mine[(mine["arm"] == arm) & (mine["strategy"] == strategy)
                       & (mine["reward"] == reward)]
            ids = list(sel["run_id"])
            reach = []
            for rid in ids:
                ev = evals.get(rid)
                if ev is not None and len(ev) and "reached_rate" in ev:
                    ev = ev.dropna(subset=["reached_rate"])
                    reach.append((ev["episode"].to_numpy(float),
                                  100 * ev["reached_rate"].to_numpy(float)))
            final = (list(sel["final_reached_pct"].astype(float))
                     if "final_reached_pct" in sel else [math.nan] * len(ids))
            curves.append(ArmCurve(arm, strategy, [episodes[r]["return"].to_numpy(float)
                                                   for r in ids], reach, final,
                                   reward if many else ""))
        out[algo] = curves
    return out


def reach_band(reach: list[tuple[np.ndarray, np.ndarray]]
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The evaluations every seed has, the mean over seeds of the reached % at each and
    its 95 % bootstrap band (:func:`reports.metrics.bootstrap_ci`: the statistic of the
    tables' reach, where one seed's reach is not trimmed away); None: no evaluation."""
    if not reach:
        return None
    common = reach[0][0]
    for x, _ in reach[1:]:
        common = np.intersect1d(common, x)
    if not common.size:
        return None
    ys = np.stack([np.interp(common, x, y) for x, y in reach])  # exact: common ⊂ x
    est, lo, hi = metrics.bootstrap_ci([ys], n_resamples=BAND_RESAMPLES)
    return common, est, lo, hi


def _style(c: ArmCurve, turn: tuple[int, int]) -> object:
    return shared_style(*turn, "--" if c.strategy == "random" else "-")


def _returns(ax: object, curves: list[ArmCurve], window: int | None) -> None:
    drawn = [(c, *curve_band(c.returns, window)) for c in curves if c.returns]
    for (c, x, m, lo, hi), turn in zip(drawn, coincide([d[2] for d in drawn]),
                                       strict=True):
        ax.plot(x, m, color=arm_color(c.arm), lw=1.1, ls=_style(c, turn))
        ax.fill_between(x, lo, hi, color=arm_color(c.arm), alpha=0.12, lw=0)


def _reach(ax: object, curves: list[ArmCurve]) -> bool:
    """The reach panel; whether some arm has a final evaluation (a star)."""
    bands = [(c, reach_band(c.reach)) for c in curves]
    drawn = [(c, *b) for c, b in bands if b is not None]
    for (c, x, m, lo, hi), turn in zip(drawn, coincide([d[2] for d in drawn]),
                                       strict=True):
        ax.plot(x, m, color=arm_color(c.arm), lw=1.1, ls=_style(c, turn), marker=".",
                ms=3)
        ax.fill_between(x, lo, hi, color=arm_color(c.arm), alpha=0.12, lw=0)
    finals = [(c, float(np.nanmean(c.final)), min(len(r) for r in c.returns))
              for c in curves if c.returns and np.isfinite(c.final).any()]
    for k, (c, y, last) in enumerate(finals):  # side by side at the last episode
        dx = 0.012 * last * (k - (len(finals) - 1) / 2)
        ax.plot([last + dx], [y], STAR, color=arm_color(c.arm), ms=8, mec="black",
                mew=0.5, clip_on=False)
    if not drawn and not finals:
        ax.text(0.5, 0.5, "n/a (no evaluation)", ha="center", va="center",
                transform=ax.transAxes)
    ax.set_ylim(-5, 105)
    return bool(finals)


def _n_text(panels: ArmPanels, label: str) -> str:
    ns = sorted({len(c.returns) for cs in panels.values() for c in cs if c.label == label})
    return f"n={ns[0]}" if len(ns) == 1 else f"n={ns[0]}\u2013{ns[-1]}"


def remedies_height(panels: ArmPanels, alone: bool = True) -> float:
    """The figure's height (inches): :data:`ROWS_IN` with as many legend rows as the
    arms need (alone: with the title)."""
    arms = len({c.label for cs in panels.values() for c in cs})
    rows = list(ROWS_IN)
    rows[4] *= max(1, math.ceil(arms / ARMS_PER_ROW))
    return sum(rows) + (TOP_IN + BOTTOM_IN if alone else 0.0)


def remedies_figure(title: str, panels: ArmPanels, window: int | None = None,
                    fig: FigureBase | None = None, rect: Rect | None = None
                    ) -> FigureBase:
    """Per algorithm a column: the arms' training return above, their greedy reach below,
    one legend of the arms (one colour each, named once) and a key under all. Alone
    (``fig`` None): 12 in wide, :func:`remedies_height` tall, titled ``title``; drawn into
    ``rect`` of ``fig`` (a PDF page): untitled."""
    alone = fig is None
    height = remedies_height(panels, alone=True)
    if fig is None:
        fig = Figure(figsize=(12, height))
        rect = (0.065, BOTTOM_IN / height, 0.99, 1 - TOP_IN / height)
    left, bottom, right, top = rect or (0.065, 0.02, 0.99, 0.95)
    rows = list(ROWS_IN)
    rows[4] = remedies_height(panels, alone=False) - sum(ROWS_IN) + ROWS_IN[4]
    gs = fig.add_gridspec(6, max(1, len(panels)), left=left, bottom=bottom, right=right,
                          top=top, wspace=0.18, hspace=0.0, height_ratios=rows)
    any_final = False
    for col, (algo, curves) in enumerate(panels.items()):
        ret = fig.add_subplot(gs[0, col])
        reach = fig.add_subplot(gs[2, col], sharex=ret)
        ret.set_title(LABELS.get(algo, algo))
        _returns(ret, curves, window)
        any_final |= _reach(reach, curves)
        ret.set_xlabel("episode")
        reach.set_xlabel("episode")
        if col == 0:
            ret.set_ylabel("training return, IQM over seeds\n(moving average)")
            reach.set_ylabel("greedy reach %, mean over seeds\n(periodic evaluations)")
    labels = list(dict.fromkeys((c.label, c.arm, c.strategy) for cs in panels.values()
                                for c in cs))
    handles = [Line2D([], [], color=arm_color(arm), lw=1.5,
                      ls="--" if strategy == "random" else "-",
                      label=f"{label} ({_n_text(panels, label)})")
               for label, arm, strategy in labels]
    key_legend(fig.add_subplot(gs[4, :]), handles, ncol=ARMS_PER_ROW,
               size=7 if alone else 6)
    key = [Patch(color="grey", alpha=0.3, label="band: 95 % bootstrap interval over seeds "
                 "(return: of the IQM; reach: of the mean)"),
           Line2D([], [], color="grey", lw=1.1, ls=(0, (3, 3)),
                  label="colours taking turns along one path: arms that coincide")]
    if any_final:
        key.append(Line2D([], [], color="grey", ls="", marker=STAR, ms=8, mec="black",
                          mew=0.5, label="final evaluation's reach (mean over seeds), at "
                          "the last episode"))
    key_legend(fig.add_subplot(gs[5, :]), key, ncol=3, size=6.5 if alone else 5.5)
    if alone:
        fig.suptitle(title, y=1 - 0.12 / height, va="top")
    return fig
