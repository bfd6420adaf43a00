"""``harness export`` and ``harness import``: a grid's FINISHED runs to a folder and back
(docs/sharing.md)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any

from harness.contract import GREEDY_GIF
from harness_cli.common import RunBar, add_command, epilog, existing_store, fail

PROGRESS_HELP = "no progress (a bar on a terminal, else a line every 15 s)"


def cmd_export(args: argparse.Namespace) -> int:
    """Write the FINISHED run of each of the grid's configurations to ``--out``."""
    from harness.grids.grid import GridError, expand, load_grid

    try:
        grid = load_grid(args.file)
    except GridError as exc:
        return fail(str(exc))
    uri = existing_store("nothing to export")
    from harness_cli.lookup import finished_runs

    out = Path(args.out)
    if not out.exists() and finished_runs(uri, grid.name) == 0:  # before MLflow loads
        return fail(f"experiment {grid.name!r}: no FINISHED run of the grid in {uri}")
    from harness.store.archive import ArchiveError, export_runs, source_line

    specs = expand(grid)
    bar = RunBar(f"export {grid.name}", args.no_progress,
                 total=len({s.config_hash for s in specs}))
    try:
        outcome = export_runs(grid.name, out, [s.config_hash for s in specs], uri,
                              source=source_line(uri),
                              on_run=bar.tick,
                              left_out=[GREEDY_GIF] if args.no_gif else [])
    except ArchiveError as exc:
        return fail(str(exc))
    finally:
        bar.close()
    held = len({s.config_hash for s in specs} & {*outcome.done, *outcome.kept})
    print(f"export {args.out}: {len(outcome.done)} run(s) written, {len(outcome.kept)} "
          f"there already; {held} of the grid's {len(specs)} configurations")
    return 0


def cmd_import(args: argparse.Namespace) -> int:
    """Verify an export and create its runs in the store."""
    # The manifest (format, own checksum, schema) before pandas, MLflow or torch load.
    from harness.store.manifest import ArchiveError, read_manifest

    try:
        manifest = read_manifest(Path(args.folder),
                                 warn=lambda line: print(line, file=sys.stderr))
    except ArchiveError as exc:
        return fail(str(exc))
    from harness.contract import resolve_tracking_uri
    from harness.store.archive import import_runs

    bar = RunBar(f"import {args.folder}", args.no_progress, total=len(manifest.runs))
    try:
        outcome = import_runs(Path(args.folder), resolve_tracking_uri(), on_run=bar.tick)
    except ArchiveError as exc:
        return fail(str(exc))
    finally:
        bar.close()
    print(f"import {args.folder}: {len(outcome.done)} run(s) created, {len(outcome.kept)} "
          "left as they were (FINISHED or RUNNING in the store, or claimed by a grid)")
    return 0


def register(sub: Any) -> None:
    """Add ``export`` and ``import`` to the ``harness`` parser's subcommands."""
    export = add_command(sub, "export", "copy a grid's FINISHED runs into a folder",
                         "Write the FINISHED run the report reads (the latest to end) of "
                         "each of the grid's configurations to FOLDER (docs/sharing.md); "
                         "runs FOLDER holds already are kept.", epilog("  0  exported"),
                         fill=False)
    export.add_argument("file", metavar="FILE", help="grid YAML (its name is the experiment)")
    export.add_argument("--out", required=True, metavar="FOLDER", help="export folder")
    export.add_argument("--no-gif", action="store_true",
                        help=f"leave each run's {GREEDY_GIF} out (the report does not read it)")
    export.add_argument("--no-progress", action="store_true", help=PROGRESS_HELP)
    export.set_defaults(func=cmd_export)

    imp = add_command(sub, "import", "add an export's runs to the store",
                      "Verify an export (checksums, config hashes) and create its runs in "
                      "the store, skipping configurations FINISHED or RUNNING there or "
                      "claimed by a grid (docs/sharing.md).", epilog("  0  imported"),
                      fill=False)
    imp.add_argument("folder", metavar="FOLDER", help="a folder written by harness export")
    imp.add_argument("--no-progress", action="store_true", help=PROGRESS_HELP)
    imp.set_defaults(func=cmd_import)
