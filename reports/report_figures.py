"""Which figures a report draws, from which runs, under which titles (docs/report.md,
*Figures*): a figure is drawn only where its comparison exists among the runs.

- **Figure 9** (random vs dynamic, reward ``all``): when some algorithm has runs of both
  strategies among the paper's runs (those of Tables 4-5).
- **Figure 10** (reward subsets, strategy ``dynamic``): when those dynamic runs have more
  than one reward subset.
- **The remedies figure** (:mod:`reports.remedies_figure`): when some run has a remedy
  (:func:`reports.remedies.has_remedies`): every aggregated run, by arm.
- **The health figure**: always; in a grid with remedies its lines are named and
  coloured by arm.

A figure not drawn is written nowhere (no PNG/PDF, no page) and the report says why in
one line (:attr:`FigurePlan.notes`)."""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import pandas as pd

from reports import remedies
from reports.fetch import GridData
from reports.figures import Curve, SeedSeries, curves_figure, health_figure
from reports.remedies_figure import ArmPanels, arm_panels, remedies_figure
from reports.tables import ALGOS, LABELS, REWARDS, STRATEGIES

FIG9, FIG10, ARMS, HEALTH = "fig9", "fig10", "fig_remedies", "health"
HEALTH_TITLE = "Learner health per configuration (every run judged; the key is below)"
#: why a figure is not drawn (its comparison is not in the grid)
NO_FIG9 = ("Figure 9 (random vs dynamic action selection) is not drawn: no algorithm "
           "has runs of both strategies at reward all among the runs of Tables 4-5.")
NO_FIG10 = ("Figure 10 (reward subsets) is not drawn: the dynamic runs of Tables 4-5 "
            "have one reward subset ({only}), so there is nothing to compare.")


@dataclass
class FigurePlan:
    """What :func:`plan` decided: the curves figures drawn (file stem → title and
    panels), the remedies figure's panels (None: no remedies), the health rows, and one
    line per figure not drawn."""

    curves: dict[str, tuple[str, dict[str, list[Curve]]]]
    arms: ArmPanels | None
    arms_title: str
    health: list[tuple[str, list[SeedSeries]]]
    notes: list[str] = field(default_factory=list)
    #: what the curves figures and the health figure rest on, said in their titles
    #: (:meth:`reports.horizon.Horizon.caption`; empty: not said)
    curves_horizon: str = ""
    health_horizon: str = ""

    @property
    def absent(self) -> list[str]:
        """The stems of the figures not drawn (files of an earlier build to remove)."""
        drawn = {*self.curves, *([ARMS] if self.arms else []), HEALTH}
        return [s for s in (FIG9, FIG10, ARMS) if s not in drawn]

    def render(self, window: int | None) -> dict[str, object]:
        """The figures drawn, alone (stem → figure)."""
        out = {stem: curves_figure(_titled(title, self.curves_horizon), p, window)
               for stem, (title, p) in self.curves.items()}
        if self.arms:
            out[ARMS] = remedies_figure(_titled(self.arms_title, self.health_horizon),
                                        self.arms, window)
        out[HEALTH] = health_figure(_titled(HEALTH_TITLE, self.health_horizon),
                                    self.health, window)
        return out

    def markdown(self) -> list[str]:
        """``report.md``'s figure lines: each figure drawn linked, each other's note."""
        out = [f"![{title.partition(':')[0]}]({stem}.png)\n"
               for stem, (title, _) in self.curves.items()]
        out += [f"{note}\n" for note in self.notes]
        if self.arms:
            out.append(f"![Remedy arms]({ARMS}.png)\n")
        return out


def _titled(title: str, horizon: str) -> str:
    """A figure's title with what it rests on, on a second line."""
    return f"{title}\n{horizon}" if horizon else title


def _curve(data: GridData, per_run: pd.DataFrame, agg: pd.DataFrame,
           key: tuple[str, ...], label: str) -> Curve:
    sel = per_run[(per_run["algo"] == key[0]) & (per_run["strategy"] == key[1])
                  & (per_run["reward"] == key[2])].sort_values("seed")
    rets = [data.episodes[r]["return"].to_numpy(dtype=float) for r in sel["run_id"]]
    if key not in agg.index:
        return Curve(label, rets)
    row = agg.loc[key]
    return Curve(label, rets, float(row["conv_episode"]), int(row["n_converged"]),
                 float(row["collapse_episode"]), float(row["collapse_level"]),
                 int(row["n_collapsed"]))


def _arm_suffix(data: GridData, paper: pd.DataFrame) -> str:
    """``; arm X`` when every run of the paper's tables has one remedy arm X (a grid
    whose every run has a remedy: its main arm), else empty."""
    arms = set(remedies.remedy_labels(data, paper)) if len(paper) else set()
    return f"; arm {arms.pop()}" if len(arms) == 1 and arms != {"none"} else ""


def paper_curves(data: GridData, paper: pd.DataFrame, agg: pd.DataFrame
                 ) -> tuple[dict[str, tuple[str, dict[str, list[Curve]]]], list[str]]:
    """Figures 9 and 10 where their comparison exists among ``paper`` (the runs of
    Tables 4-5), titled by what they draw, and the notes of those not drawn."""
    suffix, out, notes = _arm_suffix(data, paper), {}, []
    alls = paper[paper["reward"] == "all"]
    both = [a for a in ALGOS
            if set(STRATEGIES) <= set(alls.loc[alls["algo"] == a, "strategy"])]
    if both:
        out[FIG9] = (f"Figure 9: random vs dynamic action selection (reward all{suffix})",
                     {a: [_curve(data, paper, agg, (a, s, "all"), s) for s in STRATEGIES]
                      for a in ALGOS})
    else:
        notes.append(NO_FIG9)
    dyn = set(paper.loc[paper["strategy"] == "dynamic", "reward"])
    subsets = [r for r in REWARDS if r in dyn]
    if len(subsets) > 1:
        names = ", ".join(LABELS[r] for r in subsets)
        out[FIG10] = (f"Figure 10: reward subsets {names} (strategy dynamic{suffix})",
                      {a: [_curve(data, paper, agg, (a, "dynamic", r), LABELS[r])
                           for r in subsets] for a in ALGOS})
    else:
        notes.append(NO_FIG10.format(only=", ".join(LABELS.get(r, r) for r in subsets)
                                     or "none"))
    return out, notes


def tag_arms(data: GridData, series: list[tuple[str, list[SeedSeries]]]
             ) -> list[tuple[str, list[SeedSeries]]]:
    """The health rows with each seed's arm set (its line's name and colour), where some
    run has a remedy; unchanged otherwise. A seed is matched to its run by the row's
    configuration and its label (the run name less ``algo-strategy-reward-``)."""
    runs = data.runs[data.runs["run_id"].isin(data.episodes)]
    labels = remedies.remedy_labels(data, runs)
    if not remedies.has_remedies(labels):
        return series
    arm = {}
    for run, label in zip(runs.itertuples(), labels, strict=True):
        row = " ".join(LABELS.get(k, k) for k in (run.algo, run.strategy, run.reward))
        prefix = f"{run.algo}-{run.strategy}-{run.reward}-"
        name = run.run_name[len(prefix):] if run.run_name.startswith(prefix) \
            else run.run_name
        arm[(row, name)] = label
    return [(row, [replace(s, arm=arm.get((row, s.label.partition(" unhealthy: ")[0]),
                                          s.arm)) for s in seeds])
            for row, seeds in series]


def arms_title(per_run: pd.DataFrame) -> str:
    """The remedies figure's title: what it draws, over which strategies and rewards."""
    strategies = ", ".join(s for s in (*STRATEGIES, "handover")
                           if s in set(per_run["strategy"]))
    rewards = ", ".join(r for r in REWARDS if r in set(per_run["reward"]))
    return ("Remedy arms: training return (top) and greedy reach (bottom), one colour per "
            f"arm (strategies {strategies}; reward {rewards})")


def plan(data: GridData, per_run: pd.DataFrame, paper: pd.DataFrame, agg: pd.DataFrame,
         series: list[tuple[str, list[SeedSeries]]], curves_horizon: str = "",
         health_horizon: str = "") -> FigurePlan:
    """Every figure of the report: ``per_run`` every aggregated run, ``paper`` those of
    Tables 4-5 (``agg`` their aggregate), ``series`` the health rows; the horizons are
    said in the titles of the figures drawn alone (the PDF says them in the captions)."""
    curves, notes = paper_curves(data, paper, agg)
    labels = remedies.remedy_labels(data, per_run)
    arms = arm_panels(data.episodes, data.evals,
                      per_run.assign(algo=remedies.base_algos(per_run["algo"])), labels) \
        if remedies.has_guided_remedies(per_run, labels) else None
    return FigurePlan(curves, arms, arms_title(per_run), tag_arms(data, series), notes,
                      curves_horizon, health_horizon)
