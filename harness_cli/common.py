"""What every command shares: the one-line error, the store a reading command needs, the
help formatter and parser, the epilogs (exit statuses, environment variables) and a
progress bar of runs."""

from __future__ import annotations

import argparse
import sys
import textwrap
import time
from pathlib import Path
from typing import Any

from harness.config import PROFILES
from harness.durations import duration

#: the profile of ``harness run`` and ``harness fields`` without ``--profile``
DEFAULT_PROFILE = "quick"
_MESSAGE_MAX = 300  # an error line is never longer (hostile input is quoted short)

ENVIRONMENT = """environment:
  HARNESS_HOME          local state: mlflow.db, checkpoints, claims (default: ./runs
                        of the current directory)
  MLFLOW_TRACKING_URI   the MLflow store (default sqlite:///$HARNESS_HOME/mlflow.db)"""
EXIT_ARGS = "  2  invalid arguments, grid or store (nothing was changed)"


def fail(message: str, status: int = 2, whole: bool = False) -> int:
    """Print ``error: <message>`` as one line of at most 300 characters (``whole``: all
    of it, for a message whose every echo of the input is already cut short, such as a
    list of the values one may give); return ``status`` (2: refused before anything was
    done)."""
    line = " ".join(message.split())
    if len(line) > _MESSAGE_MAX and not whole:
        line = line[:_MESSAGE_MAX - 1] + "…"
    print(f"error: {line}", file=sys.stderr)
    return status


def storage_failure(exc: BaseException) -> str | None:
    """The one line for an error of a store that cannot be written (disk full, read-only:
    the MLflow store, its artifacts, the claims or checkpoints under ``HARNESS_HOME``),
    None for any other error."""
    from harness.contract import harness_home
    from harness.store.storage import storage_error

    full = storage_error(exc, f"{harness_home()} (HARNESS_HOME)")
    return None if full is None else str(full)


class Refused(Exception):
    """A command refused before it did anything: ``harness`` prints the message with
    :func:`fail` (exit status 2)."""


def sqlite_file(uri: str) -> Path | None:
    """The file of a local sqlite store's URI, None for any other store (as
    ``harness.store.client.sqlite_path``, whose module imports MLflow: seconds)."""
    return Path(uri.removeprefix("sqlite:///")) if uri.startswith("sqlite:///") else None


def existing_store(then: str) -> str:
    """The tracking URI when its store exists, else :class:`Refused` with ``no MLflow
    store at <uri>: <then>``: a command that only reads must not create an empty store.
    MLflow is not imported (a refusal stays under a second)."""
    from harness.contract import resolve_tracking_uri

    uri = resolve_tracking_uri()
    db = sqlite_file(uri)
    if db is not None and not db.exists():
        raise Refused(f"no MLflow store at {uri}: {then}")
    return uri


def quiet_pybullet() -> None:
    """Import PyBullet (through ``envs.env``) with the banner it prints on stderr at import
    (``pybullet build time: …``) silenced: a command's output is its own."""
    from harness.config import env_module

    env_module()


def epilog(*statuses: str) -> str:
    """``exit statuses:`` (one ``N  meaning`` line each, then exit 2) and the variables."""
    return "exit statuses:\n" + "\n".join([*statuses, EXIT_ARGS]) + "\n\n" + ENVIRONMENT


def profiles_text() -> str:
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


class Help(argparse.RawDescriptionHelpFormatter):
    """Keeps the epilogs' lines; adds ``(default: X)`` to an option that has a default
    its help does not already state (not for flags, None or suppressed help)."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        if (not any(action.default is x for x in (None, False, argparse.SUPPRESS))
                and action.default != []
                and "default" not in text and action.option_strings):
            text += " (default: %(default)s)"
        return text


class Parser(argparse.ArgumentParser):
    """An argument parser whose errors are one line: ``error: <prog>: <message>`` (exit 2)."""

    def error(self, message: str) -> Any:
        self.exit(2, f"error: {self.prog}: {message}\n")


def add_command(sub: Any, name: str, text: str, description: str, epilog_text: str,
                fill: bool = True) -> argparse.ArgumentParser:
    """A subcommand (``sub``: the ``add_subparsers`` action of the ``harness`` parser)
    whose description is filled to 79 columns, or left to argparse (``fill=False``)."""
    return sub.add_parser(name, help=text,
                          description=textwrap.fill(description, 79) if fill else description,
                          epilog=epilog_text, formatter_class=Help)


PLAIN_EVERY_S = 15.0  # a plain progress line this often (as harness grid's)


class RunBar:
    """The runs done, on stderr, from the first (an error before it prints alone): a tqdm
    bar on a terminal; else (a pipe, a log file) a plain line at the first run, then at
    most every :data:`PLAIN_EVERY_S` seconds (runs done of ``total``, elapsed, ETA) and a
    last one at :meth:`close`, without carriage returns, as ``harness grid`` prints.

    ``total``: at most this many runs (an export's or a grid's; those already there are
    skipped without a tick, so the ETA errs long)."""

    def __init__(self, desc: str, disabled: bool, total: int | None = None,
                 every_s: float = PLAIN_EVERY_S) -> None:
        self.desc, self.disabled, self.total, self.every_s = desc, disabled, total, every_s
        self.bar: Any = None
        self.done, self.t0, self._printed = 0, time.time(), 0.0

    def tick(self, _name: str) -> None:
        """One more run done (the bar appears at the first)."""
        self.done += 1
        if self.disabled:
            return
        if self.bar is None and sys.stderr.isatty():
            from tqdm import tqdm

            self.bar = tqdm(desc=self.desc, unit="run", total=self.total, file=sys.stderr)
        if self.bar is not None:
            self.bar.update()
        elif time.time() - self._printed >= self.every_s:
            self._line()

    def _line(self) -> None:
        self._printed = time.time()
        elapsed = self._printed - self.t0
        if self.total:
            left = max(0, self.total - self.done)
            eta = elapsed / self.done * left if self.done else 0.0
            text = (f"{self.done}/{self.total} runs ({100 * self.done / self.total:.0f}%), "
                    f"elapsed {duration(elapsed)}, ETA {duration(eta)}")
        else:
            text = f"{self.done} runs, elapsed {duration(elapsed)}"
        print(f"{self.desc}: {text}", file=sys.stderr, flush=True)

    def close(self) -> None:
        """Close the bar, or print the last plain line (the runs done in all and the time
        they took), if any run was done."""
        if self.bar is not None:
            self.bar.close()
        elif self.done and not self.disabled:
            print(f"{self.desc}: {self.done} runs in all, in "
                  f"{duration(time.time() - self.t0)}", file=sys.stderr, flush=True)
