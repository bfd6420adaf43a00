"""``harness fields``: the run-config fields, their defaults and meaning."""

from __future__ import annotations

import argparse
from typing import Any

from harness.config import PROFILES
from harness_cli.common import DEFAULT_PROFILE, add_command, epilog, fail, profiles_text


def cmd_fields(args: argparse.Namespace) -> int:
    """Print which profile the values are of, then every RunConfig field with its value
    there (the profile's where it sets one, else the field's default: the paper's)."""
    from harness.config import RunConfig

    if args.profile not in PROFILES:
        return fail(f"--profile: unknown profile {args.profile!r}")
    budget = {**PROFILES[args.profile], "profile": args.profile}
    which = ("harness run's default" if args.profile == DEFAULT_PROFILE
             else f"harness run --profile {args.profile}")
    print(f"# profile {args.profile} ({which}; --profile NAME for another): its budget, "
          "the other fields at their defaults (the paper's, Table 3)")
    for name, info in RunConfig.model_fields.items():
        default = budget.get(name, "(required)" if info.is_required() else info.default)
        print(f"{name} = {default!r}\n    {info.description or ''}")
    return 0


def register(sub: Any) -> None:
    """Add ``fields`` to the ``harness`` parser's subcommands."""
    fields = add_command(sub, "fields",
                         "list the run-config fields (for --set and grid overrides)",
                         "List every RunConfig field with its value in a profile (the "
                         "profile's where it sets one, else the field's default) and what "
                         "it means (harness/config.py); the first line names the profile.",
                         profiles_text() + "\n\n" + epilog("  0  listed"))
    fields.add_argument("--profile", choices=sorted(PROFILES), default=DEFAULT_PROFILE,
                        help="show this profile's values (default: quick, as harness run)")
    fields.set_defaults(func=cmd_fields)
