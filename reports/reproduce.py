"""Does today's code reproduce a committed study? Two exports' runs of the same config
hash compared curve for curve.

A configuration is one config hash (``RunConfig.config_hash``: everything that
determines a run's result), so two exports holding the same hash hold the same
computation, maybe by two versions of the code. For each shared hash this compares the
per-episode ``episodes.parquet`` columns that training computes (return, success,
reached, the losses, the learner diagnostics both recorded) bit for bit and says
``identical`` or the first episode and column that differ, with both values.

    .venv/bin/python -m reports.reproduce exports/remedies exports/sound [--out FILE.md]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from harness.contract import EPISODES_TABLE
from harness.store.manifest import ARTIFACTS_DIR

#: the columns compared (those both runs recorded; a column one version added is skipped)
COMPARED = ("return", "success", "reached", "collided", "d_target", "length", "rate",
            "explore", "loss_actor", "loss_critic", "q_batch", "q_policy", "td_error",
            "grad_actor", "grad_critic", "saturation", "entropy", "r_target", "r_obstacle",
            "r_energy", "r_time")


def _runs(folder: Path) -> dict[str, tuple[str, Path]]:
    manifest = json.loads((folder / "manifest.json").read_text())
    return {e["config_hash"]: (e["run_name"], folder / e["config_hash"] / ARTIFACTS_DIR
                                / EPISODES_TABLE) for e in manifest["runs"]}


def first_difference(a: pd.DataFrame, b: pd.DataFrame) -> str | None:
    """None when the two curves are bit for bit equal on the shared columns, else where
    they first differ (``episode N, column: a vs b``, or the lengths)."""
    if len(a) != len(b):
        return f"{len(a)} against {len(b)} episodes"
    for i in range(len(a)):
        for col in COMPARED:
            if col not in a or col not in b:
                continue
            x, y = float(a[col].iloc[i]), float(b[col].iloc[i])
            if not (x == y or (math.isnan(x) and math.isnan(y))):
                return f"episode {int(a['episode'].iloc[i])}, {col}: {x!r} vs {y!r}"
    return None


def compare(old: Path, new: Path) -> pd.DataFrame:
    """One row per config hash the two exports share: its name, episodes, the verdict."""
    a, b = _runs(old), _runs(new)
    rows = []
    for key in sorted(set(a) & set(b)):
        ea, eb = pd.read_parquet(a[key][1]), pd.read_parquet(b[key][1])
        diff = first_difference(ea, eb)
        shared = [c for c in COMPARED if c in ea and c in eb]
        rows.append({"config_hash": key, "run_name": a[key][0], "episodes": len(eb),
                     "columns": len(shared), "identical": diff is None,
                     "first_difference": diff or ""})
    return pd.DataFrame(rows, columns=["config_hash", "run_name", "episodes", "columns",
                                       "identical", "first_difference"])


def main(argv: list[str] | None = None) -> int:
    """Print (and with ``--out`` write) the comparison; exit 1 when a curve differs."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("old", type=Path)
    parser.add_argument("new", type=Path)
    parser.add_argument("--out", type=Path, default=None)
    args = parser.parse_args(argv)
    table = compare(args.old, args.new)
    if table.empty:
        print(f"error: {args.old} and {args.new} share no config hash", file=sys.stderr)
        return 1
    lines = [f"**{args.new} against {args.old}: {int(table['identical'].sum())} of "
             f"{len(table)} shared configurations reproduce bit for bit**", "",
             "| config hash | run | episodes | columns compared | identical | first difference |",
             "|---|---|---|---|---|---|"]
    lines += [f"| {r.config_hash} | {r.run_name} | {r.episodes} | {r.columns} | "
              f"{'yes' if r.identical else 'no'} | {r.first_difference} |"
              for r in table.itertuples()]
    text = "\n".join(lines) + "\n"
    print(text, end="")
    if args.out is not None:
        args.out.write_text(text)
    return 0 if bool(np.all(table["identical"])) else 1


if __name__ == "__main__":
    raise SystemExit(main())
