"""One run per process vs populations: the same quick-profile grid, the same cores.

The 12 runs of one algorithm in the quick grid (``--algo``, default SAC: its 4
configurations of Tables 4 and 5 × seeds 0, 1, 2), shortened to ``--episodes`` episodes
of 30 steps, are run twice through ``harness grid``'s own
launcher on ``--workers`` processes: once with ``--population 1`` (every run alone in
its process, the pre-population way) and once with ``--population auto``. Each pass
gets a fresh MLflow store; the passes alternate ``--repeats`` times and the medians are
compared. Wall time includes everything a user waits for (store creation, evaluations,
tables, the processes' start-up).

    .venv/bin/python benchmarks/population.py [--episodes 40] [--workers 2] [--repeats 1]

Last line: ``population: speedup=<alone / populations>``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

from harness.grids.launch import run_grid


def grid(episodes: int, algo: str) -> dict:
    """The quick grid's 12 runs of ``algo``, shortened."""
    return {
        "name": "bench", "profile": "quick",
        "axes": {"algo": [algo], "strategy": ["random", "dynamic"],
                 "reward": ["all", "target_obstacle", "energy_time"], "seed": [0, 1, 2]},
        "studies": {"table4": {"reward": ["all"]}, "table5": {"strategy": ["dynamic"]}},
        "overrides": {"episodes": episodes, "gif": False},
    }


def wall_s(episodes: int, workers: int, population: int | str, algo: str) -> float:
    """Seconds for the whole grid in a fresh store."""
    with tempfile.TemporaryDirectory() as home:
        os.environ["HARNESS_HOME"] = home
        os.environ.pop("MLFLOW_TRACKING_URI", None)
        t0 = time.perf_counter()
        code = run_grid(grid(episodes, algo), workers=workers, population=population,
                        progress=False)
        elapsed = time.perf_counter() - t0
    assert code == 0, f"grid failed (population={population})"
    return elapsed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--algo", choices=("ddpg", "td3", "sac"), default="sac")
    args = parser.parse_args()
    alone, together = [], []
    steps = 12 * args.episodes * 30
    for i in range(args.repeats):
        alone.append(wall_s(args.episodes, args.workers, 1, args.algo))
        together.append(wall_s(args.episodes, args.workers, "auto", args.algo))
        print(f"repeat {i}: one run per process {alone[-1]:.1f} s "
              f"({steps / alone[-1]:.0f} member-steps/s), populations {together[-1]:.1f} s "
              f"({steps / together[-1]:.0f} member-steps/s)", flush=True)
    a, t = statistics.median(alone), statistics.median(together)
    print(f"12 quick {args.algo} runs x {args.episodes} episodes on {args.workers} workers: "
          f"alone {a:.1f} s, populations {t:.1f} s")
    print(f"population: speedup={a / t:.2f}")


if __name__ == "__main__":
    main()
