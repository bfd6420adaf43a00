"""The acting forward of a population per frame: one row per member (today) against the
16 copies of each member's row the loop used before ``harness.training.ensemble.memberwise``.

Both are timed side by side in one process (interleaved, medians of ``--repeats``) on
the same learner, for K members at width ``--hidden``; one torch thread.

    .venv/bin/python benchmarks/acting_rows.py [--k 6] [--hidden 64] [--frames 2000]

Last line: ``acting_rows: speedup=<16 rows / 1 row>``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch

from harness.config import make_config
from harness.training.algos import LEARNERS
from harness.training.ensemble import member_generators


def _time(learner: object, obs: torch.Tensor, noise: torch.Tensor, rows: int,
          frames: int) -> float:
    shape = (obs.shape[0], rows, -1)
    with torch.no_grad():
        t0 = time.perf_counter()
        for _ in range(frames):
            learner.explore(obs.unsqueeze(1).expand(shape), noise.unsqueeze(1).expand(shape))
        return (time.perf_counter() - t0) / frames


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, default=6)
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--frames", type=int, default=2000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    for algo in ("ddpg", "td3", "sac"):
        configs = [make_config(algo, "quick", seed=s, hidden=args.hidden) for s in range(args.k)]
        learner = LEARNERS[algo](configs, 12, 6, "cpu", member_generators(range(args.k), "cpu"))
        obs, noise = torch.randn(args.k, 12), torch.randn(args.k, learner.explore_noise_dim)
        one, sixteen = [], []
        for _ in range(args.repeats):
            one.append(_time(learner, obs, noise, 1, args.frames))
            sixteen.append(_time(learner, obs, noise, 16, args.frames))
        a, b = statistics.median(one), statistics.median(sixteen)
        print(f"{algo}: K={args.k} width={args.hidden}: 1 row {a * 1e6:.1f} µs/frame, "
              f"16 rows {b * 1e6:.1f} µs/frame, ratio {b / a:.2f}")
    print(f"acting_rows: speedup={b / a:.2f}")


if __name__ == "__main__":
    main()
