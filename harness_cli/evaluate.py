"""``harness evaluate GRID|RUN``: re-score finished runs from their saved actors.

Plays a run's final (or best) actor greedily on its final-evaluation scenarios, beside
the guide alone and the arm at rest, and records the result on the run
(``harness.training.rescore``, docs/training.md). With the defaults the numbers are the
run's own ``final_eval/*``: a run imported from an export re-scores to what it scored
where it was trained.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path
from typing import Any

from harness_cli.common import add_command, epilog, existing_store, fail, quiet_pybullet
from harness_cli.replay import _positive, _seed

_SHOWN = ("reached_rate", "success_rate", "return", "closest_cm")


def register(sub: Any) -> None:
    """Add ``evaluate`` to the ``harness`` subcommands (``sub``: their action)."""
    cmd = add_command(
        sub, "evaluate", "re-score finished runs from their saved actors",
        "Play the actor a finished run saved (policy_final.pt, or policy_best.pt) greedily "
        "on N final-evaluation scenarios of a seed (default: the run's own seed and its "
        "final_eval_episodes, i.e. exactly its own final evaluation), with the env's guide "
        "alone and the arm at rest on the same scenarios, and record the result on the "
        "run: the per-episode table as evaluate/<policy>-s<seed>-n<N>.parquet (and .csv) "
        "and its means as metrics evaluate/<policy>-s<seed>-n<N>/<who>_<stat> (who: the "
        "policy, guide, rest; stat: reached_rate, success_rate, return, closest_cm). "
        "GRID (a grid file) re-scores every FINISHED run of its experiment; RUN one run.",
        epilog("  0  every run re-scored", "  1  some run had no saved actor (the others "
               "were re-scored)"))
    cmd.add_argument("target", metavar="GRID|RUN",
                     help="a grid file (every FINISHED run of its experiment), or an MLflow "
                     "run id or a prefix of it of 8 characters or more, a run name or a "
                     "config-hash prefix")
    cmd.add_argument("--policy", choices=("final", "best"), default="final",
                     help="the actor at the run's last episode, or at its best periodic "
                     "evaluation")
    cmd.add_argument("--episodes", type=_positive, default=None, metavar="N",
                     help="scenarios to play (default: the run's final_eval_episodes, or "
                     "50 where it has none)")
    cmd.add_argument("--scenarios", type=_seed, default=None, metavar="SEED",
                     help="play the final-evaluation scenarios of this seed (default: the "
                     "run's own seed)")
    cmd.add_argument("--experiment", default=None, metavar="NAME",
                     help="look RUN up in this experiment only (default: every experiment)")
    cmd.add_argument("--dry", action="store_true",
                     help="print the numbers without recording them on the runs")
    cmd.set_defaults(func=_cmd_evaluate)


def _cmd_evaluate(args: argparse.Namespace) -> int:
    target = Path(args.target)
    grid = None
    if target.suffix in (".yaml", ".yml"):
        from harness.grids.grid import GridError, load_grid

        try:
            grid = load_grid(target)
        except (GridError, OSError) as exc:
            return fail(str(exc))
    uri = existing_store("nothing to evaluate")
    # The store asked before MLflow and torch are imported: a refusal takes no seconds.
    from harness_cli.lookup import finished_runs, resolve_run

    ref = args.target
    if grid is not None:
        if finished_runs(uri, grid.name) == 0:
            return fail(f"grid {grid.name}: no FINISHED run to evaluate")
    else:
        ref = resolve_run(uri, args.target, args.experiment) or args.target
    quiet_pybullet()
    from harness.store.tracking import client
    from harness.training.policy_io import PolicyError
    from harness.training.policy_replay import find_run
    from harness.training.rescore import rescore

    mlflow_client = client(uri)
    try:
        runs = (_finished_runs(mlflow_client, grid.name) if grid is not None
                else [find_run(mlflow_client, ref, args.experiment)])
    except PolicyError as exc:
        return fail(str(exc))
    if not runs:
        return fail(f"grid {grid.name if grid else '?'}: no FINISHED run to evaluate")
    missing = 0
    for run in runs:
        try:
            done = rescore(mlflow_client, run, args.policy, args.episodes, args.scenarios,
                           record=not args.dry)
        except PolicyError as exc:
            print(f"skipped: {exc}")
            missing += 1
            continue
        shown = ", ".join(
            f"{who} " + "/".join(_fmt(done.means.get(f"{who}_{s}")) for s in _SHOWN)
            for who in (args.policy, "guide", "rest"))
        print(f"{done.run_id[:8]} {done.run_name}: {done.label} (reached/success/return/"
              f"closest cm) {shown}" + ("" if args.dry else " — recorded"))
    return 1 if missing else 0


def _finished_runs(mlflow_client: Any, experiment: str) -> list[Any]:
    """The latest FINISHED run of each configuration of ``experiment``."""
    from harness.contract import TAG_CONFIG_HASH, iter_runs
    from harness.store.runs import latest_finished

    exp = mlflow_client.get_experiment_by_name(experiment)
    if exp is None:
        return []
    by_hash: dict[str, list[Any]] = {}
    for run in iter_runs(mlflow_client, exp.experiment_id):
        by_hash.setdefault(run.data.tags.get(TAG_CONFIG_HASH, ""), []).append(run)
    chosen = [latest_finished(runs) for key, runs in sorted(by_hash.items()) if key]
    return [r for r in chosen if r is not None]


def _fmt(value: float | None) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.3g}"
