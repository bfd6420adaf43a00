"""What every command shares: the one-line error, the store a reading command needs, the
help formatter and parser, the epilogs (exit statuses, environment variables) and a
progress bar of runs."""

from __future__ import annotations

import argparse
import sys
import textwrap
from typing import Any

from harness.config import PROFILES

_MESSAGE_MAX = 300  # an error line is never longer (hostile input is quoted short)

ENVIRONMENT = """environment:
  HARNESS_HOME          local state: mlflow.db, checkpoints, claims (default: ./runs
                        of the current directory)
  MLFLOW_TRACKING_URI   the MLflow store (default sqlite:///$HARNESS_HOME/mlflow.db)"""
EXIT_ARGS = "  2  invalid arguments, grid or store (nothing was changed)"


def fail(message: str, status: int = 2) -> int:
    """Print ``error: <message>`` as one line of at most 300 characters; return ``status``
    (2: refused before anything was done)."""
    line = " ".join(message.split())
    if len(line) > _MESSAGE_MAX:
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


def existing_store(then: str) -> str:
    """The tracking URI when its store exists, else :class:`Refused` with ``no MLflow
    store at <uri>: <then>``: a command that only reads must not create an empty store."""
    from harness.contract import resolve_tracking_uri
    from harness.store.client import store_exists

    uri = resolve_tracking_uri()
    if not store_exists(uri):
        raise Refused(f"no MLflow store at {uri}: {then}")
    return uri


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


class RunBar:
    """A progress bar of runs that appears with the first run (an error prints alone)."""

    def __init__(self, desc: str, disabled: bool) -> None:
        self.desc, self.disabled, self.bar = desc, disabled, None

    def tick(self, _name: str) -> None:
        """One more run done (the bar appears at the first)."""
        if self.bar is None:
            from tqdm import tqdm

            self.bar = tqdm(desc=self.desc, unit="run", file=sys.stderr,
                            disable=self.disabled)
        self.bar.update()

    def close(self) -> None:
        """Close the bar, if it appeared."""
        if self.bar is not None:
            self.bar.close()
