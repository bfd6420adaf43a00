"""``harness run``: train one configuration (a profile's budget plus overrides)."""

from __future__ import annotations

import argparse
import shlex
import sys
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
from harness.contract import ECHO_MAX, check_experiment_name, short
from harness_cli.common import (
    DEFAULT_PROFILE,
    add_command,
    epilog,
    fail,
    profiles_text,
    quiet_pybullet,
    storage_failure,
)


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


def cmd_run(args: argparse.Namespace) -> int:
    """Validate, then train one configuration; exit 0 when it FINISHED, 1 otherwise."""
    # Everything is validated before torch, MLflow or the store are touched (exit 2).
    try:
        check_experiment_name(args.experiment)
        overrides = _overrides(args.set)
        own = sorted(set(overrides) & {"algo", "profile", "strategy", "reward", "seed"})
        if own:
            return fail(f"--set {own[0]}: use --{own[0]} for this field")
        for name in ("episodes", "max_steps", "device"):
            if getattr(args, name) is not None:
                overrides[name] = getattr(args, name)
        config = make_config(args.algo, args.profile, strategy=args.strategy,
                             reward=args.reward, seed=args.seed, **overrides)
        check_device(config.device)
    except ValidationError as exc:
        return fail(error_line(exc))
    except ValueError as exc:
        return fail(str(exc))
    quiet_pybullet()
    from tqdm import tqdm

    from harness.training.runner import train

    command = shlex.join(["harness", *sys.argv[1:]]) if args.command is None else args.command
    bar = tqdm(total=config.episodes, desc=config.run_name, unit="ep", disable=args.quiet)

    def progress(episode: int, row: dict[str, float]) -> None:
        bar.n = episode
        bar.set_postfix(ret=f"{row['return']:.1f}", reached=f"{row['reached']:.0f}", refresh=False)
        bar.refresh()

    try:
        result = train(config, experiment=args.experiment, command=command, on_episode=progress)
    except ValueError as exc:
        return fail(str(exc))
    except Exception as exc:  # a store that cannot be written: one line, exit 1
        full = storage_failure(exc)
        if full is None:
            raise
        bar.close()  # before the error line
        return _stored_nothing_more(args.experiment, full)
    finally:
        bar.close()
    note = " (already finished: nothing to do)" if result.skipped else ""
    print(f"{config.run_name}: {result.status}{note} run_id={result.run_id} "
          f"wall={result.wall_s:.1f}s" + (f" reason={result.reason}" if result.reason else ""))
    if result.status == "FINISHED":
        return 0
    from harness.store.storage import reason_line

    full = reason_line(result.reason or "")  # the run ended, the store refused a write
    return 1 if full is None else fail(full, 1)


def _stored_nothing_more(experiment: str, full: str) -> int:
    """The store refused a write: this process's run, if it is still RUNNING, is ended
    KILLED where the store can take it (else the next start marks it); one line, exit 1."""
    from harness.store.runs import end_own_runs

    end_own_runs(experiment, f"{full}; a rerun resumes it")
    return fail(full, 1)


def register(sub: Any) -> None:
    """Add ``run`` to the ``harness`` parser's subcommands."""
    run = add_command(sub, "run", "train one configuration",
                      "Train one configuration (a profile's budget plus overrides), tracked "
                      "in MLflow; a configuration already FINISHED there is not trained "
                      "again.",
                      profiles_text() + "\n\n" + epilog("  0  the run FINISHED",
                                                         "  1  it FAILED or was KILLED, or "
                                                         "the store cannot be written"))
    run.add_argument("--algo", required=True, choices=ALGOS, help="DRL algorithm (required)")
    run.add_argument("--strategy", default="dynamic", choices=STRATEGIES,
                     help="action selection: the guided blend (dynamic) or the learner "
                     "with noise alone (random)")
    run.add_argument("--reward", default="all", choices=REWARD_SUBSETS,
                     help="reward subset of Eq. 6 (Table 5)")
    run.add_argument("--seed", type=int, default=0,
                     help="fixes env, networks and exploration; 0 to 2**32 - 1")
    run.add_argument("--profile", default=DEFAULT_PROFILE, choices=sorted(PROFILES),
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
    run.set_defaults(func=cmd_run)
