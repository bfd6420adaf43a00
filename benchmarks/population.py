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
    .venv/bin/python benchmarks/population.py --costs [--profile quick]

It also prints a member-step's cost per core in populations (wall time × workers over the
member-steps: the issue's ≤ 1.5 ms at K = 6), and both passes' CPU time (this process and
its pool's, from ``getrusage``): ``cpu_speedup`` is the ratio a loaded machine cannot
move much, ``speedup`` (wall) what a user waits on an idle one. ``--costs`` instead
measures the cost model's constants (``harness/grids/planning.py``) as process CPU time
on one core, so a loaded machine's smaller share of its cores stays out of them: one
member's env step, and the stacked update of each algorithm at K = 1, 6 and 12 (its
overhead and per-member slope), on replay rows of random numbers.

Last lines: ``population: cpu_speedup=<alone / populations, CPU time>`` and
``population: speedup=<alone / populations, wall time>`` (``--costs``: the constants).
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import tempfile
import time

import numpy as np
import torch

from harness.config import make_config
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


def _cpu_s() -> float:
    """CPU seconds of this process and of its children that have ended (the pool's)."""
    me = resource.getrusage(resource.RUSAGE_SELF)
    kids = resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def wall_s(episodes: int, workers: int, population: int | str, algo: str) -> tuple[float, float]:
    """(wall seconds, CPU seconds of every process) for the whole grid in a fresh store.

    The CPU seconds are what the grid cost the machine whatever else ran on it: on a
    shared machine the wall time swings with the neighbours' load, the CPU time far less.
    """
    with tempfile.TemporaryDirectory() as home:
        os.environ["HARNESS_HOME"] = home
        os.environ.pop("MLFLOW_TRACKING_URI", None)
        t0, c0 = time.perf_counter(), _cpu_s()
        code = run_grid(grid(episodes, algo), workers=workers, population=population,
                        progress=False)
        elapsed, cpu = time.perf_counter() - t0, _cpu_s() - c0
    assert code == 0, f"grid failed (population={population})"
    return elapsed, cpu


def env_step_cpu_s(profile: str, steps: int = 600) -> float:
    """CPU seconds of one member's env step under uniform random actions."""
    from harness.training.population_env import MemberEnvs

    env = MemberEnvs([make_config("sac", profile, seed=0, strategy="dynamic")], [0])
    rng = np.random.default_rng(0)
    every = np.ones(1, dtype=bool)
    env.reset_members(every)
    spent = 0.0
    for _ in range(steps):
        action = rng.uniform(-1.0, 1.0, (1, env.act_dim)).astype(np.float32)
        t0 = time.process_time()
        _, terminated, truncated, _ = env.step_members(action)
        spent += time.process_time() - t0
        if terminated[0] or truncated[0]:
            env.reset_members(every)
    env.close()
    return spent / steps


def update_cpu_s(algo: str, k: int, profile: str, updates: int = 60) -> float:
    """CPU seconds of one stacked update of ``k`` members on random replay rows."""
    from harness.training.trainer import Trainer

    configs = [make_config(algo, profile, seed=s, device="cpu") for s in range(k)]
    trainer = Trainer.fresh(configs, [None] * k)
    g = torch.Generator().manual_seed(0)
    obs, act = trainer.learner.obs_dim, trainer.learner.act_dim
    every = torch.ones(k, dtype=torch.bool)
    for _ in range(2 * configs[0].batch_size):
        trainer.replay.add({"obs": torch.randn(k, obs, generator=g),
                            "action": torch.rand(k, act, generator=g) * 2 - 1,
                            "reward": torch.randn(k, generator=g), "terminated": torch.zeros(k),
                            "next_obs": torch.randn(k, obs, generator=g)}, every)
    for _ in range(5):
        trainer.update(every)
    t0 = time.process_time()
    for _ in range(updates):
        trainer.update(every)
    return (time.process_time() - t0) / updates


def costs(profile: str) -> None:
    """Print the cost model's constants measured now (module docstring)."""
    torch.set_num_threads(1)
    env = statistics.median(env_step_cpu_s(profile) for _ in range(3))
    print(f"{profile}: env step {1e3 * env:.3f} ms CPU")
    for algo in ("ddpg", "td3", "sac"):
        at = {k: statistics.median(update_cpu_s(algo, k, profile) for _ in range(3))
              for k in (1, 6, 12)}
        slope = (at[12] - at[1]) / 11
        print(f"{algo}: update K=1 {1e3 * at[1]:.2f} ms, K=6 {1e3 * at[6]:.2f} ms, K=12 "
              f"{1e3 * at[12]:.2f} ms CPU = {1e3 * (at[1] - slope):.2f} ms + "
              f"{1e3 * slope:.3f} ms a member", flush=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=1)
    parser.add_argument("--algo", choices=("ddpg", "td3", "sac"), default="sac")
    parser.add_argument("--costs", action="store_true",
                        help="measure the cost model's constants instead (CPU time)")
    parser.add_argument("--profile", default="quick", help="the profile --costs measures")
    args = parser.parse_args()
    if args.costs:
        costs(args.profile)
        return
    alone, together, alone_cpu, together_cpu = [], [], [], []
    steps = 12 * args.episodes * 30
    for i in range(args.repeats):
        for out, cpu_out, population in ((alone, alone_cpu, 1), (together, together_cpu, "auto")):
            wall, cpu = wall_s(args.episodes, args.workers, population, args.algo)
            out.append(wall)
            cpu_out.append(cpu)
        print(f"repeat {i}: one run per process {alone[-1]:.1f} s wall, {alone_cpu[-1]:.1f} s "
              f"CPU ({steps / alone[-1]:.0f} member-steps/s); populations {together[-1]:.1f} s "
              f"wall, {together_cpu[-1]:.1f} s CPU ({steps / together[-1]:.0f} member-steps/s)",
              flush=True)
    a, t = statistics.median(alone), statistics.median(together)
    ac, tc = statistics.median(alone_cpu), statistics.median(together_cpu)
    print(f"12 quick {args.algo} runs x {args.episodes} episodes on {args.workers} workers: "
          f"alone {a:.1f} s wall / {ac:.1f} s CPU, populations {t:.1f} s wall / {tc:.1f} s CPU")
    print(f"a member-step in populations: {1e3 * t * args.workers / steps:.2f} ms per core "
          f"(wall × {args.workers} workers / {steps} member-steps), {1e3 * tc / steps:.2f} ms "
          f"CPU (every process's CPU time / member-steps)")
    print(f"population: cpu_speedup={ac / tc:.2f}")
    print(f"population: speedup={a / t:.2f}")


if __name__ == "__main__":
    main()
