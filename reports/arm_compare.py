"""The kinematic arm against the dynamic one, on the same configurations and seeds
(issue 36, item 1): does the cheaper arm tell the same story?

Two experiments of one store, each holding Table 4's dynamic configurations with and
without a remedy (by default ``remedies``, the dynamic arm, imported from
``exports/remedies``; and ``arm_kinematic``, ``ablations/arm_kinematic.yaml``). For each
algorithm × remedy the table puts side by side, per arm: the onsets (saturation, Q past
the cap; ``reports.mechanism``), the training success, the greedy reach and success at
the last periodic evaluation (the only one the dynamic arm's committed runs have), the
collapses, the runs flagged unhealthy. The two arms **agree** on a row when each
qualitative outcome is the same: saturation in as many runs, Q past the cap in as many
runs, the reach verdict (``reports.remedies.verdict``: the mean greedy reach of the
last evaluation ≥ 50 %), the success verdict, the collapses and the unhealthy runs each
in a majority of seeds or in none. Magnitudes (episodes, rates) are shown, not judged.

    .venv/bin/python -m reports.arm_compare [--dynamic remedies] [--kinematic arm_kinematic]
        [--out reports/reference/arm_kinematic]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from reports.fetch import GridData, fetch_grid
from reports.mechanism import onset_cell, run_frame
from reports.metrics import mean_ci
from reports.remedies import remedy_labels, verdict
from reports.tables import Table, fmt_ci, run_metrics, write_table

ARMS = ("dynamic", "kinematic")
REMEDIES = ("none", "layernorm+bc")
ALGOS = ("ddpg", "td3", "sac")


def arm_frame(data: GridData) -> pd.DataFrame:
    """One row per run of the dynamic strategy: algo, remedy label, seed, the onsets,
    training success, last evaluation's reach and success, collapse, health."""
    frame = run_frame(data, run_metrics(data))
    frame = frame.assign(remedy=remedy_labels(data, frame).to_numpy())
    health = data.runs.set_index("run_id")["health"]
    frame["unhealthy"] = [health.get(r, "") == "unhealthy" for r in frame["run_id"]]
    frame["collapsed"] = frame["conv_status"] == "collapsed"
    return frame[frame["strategy"] == "dynamic"]


def _majority(flags: pd.Series) -> str:
    """``all``/``most``/``some``/``none`` of the runs (for the agreement rule)."""
    k, n = int(flags.sum()), len(flags)
    return "none" if k == 0 else "all" if k == n else "most" if 2 * k > n else "some"


def _outcomes(grp: pd.DataFrame) -> dict[str, str]:
    """The qualitative outcomes two arms must share to agree."""
    return {"saturation": f"{int(grp['saturation'].notna().sum())}/{len(grp)}",
            "q_over_cap": f"{int(grp['q_over_cap'].notna().sum())}/{len(grp)}",
            "reach": verdict(float(grp["eval_reached_last_pct"].mean())),
            "success": verdict(float(grp["eval_success_last_pct"].mean())),
            "collapsed": _majority(grp["collapsed"]),
            "unhealthy": _majority(grp["unhealthy"])}


def _cells(grp: pd.DataFrame) -> dict[str, str]:
    def mean(col: str, digits: int = 1) -> str:
        v = grp[col].to_numpy(dtype=float)
        return fmt_ci(*mean_ci(v), digits=digits) if np.isfinite(v).any() else "n/a"

    return {"Saturation (episode)": onset_cell(grp["saturation"].to_numpy(float), 0)[2],
            "Q > cap (episode)": onset_cell(grp["q_over_cap"].to_numpy(float), 0)[2],
            "Training success %": mean("success_pct"),
            "Greedy reached % (last eval)": mean("eval_reached_last_pct"),
            "Greedy success % (last eval)": mean("eval_success_last_pct"),
            "Collapsed": f"{int(grp['collapsed'].sum())}/{len(grp)}",
            "Unhealthy": f"{int(grp['unhealthy'].sum())}/{len(grp)}"}


def compare(frames: dict[str, pd.DataFrame]) -> tuple[Table, bool]:
    """The side-by-side table (rows algorithm × remedy × arm) and whether every row
    agrees. Only the (algorithm, remedy, seed) present in both arms are compared."""
    data_rows, disp_rows, agree_all = [], [], True
    for remedy in REMEDIES:
        for algo in ALGOS:
            groups = {arm: f[(f["algo"] == algo) & (f["remedy"] == remedy)]
                      for arm, f in frames.items()}
            seeds = set.intersection(*(set(g["seed"]) for g in groups.values()))
            if not seeds:
                continue
            groups = {arm: g[g["seed"].isin(seeds)] for arm, g in groups.items()}
            outcomes = {arm: _outcomes(g) for arm, g in groups.items()}
            differ = [k for k in outcomes[ARMS[0]] if outcomes[ARMS[0]][k] !=
                      outcomes[ARMS[1]][k]]
            agree_all &= not differ
            for arm in ARMS:
                grp = groups[arm]
                disp_rows.append({"Algorithm": algo.upper(), "Remedy": remedy, "Arm": arm,
                                  "Seeds": str(len(grp)), **_cells(grp),
                                  "Arms agree": ("yes" if not differ else
                                                 "no: " + ", ".join(differ))})
                data_rows.append({"algo": algo, "remedy": remedy, "arm": arm,
                                  "seeds": len(grp), **outcomes[arm],
                                  "agree": not differ,
                                  **{c: float(grp[c].mean()) for c in (
                                      "saturation", "q_over_cap", "success_pct",
                                      "eval_reached_last_pct", "eval_success_last_pct")}})
    caption = ("The kinematic arm against the dynamic one: Table 4's dynamic configurations "
               "(reward all) with no remedy and with LayerNorm + TD3+BC, same seeds, standard "
               "profile; onsets mean [95 % CI] over the runs where they happened (k/n), "
               "rates mean [95 % CI] over seeds. Arms agree: the same saturation and Q > cap "
               "counts, reach and success verdicts (mean greedy reach / success of the last "
               "evaluation >= 50 %), and collapsed / unhealthy in all, most, some or none of "
               "the seeds alike")
    table = Table("arm_compare", caption, pd.DataFrame(data_rows), pd.DataFrame(disp_rows))
    return table, agree_all


def main(argv: list[str] | None = None) -> int:
    """Write ``arm_compare.{md,csv,tex}`` to ``--out``; exit 0 (1 when an arm has no run)."""
    from harness.contract import resolve_tracking_uri

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--dynamic", default="remedies")
    parser.add_argument("--kinematic", default="arm_kinematic")
    parser.add_argument("--out", type=Path, default=Path("reports/reference/arm_kinematic"))
    args = parser.parse_args(argv)
    uri = resolve_tracking_uri()
    frames = {}
    for arm, experiment in zip(ARMS, (args.dynamic, args.kinematic), strict=True):
        data = fetch_grid(experiment, uri, args.out / ".cache")
        if data.used.empty:
            print(f"error: experiment {experiment}: no FINISHED run in {uri}", file=sys.stderr)
            return 1
        frames[arm] = arm_frame(data)
    table, agree = compare(frames)
    args.out.mkdir(parents=True, exist_ok=True)
    write_table(table, args.out)
    rows = table.data
    print(f"{len(rows) // 2} rows compared; arms agree on "
          f"{int(rows['agree'].sum()) // 2} of them: "
          f"{'the arms agree' if agree else 'the arms disagree'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
