"""How well the local process pool scales: one small grid with 1 worker, then 2 workers.

Each pass runs the whole grid (``harness grid FILE --workers N``) in a fresh process on
a fresh temporary store, so worker start-up (spawn + imports), MLflow writes and the
driver's planning are all in the figure. Efficiency = t1 / (2 * t2); 1.0 is perfect.
The last line printed is ``grid_scaling: efficiency=<x.xx>``.

    .venv/bin/python benchmarks/grid_scaling.py [--runs 4] [--episodes 30] [--max-steps 50]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parent.parent


def write_grid(path: Path, runs: int, algo: str, episodes: int, max_steps: int) -> None:
    """A grid of ``runs`` equal-cost runs (one algorithm, ``runs`` seeds)."""
    path.write_text(yaml.safe_dump({
        "name": "scaling", "profile": "smoke",
        "axes": {"algo": [algo], "strategy": ["dynamic"], "reward": ["all"],
                 "seed": list(range(runs))},
        "studies": {"all": {}},
        "overrides": {"episodes": episodes, "max_steps": max_steps, "eval_every": episodes,
                      "checkpoint_every": episodes},
    }, sort_keys=False))


def time_grid(grid: Path, workers: int) -> tuple[float, str]:
    """Wall time of one whole ``harness grid`` pass on a fresh store, and its summary."""
    with tempfile.TemporaryDirectory(prefix="grid_scaling_") as home:
        env = {**os.environ, "HARNESS_HOME": home,
               "MLFLOW_TRACKING_URI": f"sqlite:///{home}/mlflow.db"}
        cmd = [sys.executable, "-m", "harness_cli", "grid", str(grid),
               "--workers", str(workers), "--no-progress"]
        t0 = time.perf_counter()
        proc = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
        wall = time.perf_counter() - t0
    if proc.returncode != 0:
        sys.exit(f"grid with {workers} worker(s) failed ({proc.returncode}):\n"
                 f"{proc.stdout}\n{proc.stderr[-3000:]}")
    lines = proc.stdout.splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("run ")), 0)
    return wall, "\n".join(lines[start:])  # the summary table, without workers' chatter


def main() -> None:
    """Time the grid with 1 and 2 workers and print the parallel efficiency."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--runs", type=int, default=4)
    p.add_argument("--algo", default="td3")
    p.add_argument("--episodes", type=int, default=30)
    p.add_argument("--max-steps", type=int, default=50)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        grid = Path(tmp) / "scaling.yaml"
        write_grid(grid, args.runs, args.algo, args.episodes, args.max_steps)
        print(f"grid: {args.runs} x {args.algo}, {args.episodes} episodes x "
              f"{args.max_steps} steps, profile smoke; cpu_count={os.cpu_count()}")
        t1, out1 = time_grid(grid, 1)
        print(f"1 worker : {t1:6.1f} s (load average now {os.getloadavg()[0]:.2f})\n{out1}")
        t2, out2 = time_grid(grid, 2)
        print(f"2 workers: {t2:6.1f} s (load average now {os.getloadavg()[0]:.2f})\n{out2}")
    print(f"speed-up {t1 / t2:.2f}x on 2 workers")
    print(f"grid_scaling: efficiency={t1 / (2 * t2):.2f}")


if __name__ == "__main__":
    main()
