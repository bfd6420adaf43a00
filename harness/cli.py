"""``harness`` command line: run one configuration, a grid, the report, or the MLflow UI."""

from __future__ import annotations

import argparse
import os
import shlex
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

from pydantic import ValidationError

from harness import strict_yaml
from harness.config import (
    ALGOS,
    PROFILES,
    REWARD_SUBSETS,
    STRATEGIES,
    check_device,
    error_line,
    make_config,
)
from harness.contract import ECHO_MAX, GREEDY_GIF, check_experiment_name, short

_MESSAGE_MAX = 300  # an error line is never longer (hostile input is quoted short)


def _fail(message: str) -> int:
    line = " ".join(message.split())
    if len(line) > _MESSAGE_MAX:
        line = line[:_MESSAGE_MAX - 1] + "…"
    print(f"error: {line}", file=sys.stderr)
    return 2


def _overrides(pairs: list[str]) -> dict[str, Any]:
    """``field=value`` pairs; values are read as YAML scalars (``lr=1e-3``, ``gif=false``)."""
    out: dict[str, Any] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--set {short(pair)}: expected FIELD=VALUE")
        try:
            out[key.strip()] = strict_yaml.loads(value)
        except strict_yaml.YamlInputError as exc:
            raise ValueError(f"--set {key.strip()[:ECHO_MAX]}: {exc}") from None
    return out


def _cmd_run(args: argparse.Namespace) -> int:
    # Everything is validated before torch, MLflow or the store are touched (exit 2).
    try:
        check_experiment_name(args.experiment)
        overrides = _overrides(args.set)
        own = sorted(set(overrides) & {"algo", "profile", "strategy", "reward", "seed"})
        if own:
            return _fail(f"--set {own[0]}: use --{own[0]} for this field")
        for name in ("episodes", "max_steps", "device"):
            if getattr(args, name) is not None:
                overrides[name] = getattr(args, name)
        config = make_config(args.algo, args.profile, strategy=args.strategy,
                             reward=args.reward, seed=args.seed, **overrides)
        check_device(config.device)
    except ValidationError as exc:
        return _fail(error_line(exc))
    except ValueError as exc:
        return _fail(str(exc))
    from tqdm import tqdm

    from harness.train import train

    command = shlex.join(["harness", *sys.argv[1:]]) if args.command is None else args.command
    bar = tqdm(total=config.episodes, desc=config.run_name, unit="ep", disable=args.quiet)

    def progress(episode: int, row: dict[str, float]) -> None:
        bar.n = episode
        bar.set_postfix(ret=f"{row['return']:.1f}", reached=f"{row['reached']:.0f}", refresh=False)
        bar.refresh()

    try:
        result = train(config, experiment=args.experiment, command=command, on_episode=progress)
    except ValueError as exc:
        return _fail(str(exc))
    finally:
        bar.close()
    note = " (already finished: nothing to do)" if result.skipped else ""
    print(f"{config.run_name}: {result.status}{note} run_id={result.run_id} "
          f"wall={result.wall_s:.1f}s" + (f" reason={result.reason}" if result.reason else ""))
    return 0 if result.status == "FINISHED" else 1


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


def _cmd_grid(args: argparse.Namespace) -> int:
    from harness.grid import GridError, check_workers, load_grid
    from harness.selection import parse_selection

    try:  # a bad grid is refused before the launcher (torch, MLflow, Ray) is imported
        check_workers(args.workers, args.backend)
        parse_selection(load_grid(args.file), args.study, args.where)
    except GridError as exc:
        return _fail(str(exc))
    if args.no_gif and not args.export:
        return _fail("--no-gif: only with --export DIR (it says what the export leaves out)")
    from harness.launch import run_grid

    command = args.command or shlex.join(["harness", *sys.argv[1:]])
    return run_grid(args.file, workers=args.workers, backend=args.backend,
                    dry_run=args.dry_run, ray_address=args.ray_address,
                    stale_after_s=args.stale_after, command=command,
                    progress=not args.no_progress, population=args.population,
                    studies=args.study or None, where=args.where or None,
                    export=args.export,
                    export_left_out=[GREEDY_GIF] if args.no_gif else [])


def _cmd_report(args: argparse.Namespace) -> int:
    from harness.grid import GridError, load_grid

    try:  # a bad grid is refused before MLflow and the report's modules are imported
        grid = load_grid(args.file)
    except GridError as exc:
        return _fail(str(exc))
    from harness.tracking import attach_report, git_commit, resolve_tracking_uri, store_exists
    from reports.build import make_report
    from reports.completeness import expected_runs, stderr_lines

    out = Path(args.out) if args.out else Path("reports") / grid.name
    uri = resolve_tracking_uri()
    if not store_exists(uri):  # reading must not create an empty store
        return _fail(f"no MLflow store at {uri}: run the grid first (harness grid {args.file})")
    try:
        report = make_report(grid.name, uri, out, commit=git_commit(), profile=grid.profile,
                             exclude_unhealthy=args.exclude_unhealthy,
                             expected=expected_runs(grid),
                             command=shlex.join(["harness", *sys.argv[1:]]))
    except ValueError as exc:
        return _fail(str(exc))
    print("\n".join(stderr_lines(report.completeness)), file=sys.stderr)
    print(f"report written: {report.pdf}")
    try:  # best effort: the report is written whatever MLflow says
        parent = attach_report(grid.name, report.pdf, uri)
    except Exception as exc:  # noqa: BLE001 (any store error: say it, keep the exit code)
        print(f"warning: report not attached to the grid run: {type(exc).__name__}: "
              f"{exc}".splitlines()[0][:300], file=sys.stderr)
    else:
        if parent:
            print(f"report attached to grid run {parent} (report/report.pdf)")
    return report.exit_code  # 3: written but incomplete (docs/report.md)


class _RunBar:
    """A progress bar of runs that appears with the first run (an error prints alone)."""

    def __init__(self, desc: str, disabled: bool) -> None:
        self.desc, self.disabled, self.bar = desc, disabled, None

    def tick(self, _name: str) -> None:
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(desc=self.desc, unit="run", file=sys.stderr,
                            disable=self.disabled)
        self.bar.update()

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def _cmd_export(args: argparse.Namespace) -> int:
    from harness.grid import GridError, expand, load_grid

    try:
        grid = load_grid(args.file)
    except GridError as exc:
        return _fail(str(exc))
    from harness.archive import ArchiveError, export_runs, source_line
    from harness.tracking import resolve_tracking_uri, store_exists

    uri = resolve_tracking_uri()
    if not store_exists(uri):
        return _fail(f"no MLflow store at {uri}: nothing to export")
    specs = expand(grid)
    bar = _RunBar(f"export {grid.name}", args.no_progress)
    try:
        outcome = export_runs(grid.name, Path(args.out), [s.config_hash for s in specs], uri,
                              source=source_line(uri),
                              on_run=bar.tick,
                              left_out=[GREEDY_GIF] if args.no_gif else [])
    except ArchiveError as exc:
        return _fail(str(exc))
    finally:
        bar.close()
    held = len({s.config_hash for s in specs} & {*outcome.done, *outcome.kept})
    print(f"export {args.out}: {len(outcome.done)} run(s) written, {len(outcome.kept)} "
          f"there already; {held} of the grid's {len(specs)} configurations")
    return 0


def _cmd_import(args: argparse.Namespace) -> int:
    # The manifest (format, own checksum, schema) before pandas, MLflow or torch load.
    from harness.export_manifest import ArchiveError, read_manifest

    try:
        read_manifest(Path(args.folder), warn=lambda line: print(line, file=sys.stderr))
    except ArchiveError as exc:
        return _fail(str(exc))
    from harness.archive import import_runs
    from harness.tracking import resolve_tracking_uri

    bar = _RunBar(f"import {args.folder}", args.no_progress)
    try:
        outcome = import_runs(Path(args.folder), resolve_tracking_uri(), on_run=bar.tick)
    except ArchiveError as exc:
        return _fail(str(exc))
    finally:
        bar.close()
    print(f"import {args.folder}: {len(outcome.done)} run(s) created, {len(outcome.kept)} "
          "left as they were (FINISHED or RUNNING in the store, or claimed by a grid)")
    return 0


def _cmd_ui(args: argparse.Namespace) -> int:
    from harness.tracking import resolve_tracking_uri, store_exists, ui_links

    uri = resolve_tracking_uri()
    cmd = [sys.executable, "-m", "mlflow", "ui", "--backend-store-uri", uri,
           "--host", "127.0.0.1", "--port", str(args.port), "--workers", "1"]
    base = f"http://127.0.0.1:{args.port}"
    print(f"MLflow UI on {base} for {uri}", file=sys.stderr)
    if store_exists(uri):  # each experiment's runs table (not MLflow 3's GenAI overview)
        for name, url in ui_links(base, uri):
            print(f"  {name}: {url}", file=sys.stderr)
    # The server (and its workers) in a process group of their own, stopped as a group on
    # SIGTERM/SIGINT: nothing is left listening when `harness ui` ends.
    server = subprocess.Popen(cmd, start_new_session=True)

    def stop(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(signum)

    signal.signal(signal.SIGTERM, stop)
    try:
        return server.wait()
    except KeyboardInterrupt:
        return 0
    finally:
        _stop_group(server)


def _stop_group(proc: subprocess.Popen) -> None:
    """SIGTERM the process group of ``proc``, then SIGKILL whatever is left of it."""
    for sig, grace in ((signal.SIGTERM, 10.0), (signal.SIGKILL, 5.0)):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:  # the group is empty: done
            break
        try:
            proc.wait(timeout=grace)
        except subprocess.TimeoutExpired:
            pass
        time.sleep(0.2)  # the server's workers leave after their master


class _Help(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilogs' lines; adds ``(default: X)`` to an option that has a default
    its help does not already state (not for flags, None or suppressed help)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (not any(action.default is x for x in (None, False, argparse.SUPPRESS))
                and action.default != []
                and "default" not in text and action.option_strings):
            text += " (default: %(default)s)"
        return text


ENVIRONMENT = """environment:
  HARNESS_HOME          local state: mlflow.db, checkpoints, claims (default: ./runs
                        of the current directory)
  MLFLOW_TRACKING_URI   the MLflow store (default sqlite:///$HARNESS_HOME/mlflow.db)"""
EXIT_ARGS = "  2  invalid arguments, grid or store (nothing was changed)"


def _epilog(*statuses: str) -> str:
    """``exit statuses:`` (one ``N  meaning`` line each, then exit 2) and the variables."""
    return "exit statuses:\n" + "\n".join([*statuses, EXIT_ARGS]) + "\n\n" + ENVIRONMENT


def _profiles_text() -> str:
    """Each profile's budget: episodes × steps, width, batch, buffer, evaluations."""
    from harness.config import RunConfig

    lines = ["profiles (docs/profiles.md; any field with --set):"]
    for name in ("smoke", "quick", "standard", "paper"):
        f = {k: PROFILES[name].get(k, RunConfig.model_fields[k].default) for k in (
            "episodes", "max_steps", "hidden", "batch_size", "buffer_size", "eval_every",
            "eval_episodes")}
        lines.append(f"  {name:9} {f['episodes']} episodes x {f['max_steps']} steps, width "
                     f"{f['hidden']}, batch {f['batch_size']}, buffer {f['buffer_size']:,}, "
                     f"eval every {f['eval_every']} ({f['eval_episodes']} episodes)")
    return "\n".join(lines)


def _cmd_fields(args: argparse.Namespace) -> int:
    from harness.config import RunConfig

    if args.profile is not None and args.profile not in PROFILES:
        return _fail(f"--profile: unknown profile {args.profile!r}")
    budget = PROFILES.get(args.profile or "", {})
    for name, info in RunConfig.model_fields.items():
        default = budget.get(name, "(required)" if info.is_required() else info.default)
        print(f"{name} = {default!r}\n    {info.description or ''}")
    return 0


class _Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line: ``error: <prog>: <message>`` (exit 2)."""

    def error(self, message: str) -> Any:
        self.exit(2, f"error: {self.prog}: {message}\n")


def _parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="harness", description=__doc__, formatter_class=_Help,
                     epilog=ENVIRONMENT)
    sub = parser.add_subparsers(dest="cmd", required=True, parser_class=_Parser,
                                metavar="COMMAND", help="one of:")

    def add(name: str, text: str, description: str, epilog: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=text, description=textwrap.fill(description, 79),
                              epilog=epilog, formatter_class=_Help)

    run = add("run", "train one configuration",
              "Train one configuration (a profile's budget plus overrides), tracked in "
              "MLflow; a configuration already FINISHED there is not trained again.",
              _profiles_text() + "\n\n" + _epilog("  0  the run FINISHED",
                                                   "  1  it FAILED or was KILLED"))
    run.add_argument("--algo", required=True, choices=ALGOS, help="DRL algorithm (required)")
    run.add_argument("--strategy", default="dynamic", choices=STRATEGIES,
                     help="action selection: the guided blend (dynamic) or the learner "
                     "with noise alone (random)")
    run.add_argument("--reward", default="all", choices=REWARD_SUBSETS,
                     help="reward subset of Eq. 6 (Table 5)")
    run.add_argument("--seed", type=int, default=0,
                     help="fixes env, networks and exploration; 0 to 2**32 - 1")
    run.add_argument("--profile", default="quick", choices=sorted(PROFILES),
                     help="budget profile (listed below)")
    run.add_argument("--episodes", type=int,
                     help="episodes of training (default: the profile's)")
    run.add_argument("--max-steps", dest="max_steps", type=int,
                     help="steps per episode (default: the profile's)")
    run.add_argument("--device", help="cpu, cuda, cuda:N or auto (default: cpu)")
    run.add_argument("--set", action="append", default=[], metavar="FIELD=VALUE",
                     help="override any run-config field, value read as YAML (repeatable; "
                     "`harness fields` lists the fields, their meaning and defaults)")
    run.add_argument("--experiment", default="adhoc", help="MLflow experiment name")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--command", help=argparse.SUPPRESS)
    run.set_defaults(func=_cmd_run)

    grid = add("grid", "run an ablation grid (resumable)",
               "Train every run of a grid YAML not FINISHED in the store, packed into "
               "populations on a local process pool or Ray, under one MLflow grid run; a "
               "rerun resumes what was stopped (docs/grids.md).",
               _epilog("  0  every run of the grid (of the selection) is FINISHED",
                       "  1  a run failed or was killed, the grid was stopped "
                       "(SIGTERM/SIGINT),\n     or a run is still running elsewhere"))
    grid.add_argument("file", metavar="FILE", help="grid YAML, e.g. ablations/quick.yaml")
    grid.add_argument("--workers", type=int, default=None,
                      help="processes in parallel (default: CPU count; on Ray: the "
                      "cluster's); at most twice the CPU count (on Ray: 1024)")
    grid.add_argument("--population", type=_population, default="auto", metavar="K|auto",
                      help="runs trained together per process (default auto: chosen for "
                      "the workers by the cost model in docs/populations.md)")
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
    grid.add_argument("--dry-run", action="store_true",
                      help="list what would run (and in which population), the estimated "
                      "time per study and the committed export's runs; change nothing")
    grid.add_argument("--stale-after", type=float, default=120.0, metavar="SECONDS",
                      help="a RUNNING run of another host is an orphan after this heartbeat age")
    grid.add_argument("--no-progress", action="store_true",
                      help="no progress (a bar on a terminal, else a line every 15 s)")
    grid.add_argument("--export", metavar="DIR", default=None,
                      help="after each population, add its FINISHED runs to the export DIR "
                      "(as harness export does; docs/sharing.md)")
    grid.add_argument("--no-gif", action="store_true",
                      help="with --export: leave the greedy episode GIFs out")
    grid.add_argument("--command", help=argparse.SUPPRESS)
    grid.set_defaults(func=_cmd_grid)

    from reports import EXIT_CODES  # a constant: imports nothing heavy

    report = sub.add_parser("report", help="rebuild the paper's tables and figures",
                            description="Rebuild the paper's tables, figures, claims and "
                            "report.pdf from the store; name the grid's configurations "
                            "that have no FINISHED run.", formatter_class=_Help,
                            epilog=textwrap.fill(EXIT_CODES, 79) + "\n\n" + ENVIRONMENT)
    report.add_argument("file", help="grid YAML (its name is the MLflow experiment)")
    report.add_argument("--out", help="output folder (default reports/<grid name>)")
    report.add_argument("--exclude-unhealthy", action="store_true",
                        help="rebuild tables and claims without the unhealthy runs "
                        "(docs/health.md)")
    report.set_defaults(func=_cmd_report)

    export = sub.add_parser("export", help="copy a grid's FINISHED runs into a folder",
                            description="Write the FINISHED run the report reads (the "
                            "latest to end) of each of the grid's configurations to FOLDER "
                            "(docs/sharing.md); runs FOLDER holds already are kept.",
                            formatter_class=_Help, epilog=_epilog("  0  exported"))
    export.add_argument("file", metavar="FILE", help="grid YAML (its name is the experiment)")
    export.add_argument("--out", required=True, metavar="FOLDER", help="export folder")
    export.add_argument("--no-gif", action="store_true",
                        help=f"leave each run's {GREEDY_GIF} out (the report does not read it)")
    export.add_argument("--no-progress", action="store_true", help="no progress bar")
    export.set_defaults(func=_cmd_export)

    imp = sub.add_parser("import", help="add an export's runs to the store",
                         description="Verify an export (checksums, config hashes) and "
                         "create its runs in the store, skipping configurations FINISHED "
                         "or RUNNING there or claimed by a grid (docs/sharing.md).",
                         formatter_class=_Help, epilog=_epilog("  0  imported"))
    imp.add_argument("folder", metavar="FOLDER", help="a folder written by harness export")
    imp.add_argument("--no-progress", action="store_true", help="no progress bar")
    imp.set_defaults(func=_cmd_import)

    ui = add("ui", "open the MLflow UI on the project's store (127.0.0.1)",
             "Serve the MLflow UI on 127.0.0.1 for the store and print each experiment's "
             "runs table; Ctrl-C (or SIGTERM) stops the server and its workers.",
             "exit statuses:\n  0  stopped by Ctrl-C or SIGTERM\n  N  the MLflow "
             "server's own exit status\n\n" + ENVIRONMENT)
    ui.add_argument("--port", type=int, default=5000, help="port on 127.0.0.1")
    ui.set_defaults(func=_cmd_ui)

    fields = add("fields", "list the run-config fields (for --set and grid overrides)",
                 "List every RunConfig field with its default and what it means "
                 "(harness/config.py); with --profile, the profile's value where it sets "
                 "one.", _profiles_text() + "\n\n" + _epilog("  0  listed"))
    fields.add_argument("--profile", choices=sorted(PROFILES),
                        help="show this profile's values (default: the paper's, Table 3)")
    fields.set_defaults(func=_cmd_fields)
    return parser


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``harness`` console script."""
    argv = sys.argv[1:] if argv is None else argv
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exc:  # argparse printed its one-line error (or the help)
        return int(exc.code or 0)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
