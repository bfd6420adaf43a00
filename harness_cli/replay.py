"""``harness replay RUN``: play a run's saved policy greedily (rl-baselines3-zoo's ``enjoy``).

Loads ``policy_final.pt`` (or ``policy_best.pt``) of an MLflow run, rebuilds its env
from the run's ``config.yaml`` and plays its evaluation scenarios, printing each
episode and the means (equal to the run's ``eval/*`` for the same scenarios); ``--gif``
writes the first one as a GIF (``harness.training.policy_replay``, docs/training.md).
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path
from typing import Any

from harness_cli.common import add_command, epilog, existing_store, fail, quiet_pybullet

_COLUMNS = ("return", "reached", "collided", "steps", "success")
_MEANS = ("return", "reached_rate", "collided_rate", "steps", "success_rate")  # of replay()
#: where each episode's return came from (the UR5 env's rows only): the terms' sums, cm
_TERMS = ("r_target", "r_obstacle", "r_energy", "r_time", "closest_cm")


def register(sub: Any) -> None:
    """Add ``replay`` to the ``harness`` subcommands (``sub``: their action)."""
    cmd = add_command(
        sub, "replay", "play a run's saved policy (final or best) greedily",
        "Load the actor a run saved (policy_final.pt, or policy_best.pt: the greedy "
        "evaluation with the highest eval/return) from the store, rebuild the run's env "
        "from its config.yaml and play greedy episodes on its evaluation scenarios: each "
        "episode's return, reached, collided, steps and success, then the means, which "
        "equal the run's eval/* at that evaluation for its own seed and eval_episodes; "
        "on the UR5 env then where each return came from: each reward term's sum over "
        "the episode (before the subset and the cap) and the closest the end effector "
        "came to the target, in cm.",
        epilog("  0  played"))
    cmd.add_argument("run", metavar="RUN",
                     help="an MLflow run id or a prefix of it of 8 characters or more (the "
                     "id the report prints), a run name or a config-hash prefix (unique "
                     "in the store, or in --experiment)")
    cmd.add_argument("--policy", choices=("final", "best"), default="final",
                     help="the actor at the run's last episode, or at its best evaluation")
    cmd.add_argument("--episodes", type=_positive, default=None, metavar="N",
                     help="episodes to play (default: the run's eval_episodes, its "
                     "evaluation scenarios)")
    cmd.add_argument("--seed", type=_seed, default=None, metavar="S",
                     help="play the evaluation scenarios of seed S (default: the run's "
                     "seed)")
    cmd.add_argument("--gif", metavar="FILE", default=None,
                     help="also write the first episode as a GIF to FILE (default: none)")
    cmd.add_argument("--experiment", default=None, metavar="NAME",
                     help="look RUN up in this experiment only (default: every experiment)")
    cmd.add_argument("--device", default="cpu",
                     help="where the actor runs: cpu, cuda, cuda:N or auto")
    cmd.set_defaults(func=_cmd_replay)


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = 0
    if not 1 <= value <= 10_000:
        raise argparse.ArgumentTypeError(f"expected an integer from 1 to 10000, got {text!r}")
    return value


def _seed(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        value = -1
    if not 0 <= value < 2**32:
        raise argparse.ArgumentTypeError(f"expected an integer from 0 to 2**32 - 1, "
                                         f"got {text!r}")
    return value


def _cmd_replay(args: argparse.Namespace) -> int:
    from harness.config import check_device
    from harness_cli.lookup import resolve_run

    try:
        device = check_device(args.device)
    except ValueError as exc:
        return fail(str(exc))
    uri = existing_store("nothing to replay")
    # The run looked up before MLflow and torch are imported: a refusal takes no seconds.
    ref = resolve_run(uri, args.run, args.experiment) or args.run
    quiet_pybullet()
    from harness.store.tracking import client
    from harness.training.evaluation import greedy_gif
    from harness.training.policy_io import PolicyError
    from harness.training.policy_replay import find_run, load_policy, replay

    try:
        mlflow_client = client(uri)
        saved = load_policy(mlflow_client, find_run(mlflow_client, ref, args.experiment),
                            args.policy, device=device)
        rows, means = replay(saved, args.episodes, args.seed)
    except PolicyError as exc:
        return fail(str(exc))
    meta, config = saved.meta, saved.config
    print(f"run {saved.run.info.run_id} ({saved.run.info.run_name}), {args.policy} policy: "
          f"{meta.get('algo')} at episode {meta.get('eval_episode')}, eval/return "
          f"{meta.get('eval_return')}; seed {config.seed if args.seed is None else args.seed}"
          f", {len(rows)} episode(s)")
    print("episode " + " ".join(f"{c:>10}" for c in _COLUMNS))
    for e, row in enumerate(rows, 1):
        print(f"{e:7} " + " ".join(f"{_fmt(row[c], c == 'return'):>10}" for c in _COLUMNS))
    print("mean    " + " ".join(f"{_fmt(means[k], True):>10}" for k in _MEANS))
    if rows and all(c in rows[0] for c in _TERMS):
        print("episode " + " ".join(f"{c:>10}" for c in _TERMS))
        for e, row in enumerate(rows, 1):
            print(f"{e:7} " + " ".join(f"{_fmt(row[c], True):>10}" for c in _TERMS))
    if args.gif:
        cfg = config if args.seed is None else config.model_copy(update={"seed": args.seed})
        data = greedy_gif(saved.policy, cfg, 0)
        if data is None:
            print(f"no GIF: {config.env} cannot render here", file=sys.stderr)
        else:
            Path(args.gif).write_bytes(data)
            print(f"GIF written: {args.gif}")
    return 0


def _fmt(value: float, real: bool) -> str:
    """A number of the table: ``-`` for NaN (the env has no such outcome), 4 decimals
    for returns and means, a whole number for an episode's outcome and steps."""
    if math.isnan(value):
        return "-"
    return f"{value:.4f}" if real else str(round(value))
