"""Projects the wall time of the `paper` profile from measured per-step costs.

For each algorithm, times the real training loop at the paper's network and batch
(width 256, batch 256, one update per step, one thread) over a few hundred steps, then
projects one run (5000 episodes × 300 steps = 1.5 M steps) and the paper grid (12
configurations × 5 seeds = 60 runs; 20 of each algorithm) on ``--workers`` parallel
workers of this machine, beside the paper's ~18 hours per run.

    .venv/bin/python benchmarks/paper_cost.py [--steps 300] [--workers 2] [--device cpu]

Last line: ``paper_cost: grid_hours=<h>``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from train_throughput import ours  # noqa: E402

from harness.config import ALGOS, make_config  # noqa: E402

PAPER_HOURS_PER_RUN = 18.0  # paper §5.1, 8-core i7 + RTX 3060, CoppeliaSim


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--device", default="cpu")
    args = parser.parse_args()
    torch.set_num_threads(1)
    paper = make_config("sac", "paper")
    steps_per_run = paper.episodes * paper.max_steps
    runs_per_algo = 4 * 5  # 4 configurations of each algorithm per seed, 5 seeds
    total_h = 0.0
    print(f"device {args.device}; {steps_per_run:,} steps per run; paper: "
          f"~{PAPER_HOURS_PER_RUN:.0f} h per run")
    for algo in ALGOS:
        rate, _, _ = ours(algo, args.steps, seed=0, strategy="dynamic", device=args.device)
        hours = steps_per_run / rate / 3600
        total_h += hours * runs_per_algo
        print(f"{algo}: {rate:.1f} steps/s -> {hours:.1f} h per run "
              f"({hours / PAPER_HOURS_PER_RUN:.2f} x the paper's)")
    grid_h = total_h / args.workers
    print(f"paper grid (60 runs): {total_h:.0f} run-hours; on {args.workers} workers "
          f"{grid_h:.0f} h ({grid_h / 24:.1f} days)")
    print(f"paper_cost: grid_hours={grid_h:.1f}")


if __name__ == "__main__":
    main()
