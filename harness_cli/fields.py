"""``harness fields``: the run-config fields, their defaults and meaning."""

from __future__ import annotations

import argparse
from typing import Any

from harness.config import PROFILES
from harness_cli.common import add_command, epilog, fail, profiles_text


def cmd_fields(args: argparse.Namespace) -> int:
    """Print every RunConfig field with its default (or the profile's value)."""
    from harness.config import RunConfig

    if args.profile is not None and args.profile not in PROFILES:
        return fail(f"--profile: unknown profile {args.profile!r}")
    budget = PROFILES.get(args.profile or "", {})
    for name, info in RunConfig.model_fields.items():
        default = budget.get(name, "(required)" if info.is_required() else info.default)
        print(f"{name} = {default!r}\n    {info.description or ''}")
    return 0


def register(sub: Any) -> None:
    """Add ``fields`` to the ``harness`` parser's subcommands."""
    fields = add_command(sub, "fields",
                         "list the run-config fields (for --set and grid overrides)",
                         "List every RunConfig field with its default and what it means "
                         "(harness/config.py); with --profile, the profile's value where it "
                         "sets one.", profiles_text() + "\n\n" + epilog("  0  listed"))
    fields.add_argument("--profile", choices=sorted(PROFILES),
                        help="show this profile's values (default: the paper's, Table 3)")
    fields.set_defaults(func=cmd_fields)
