"""Ours vs stable-baselines3's TD3 and SAC on Pendulum-v1 at the same budget: return and time.

Each run is the validation grid's (``ablations/validation.yaml``: rl-baselines3-zoo's
hyper-parameters, mapped onto both sides as docs/validation.md says) with ``--steps``
env steps (200-step episodes), trained through ``harness.training.runner.train`` — ours by
the :class:`~harness.training.trainer.Trainer`, SB3's by
:class:`~harness.training.peers.PeerTrainer` — into a throw-away MLflow store, so both
sides pay the same env, logging and evaluation costs.
Per algorithm and seed: the final greedy return (the mean over the grid's 10 fixed
evaluation scenarios) and the run's wall time, one thread each, runs alternated, after
one untimed 20-step run of each (imports and first calls).

    .venv/bin/python benchmarks/learner_validation.py [--steps 20000] [--seeds 1]

Last line: ``learner_validation: return_ratio=<ours/SB3> time_ratio=<ours/SB3>``, each
the geometric mean over TD3 and SAC of ours' mean over seeds divided by SB3's (time: CPU
seconds per run, see :func:`measure`; the wall seconds are printed per run). Pendulum's
returns are negative, so a return_ratio below 1 means ours scored better; a time_ratio
below 1 means ours was faster. SB3 is the optional ``peers`` extra
(``pip install -e '.[peers]'``).
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch
from mlflow.tracking import MlflowClient

from harness.config import RunConfig
from harness.grids.grid import expand, load_grid
from harness.training.peers import require_sb3
from harness.training.runner import train

GRID = Path(__file__).resolve().parent.parent / "ablations" / "validation.yaml"
ALGOS = ("td3", "sac")


def validation_config(algo: str, seed: int, steps: int) -> RunConfig:
    """The validation grid's run of ``algo`` (ours or ``sb3-*``) and ``seed``, cut to
    ``steps`` env steps (whole episodes, at least one); evaluated once, at the end."""
    for spec in expand(load_grid(GRID)):
        c = spec.config
        if c.algo == algo and c.seed == seed:
            episodes = max(1, steps // c.max_steps)
            return c.model_copy(update={"episodes": episodes, "eval_every": episodes,
                                        "checkpoint_every": episodes})
    raise ValueError(f"{GRID.name} has no run of {algo} with seed {seed}")


def measure(config: RunConfig) -> tuple[float, float, float]:
    """(final greedy return, wall seconds, CPU seconds) of one run in a throw-away store.

    The CPU seconds (this process's, over the whole ``train`` call) are what the ratio
    uses: one thread per run, they stay meaningful on a machine that others share."""
    old = {k: os.environ.get(k) for k in ("HARNESS_HOME", "MLFLOW_TRACKING_URI")}
    with tempfile.TemporaryDirectory() as home:
        os.environ["HARNESS_HOME"] = home
        os.environ.pop("MLFLOW_TRACKING_URI", None)
        try:
            cpu = time.process_time()
            result = train(config, experiment="bench")
            cpu = time.process_time() - cpu
            uri = f"sqlite:///{Path(home) / 'mlflow.db'}"
            history = MlflowClient(uri).get_metric_history(result.run_id, "eval/return")
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    assert result.status == "FINISHED", result.reason
    return history[-1].value, result.wall_s, cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20_000, help="env steps per run")
    parser.add_argument("--seeds", type=int, default=1, help="seeds per side (0, 1, ...)")
    args = parser.parse_args()
    try:
        require_sb3()  # a missing peer fails now, in one line
    except ValueError as exc:
        print(f"learner_validation: {exc}", file=sys.stderr)
        sys.exit(2)
    torch.set_num_threads(1)
    for name in (*ALGOS, *(f"sb3-{a}" for a in ALGOS)):  # imports and first calls, untimed
        measure(validation_config(name, 0, 1).model_copy(update={"max_steps": 20}))
    ratios: dict[str, tuple[float, float]] = {}
    for algo in ALGOS:
        got: dict[str, list[tuple[float, float, float]]] = {"ours": [], "sb3": []}
        for seed in range(args.seeds):
            order = (("ours", algo), ("sb3", f"sb3-{algo}"))
            for side, name in order if seed % 2 == 0 else order[::-1]:
                ret, wall, cpu = measure(validation_config(name, seed, args.steps))
                got[side].append((ret, wall, cpu))
                print(f"{name:8} seed {seed}: greedy return {ret:8.1f}  wall {wall:6.1f} s  "
                      f"CPU {cpu:6.1f} s", flush=True)
        mean = {s: [statistics.mean(x[i] for x in v) for i in range(3)] for s, v in got.items()}
        ratios[algo] = (mean["ours"][0] / mean["sb3"][0], mean["ours"][2] / mean["sb3"][2])
        print(f"{algo}: ours {mean['ours'][0]:.1f} ({mean['ours'][1]:.1f} s wall, "
              f"{mean['ours'][2]:.1f} s CPU per run), SB3 {mean['sb3'][0]:.1f} "
              f"({mean['sb3'][1]:.1f} s wall, {mean['sb3'][2]:.1f} s CPU)", flush=True)

    def geo(i: int) -> float:
        return math.exp(statistics.mean(math.log(abs(r[i])) for r in ratios.values()))

    detail = ", ".join(f"{a} {r[0]:.2f}/{r[1]:.2f}" for a, r in ratios.items())
    print(f"learner_validation: return_ratio={geo(0):.2f} time_ratio={geo(1):.2f} "
          f"({detail}; {args.steps} steps, {args.seeds} seed(s))")


if __name__ == "__main__":
    main()
