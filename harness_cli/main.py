"""``harness`` command line: run one configuration, a grid, the report, or the MLflow UI."""

from __future__ import annotations

import argparse
import os
import sys

from harness_cli import archive, evaluate, fields, grid, plot, replay, report, run, ui
from harness_cli.common import ENVIRONMENT, Help, Parser, Refused, fail


def _parser() -> argparse.ArgumentParser:
    parser = Parser(prog="harness", description=__doc__, formatter_class=Help,
                    epilog=ENVIRONMENT)
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=Parser,
                                metavar="COMMAND", help="one of:")
    # One line per command module, in the order `harness --help` lists them.
    run.register(sub)
    grid.register(sub)
    report.register(sub)
    plot.register(sub)
    archive.register(sub)  # export, import
    ui.register(sub)
    replay.register(sub)
    evaluate.register(sub)
    fields.register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``harness`` console script."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse printed its one-line error (or the help)
        return int(exc.code or 0)
    try:
        return args.func(args)
    except Refused as exc:
        return fail(str(exc))
    except BrokenPipeError:  # the reader left (harness fields | head): no traceback
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # nor at the interpreter's last flush
        return 1


if __name__ == "__main__":
    sys.exit(main())
