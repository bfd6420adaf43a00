"""``harness grid``: run an ablation grid (resumable), packed into populations."""

from __future__ import annotations

import argparse
import math
import os
import shlex
import sys
from typing import Any

from harness.contract import GREEDY_GIF
from harness_cli.common import add_command, epilog, fail, storage_failure


def _population(text: str) -> int | str:
    if text == "auto":
        return text
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected a positive integer or auto, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"expected a positive integer or auto, got {text!r}")
    return value


def _hours(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = math.nan
    if not (math.isfinite(value) and 0 < value <= 24 * 365):
        raise argparse.ArgumentTypeError(f"expected a number of hours > 0, got {text!r}")
    return value


def cmd_grid(args: argparse.Namespace) -> int:
    """Check the arguments, load the grid and its selection (once), then run it (the
    launcher's exit status)."""
    from harness.grids.grid import GridError
    from harness.grids.request import prepare

    try:  # a bad grid is refused before the launcher (torch, MLflow, Ray) is imported
        request = prepare(args.file, studies=args.study, where=args.where,
                          workers=args.workers, backend=args.backend,
                          population=args.population, stale_after_s=args.stale_after,
                          ray_address=args.ray_address, dry_run=args.dry_run,
                          export=args.export,
                          export_left_out=[GREEDY_GIF] if args.no_gif else [],
                          max_hours=args.max_hours)
    except GridError as exc:
        return fail(str(exc))
    if args.no_gif and not args.export:
        return fail("--no-gif: only with --export DIR (it says what the export leaves out)")
    from harness.grids.launch import launch
    from harness_cli.ui import print_grid_link

    if args.state_uri:  # the launcher and its workers read it from the environment
        os.environ["HARNESS_STATE_URI"] = args.state_uri
    command = args.command or shlex.join(["harness", *sys.argv[1:]])
    started = []  # the UI link, printed once the refusals are past and again at the end

    def on_start() -> None:
        started.append(True)
        print_grid_link(request.grid, args.file, create=True)

    try:
        return launch(request, command=command, progress=not args.no_progress,
                      on_start=on_start)
    except Exception as exc:  # a store the launcher did not expect to refuse a write
        full = storage_failure(exc)
        if full is None:
            raise
        return fail(full, 1)
    finally:
        if started:
            print_grid_link(request.grid, args.file, create=False)


def register(sub: Any) -> None:
    """Add ``grid`` to the ``harness`` parser's subcommands."""
    grid = add_command(sub, "grid", "run an ablation grid (resumable)",
                       "Train every run of a grid YAML not FINISHED in the store, packed "
                       "into populations on a local process pool or Ray, under one MLflow "
                       "grid run; a rerun resumes what was stopped (docs/grids.md).",
                       epilog("  0  every run of the grid (of the selection) is FINISHED",
                              "  1  a run failed or was killed, the grid was stopped "
                              "(SIGTERM/SIGINT),\n     or a run is still running elsewhere"))
    grid.add_argument("file", metavar="FILE", help="grid YAML, e.g. ablations/quick.yaml")
    grid.add_argument("--workers", type=int, default=None,
                      help="processes in parallel (default: CPU count; on Ray: the "
                      "cluster's); at most twice the CPU count (on Ray: 1024)")
    grid.add_argument("--population", type=_population, default="auto", metavar="K|auto",
                      help="runs trained together per process (default auto: chosen for "
                      "the workers by the cost model in docs/populations.md)")
    grid.add_argument("--max-hours", type=_hours, default=None, metavar="H",
                      help="pack no population the cost model estimates longer than H "
                      "hours (× the machine factor, as --dry-run prints), so each can "
                      "finish and be exported inside one sitting (default: no bound)")
    grid.add_argument("--study", action="append", default=[], metavar="NAME",
                      help="run only the runs of this study of the grid (repeatable; the "
                      "same runs and hashes as in the whole grid)")
    grid.add_argument("--where", action="append", default=[], metavar="AXIS=VALUE",
                      help="run only the runs with this value on an axis of the grid "
                      "(repeatable: one axis's values are alternatives, several axes must "
                      "all hold; e.g. --where algo=sac --where seed=0)")
    grid.add_argument("--backend", choices=("local", "ray"), default="local",
                      help="local: a process pool on this machine; ray: tasks on a Ray "
                      "cluster (--ray-address)")
    grid.add_argument("--ray-address", default=None,
                      help="Ray cluster address (e.g. auto, ray://host:10001); default local Ray")
    grid.add_argument("--state-uri", default=None, metavar="URI",
                      help="where checkpoints go: a folder or fsspec URI every node reaches "
                      "(e.g. s3://bucket/harness; default $HARNESS_STATE_URI, else "
                      "$HARNESS_HOME; docs/cluster.md)")
    grid.add_argument("--dry-run", action="store_true",
                      help="list what would run (and in which population), the estimated "
                      "time per study and the committed export's runs; change nothing")
    grid.add_argument("--stale-after", type=float, default=120.0, metavar="SECONDS",
                      help="a RUNNING run of another host is an orphan after this heartbeat "
                      "age; at least 30, the heartbeat interval")
    grid.add_argument("--no-progress", action="store_true",
                      help="no progress (a bar on a terminal, else a line every 15 s)")
    grid.add_argument("--export", metavar="DIR", default=None,
                      help="after each population, add its FINISHED runs to the export DIR "
                      "(as harness export does; docs/sharing.md)")
    grid.add_argument("--no-gif", action="store_true",
                      help="with --export: leave the greedy episode GIFs out")
    grid.add_argument("--command", help=argparse.SUPPRESS)
    grid.set_defaults(func=cmd_grid)
