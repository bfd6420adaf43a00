"""The validation page: each of our learners against stable-baselines3's on the same task.

A grid that holds peer runs (``algo: sb3-*``, ``ablations/validation.yaml``) gets, per
algorithm that has both sides (ours, and ``torchrl-*``, the same algorithm as a TorchRL
loss, each against the peer; REDQ and CrossQ, ``torchrl-redq`` and ``torchrl-crossq``,
as sides of SAC's, the algorithm they change: ``reports.remedy_labels.ALGO_ARMS``; CrossQ
against a peer of its own, sb3-contrib's ``sb3-crossq``, not SB3's SAC: :data:`OWN_PEERS`,
its row saying "no peer run" while the store has none): the
learning curves (training return per episode,
smoothed, IQM over seeds with its 95 % bootstrap band: :func:`reports.figures.curves_figure`),
the final greedy return (the last greedy evaluation, on the run's fixed scenarios; mean
over seeds) with its interval, the wall time per run, and a verdict: ours *within* the
peer's interval, *better* (above it) or *worse* (below it). A grid without peer runs gets
no page.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd

from reports import metrics
from reports.fetch import GridData
from reports.figures import PDF_METADATA, PNG_METADATA, Curve, curves_figure
from reports.remedy_labels import ALGO_ARMS
from reports.tables import Table, fmt, fmt_ci, to_markdown, write_table

ALGOS = ("ddpg", "td3", "sac")
PEER = "sb3-"
TORCHRL = "torchrl-"
#: the sides compared with the peer, and their labels
SIDES = {"ours": "ours", "torchrl": "TorchRL loss", "redq": "REDQ, TorchRL loss",
         "crossq": "CrossQ, TorchRL loss"}
#: a side judged against a peer of its own (the peer's algo, the side its runs are; its
#: label), not against SB3's algorithm of the row
OWN_PEERS = {"crossq": ("sb3-crossq", "sb3-contrib's CrossQ")}
#: the own peers' runs as ALGO_ARMS' arms: algo → (side, the row's algorithm)
PEER_ARMS = {"sb3-crossq": ("sb3-crossq", "sac")}
#: every peer side, and its curves' labels
PEER_LABELS = {"sb3": "SB3", **dict(OWN_PEERS.values())}
NO_PEER = "no peer run"
NAME = "validation"


def per_run(data: GridData) -> pd.DataFrame:
    """One row per aggregated run of ours, a TorchRL loss or a peer: algo (ours' name),
    side (``ours``, ``torchrl``, ``sb3``, an :data:`ALGO_ARMS` label or a
    :data:`PEER_ARMS` one), seed,
    final greedy return, mean training return of the last 10 % of episodes, wall s (a
    population member's: its population's wall time over its number of members)."""
    rows = []
    for run in data.used.itertuples():
        arm, base = {**ALGO_ARMS, **PEER_ARMS}.get(
            run.algo, (None, run.algo.removeprefix(PEER).removeprefix(TORCHRL)))
        if base not in ALGOS:
            continue
        evals = data.evals.get(run.run_id)
        greedy = (float(evals["return"].iloc[-1]) if evals is not None and len(evals)
                  else math.nan)
        episodes = data.episodes.get(run.run_id)
        tail = math.nan
        if episodes is not None and len(episodes):
            rets = episodes["return"].to_numpy(dtype=float)
            tail = float(np.mean(rets[-max(1, len(rets) // 10):]))
        # a population's members share one process and its wall time: a member's share
        wall = ((run.end_time - run.start_time) / 1000 / run.population_size
                if run.end_time else math.nan)
        rows.append({"run_id": run.run_id, "algo": base,
                     "side": arm or ("sb3" if run.algo.startswith(PEER) else "torchrl"
                                     if run.algo.startswith(TORCHRL) else "ours"),
                     "seed": run.seed, "greedy": greedy, "train_tail": tail, "wall_s": wall})
    return pd.DataFrame(rows, columns=["run_id", "algo", "side", "seed", "greedy",
                                       "train_tail", "wall_s"])


def verdict(ours: float, peer_lo: float, peer_hi: float, peer_seeds: int = 2) -> str:
    """Ours' mean against the peer's interval: within, better (above) or worse (below);
    ``n/a`` without numbers or with fewer than two peer seeds (no interval)."""
    if peer_seeds < 2:
        return "n/a (one peer seed: no interval)"
    if any(math.isnan(x) for x in (ours, peer_lo, peer_hi)):
        return "n/a"
    if ours > peer_hi:
        return "better"
    if ours < peer_lo:
        return "worse"
    return "within the peer's interval"


def validation_table(runs: pd.DataFrame) -> Table:
    """Per algorithm and side (ours, then the TorchRL losses): final greedy return against
    the peer's (SB3's, or the side's own: :data:`OWN_PEERS`), with intervals, wall time,
    verdict. A side with a peer of its own keeps its row while that peer has no run."""
    rows, shown = [], []
    nan3 = (math.nan,) * 3
    for algo, side in ((a, s) for a in ALGOS for s in SIDES):
        own = OWN_PEERS.get(side)
        mine, peer = (runs[(runs["algo"] == algo) & (runs["side"] == x)]
                      for x in (side, own[0] if own else "sb3"))
        if mine.empty or (peer.empty and not own):
            continue
        o = metrics.mean_ci(mine["greedy"])
        p = metrics.mean_ci(peer["greedy"]) if len(peer) else nan3
        wo = float(mine["wall_s"].mean())
        wp = float(peer["wall_s"].mean()) if len(peer) else math.nan
        says = verdict(o[0], p[1], p[2], len(peer)) if len(peer) else f"n/a ({NO_PEER})"
        rows.append({"algo": algo, "side": side, "seeds_ours": len(mine), "seeds_sb3": len(peer),
                     "greedy_ours": o[0], "greedy_ours_lo": o[1], "greedy_ours_hi": o[2],
                     "greedy_sb3": p[0], "greedy_sb3_lo": p[1], "greedy_sb3_hi": p[2],
                     "wall_s_ours": wo, "wall_s_sb3": wp,
                     "time_ratio": wo / wp if wp else math.nan, "verdict": says})
        shown.append({"algorithm": algo.upper() + ("" if side == "ours" else
                                                   f" ({SIDES[side]})")
                      + (f" vs {own[1]}" if own else ""),
                      "seeds (ours / SB3)": f"{len(mine)} / {len(peer)}",
                      "greedy return, ours": fmt_ci(*o),
                      "greedy return, SB3": fmt_ci(*p) if len(peer) else NO_PEER,
                      "wall s/run, ours": fmt(wo), "wall s/run, SB3": fmt(wp),
                      "time ours/SB3": fmt(rows[-1]["time_ratio"], 2), "verdict": says})
    caption = ("Validation: final greedy return (mean over seeds [95 % bootstrap interval], "
               "the last greedy evaluation on each run's fixed scenarios), wall time per run "
               "(ours: a population's wall time over its members), and ours' mean against "
               "the peer's interval (SB3's; CrossQ's: sb3-contrib's CrossQ)")
    return Table(NAME, caption, pd.DataFrame(rows), pd.DataFrame(shown))


#: the validation section of the PDF: its table and its figure's panels (algo → curves)
Section = tuple[Table, dict[str, list[Curve]]]
CAPTION = ("Validation: training return per episode (moving average), each side (ours, "
           "TorchRL's losses) beside its peer (stable-baselines3; CrossQ: sb3-contrib), "
           "IQM over seeds with its 95 % bootstrap band")


def panels(data: GridData, runs: pd.DataFrame) -> dict[str, list[Curve]]:
    """Training return per episode, one panel per algorithm that has SB3's runs and ours
    or a TorchRL loss's: a curve per side."""
    out: dict[str, list[Curve]] = {}
    labels = {**SIDES, **PEER_LABELS}
    for algo in ALGOS:
        sides = {s: runs[(runs["algo"] == algo) & (runs["side"] == s)].sort_values("seed")
                 for s in labels}
        if all(sides[s].empty for s in PEER_LABELS) or all(sides[s].empty for s in SIDES):
            continue
        out[algo] = [Curve(labels[s], [data.episodes[r]["return"].to_numpy(dtype=float)
                                       for r in side["run_id"]])
                     for s, side in sides.items() if not side.empty]
    return out


def page(data: GridData, out_dir: Path, window: int | None = None
         ) -> tuple[str, Section | None]:
    """Write the validation table and figure into ``out_dir``; return the markdown to
    append to ``report.md`` and the PDF's section ("" and None when the grid has no
    peers)."""
    runs = per_run(data)
    if not runs["side"].isin(list(PEER_LABELS)).any():
        return "", None
    table = validation_table(runs)
    write_table(table, out_dir)
    curves = panels(data, runs)
    md = "\n" + to_markdown(table)
    if curves:
        fig = curves_figure(CAPTION.split(":")[0] + ": learning curves", curves, window)
        fig.savefig(out_dir / f"{NAME}.png", dpi=110, metadata=PNG_METADATA)
        fig.savefig(out_dir / f"{NAME}.pdf", metadata=PDF_METADATA)
        md += f"\n![Validation: each side beside its peer]({NAME}.png)\n"
    return md, (table, curves)
