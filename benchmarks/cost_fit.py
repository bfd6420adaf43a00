"""The cost model's frame constants refitted from whole loops (``harness/grids/planning.py``).

For each algorithm, populations of K = 1, 2, 5, 10 and 20 members of the standard
profile (width 64, batch 64, 300-step episodes, half random and half dynamic strategy)
on the kinematic arm are trained by the real ``Trainer`` for ``--episodes`` episodes in
a fresh process each (``benchmarks/loop_cost.py``'s measurement: process CPU time from
the end of episode 3 to the end of the last episode but one, one thread). A frame's CPU
time is fitted as ``a + b·K`` by least squares; ``a`` is what a frame costs whatever K
(the stacked update's call overhead, acting, bookkeeping), ``b`` what each member adds
(its env step, its share of the update, its replay row). The model's frame time for the
same K is printed beside each measurement, and the last line gives the fit:

    .venv/bin/python benchmarks/cost_fit.py [--algos ddpg td3 sac] [--ks 1 2 5 10 20]
        [--episodes 7] [--arm kinematic] [--tree PATH]

Last line: ``cost_fit: <algo>=<a ms>+<b ms>K ...`` (CPU ms a frame).
CPU time keeps a loaded machine's smaller share of its cores out of the figures, but
not all of its cost (caches, a shared core's other thread): fit on a quiet machine.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))


def fit(ks: list[int], frame_ms: list[float]) -> tuple[float, float]:
    """Least-squares ``a + b·K`` through the points ``(ks, frame_ms)``."""
    n = len(ks)
    mk, mf = sum(ks) / n, sum(frame_ms) / n
    var = sum((k - mk) ** 2 for k in ks)
    b = sum((k - mk) * (f - mf) for k, f in zip(ks, frame_ms, strict=True)) / var
    return mf - b * mk, b


def model_frame_ms(algo: str, k: int, arm: str) -> float:
    """The cost model's CPU ms of one frame of ``k`` members (no evaluations)."""
    from harness.config import make_config
    from harness.grids.planning import population_cost

    def configs(episodes: int) -> list:
        return [make_config(algo, "standard", seed=s, episodes=episodes, eval_every=10 ** 6,
                            final_eval_episodes=0, env_options={"arm": arm}) for s in range(k)]

    # Two lengths, so the start-up and the evaluations at the ends cancel.
    steps = configs(1)[0].max_steps
    return 1e3 * (population_cost(configs(2000)) - population_cost(configs(1000))) / (1000 * steps)


def main() -> None:
    from loop_cost import measure

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--algos", nargs="+", default=["ddpg", "td3", "sac"])
    parser.add_argument("--ks", nargs="+", type=int, default=[1, 2, 5, 10, 20])
    parser.add_argument("--episodes", type=int, default=7)
    parser.add_argument("--arm", default="kinematic", choices=("kinematic", "dynamic"))
    parser.add_argument("--tree", type=Path, default=ROOT,
                        help="the source tree whose loop is measured (default: this one; "
                             "a frozen git worktree keeps edits out of a long measurement)")
    args = parser.parse_args()
    if args.episodes < 6:
        parser.error("--episodes: at least 6 (the window is episodes 3 to the last but one)")
    if len(set(args.ks)) < 2:
        parser.error("--ks: at least two different K to fit a line")
    fits = []
    print("| algo | K | CPU ms a frame | ms a member-step | model ms a frame | model / measured |")
    print("|---|---|---|---|---|---|")
    for algo in args.algos:
        frames = []
        for k in args.ks:
            ms = measure(args.tree.resolve(), algo, k, args.episodes, args.arm)["ms"]
            frames.append(ms * k)
            model = model_frame_ms(algo, k, args.arm)
            print(f"| {algo} | {k} | {ms * k:.2f} | {ms:.3f} | {model:.2f} | "
                  f"{model / (ms * k):.2f} |", flush=True)
        a, b = fit(args.ks, frames)
        fits.append(f"{algo}={a:.2f}+{b:.3f}K")
    print(f"cost_fit ({args.arm} arm): " + " ".join(fits))


if __name__ == "__main__":
    main()
