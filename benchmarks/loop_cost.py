"""A member-step's CPU cost in the population loop: a baseline commit's loop beside today's.

For each algorithm, K members (default 10) of the standard profile's configuration
(width 64, batch 64, 300-step episodes, half random and half dynamic strategy) on the
kinematic arm (``--arm``) are trained for ``--episodes`` episodes by the real
``Trainer`` (env, acting, replay, the stacked update, the recorder; no MLflow, no
evaluation inside the window); the cost is the process's CPU time from the end of
episode 3 to the end of the last episode but one, over the member-steps in between.
The baseline is the same measurement run on a git worktree of ``--baseline`` (a commit:
the loop as it was), in a fresh process, alternating with today's tree within each
repeat (the order reversed on odd repeats).

These machines are shared and their speed drifts, so before every measurement a fixed
control workload (small batched matmuls and element-wise ops, one thread) is timed in the
same process, and each cost is also given normalised: × (median control / this control).
The ratio new / baseline of the medians is the figure to quote.

    .venv/bin/python benchmarks/loop_cost.py [--baseline REF] [--k 10] [--algos ddpg td3 sac]
        [--repeats 3] [--episodes 8] [--arm kinematic]

Last line: ``loop_cost: <algo>=<new/baseline> ...`` (normalised medians).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# The measurement, run as ``python -c`` under the tree named by PYTHONPATH; prints JSON.
CHILD = r"""
import json, sys, time
import torch
torch.set_num_threads(1)
import harness
from harness.config import make_config
from harness.training.trainer import Trainer

def control():
    g = torch.Generator().manual_seed(0)
    a, b = torch.randn(20, 64, 64, generator=g), torch.randn(20, 64, 64, generator=g)
    t = time.process_time()
    for _ in range(400):
        c = torch.relu(torch.bmm(a, b)).mul_(0.5).add_(1.0)
        a = torch.tanh(c)
    return time.process_time() - t

class Sink:
    def log_metrics(self, metrics, step): pass
    def log_table(self, frame, name): pass
    def log_bytes(self, data, name): pass
    def log_text(self, text, name): pass
    def set_tags(self, tags): pass
    def flush(self): pass
    def heartbeat(self): pass

algo, k, episodes, arm = sys.argv[1], int(sys.argv[2]), int(sys.argv[3]), sys.argv[4]
ctl = control()
configs = [make_config(algo, "standard", seed=s, strategy="dynamic" if s % 2 else "random",
                       episodes=episodes, eval_every=1000, final_eval_episodes=0, gif=False,
                       checkpoint_every=1000, env_options={"arm": arm}) for s in range(k)]
marks = {}
mark = lambda i, ep, row: marks.setdefault(ep, time.process_time())
try:  # today's trainer takes one callback; a baseline before it, the on_episode hook
    from harness.training.callbacks import OnEpisode
    hooks = {"callback": OnEpisode(mark)}
except ImportError:
    hooks = {"on_episode": mark}
trainer = Trainer.fresh(configs, [Sink() for _ in range(k)], **hooks)
trainer.run()
first, last = 3, episodes - 1
ms = 1e3 * (marks[last] - marks[first]) / ((last - first) * configs[0].max_steps * k)
print(json.dumps({"ms": ms, "control_s": ctl, "tree": harness.__file__}))
"""


def measure(tree: Path, algo: str, k: int, episodes: int, arm: str) -> dict:
    """One measurement in a fresh process importing ``harness`` from ``tree``."""
    env = {**os.environ, "PYTHONPATH": str(tree), "OMP_NUM_THREADS": "1"}
    out = subprocess.run([sys.executable, "-c", CHILD, algo, str(k), str(episodes), arm],
                         env=env, capture_output=True, text=True, check=True, cwd=tree)
    result = json.loads(out.stdout.strip().splitlines()[-1])
    assert result["tree"].startswith(str(tree)), f"imported {result['tree']}, not {tree}"
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--baseline", default="f3626bc",
                        help="the commit whose loop is the baseline (default: before the "
                             "speed work of issue 36.2)")
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--algos", nargs="+", default=["ddpg", "td3", "sac"])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=8)
    parser.add_argument("--arm", default="kinematic", choices=("kinematic", "dynamic"))
    args = parser.parse_args()
    if args.episodes < 6:
        parser.error("--episodes: at least 6 (the window is episodes 3 to the last but one)")
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp) / "baseline"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-f",
                        str(base), args.baseline], check=True, capture_output=True)
        try:
            runs: dict[tuple[str, str], list[dict]] = {}
            for r in range(args.repeats):
                for algo in args.algos:
                    trees = [("baseline", base), ("new", ROOT)]
                    for name, tree in trees if r % 2 == 0 else trees[::-1]:
                        t0 = time.perf_counter()
                        res = measure(tree, algo, args.k, args.episodes, args.arm)
                        runs.setdefault((algo, name), []).append(res)
                        print(f"repeat {r} {algo} {name}: {res['ms']:.3f} ms a member-step "
                              f"(control {res['control_s']:.2f} s; {time.perf_counter() - t0:.0f}"
                              f" s wall)", flush=True)
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base)],
                           check=False, capture_output=True)
    ref = statistics.median(r["control_s"] for rs in runs.values() for r in rs)
    print(f"\nK = {args.k}, {args.arm} arm, standard profile (width 64, batch 64), one thread; "
          f"CPU ms a member-step, median of {args.repeats} (normalised: × median control "
          f"{ref:.2f} s / the run's control)")
    print("| algo | baseline | new | new / baseline | baseline normalised | new normalised | "
          "new / baseline normalised |")
    print("|---|---|---|---|---|---|---|")
    ratios = []
    for algo in args.algos:
        raw = {n: statistics.median(r["ms"] for r in runs[(algo, n)]) for n in ("baseline", "new")}
        norm = {n: statistics.median(r["ms"] * ref / r["control_s"] for r in runs[(algo, n)])
                for n in ("baseline", "new")}
        ratios.append(f"{algo}={norm['new'] / norm['baseline']:.2f}")
        print(f"| {algo} | {raw['baseline']:.3f} | {raw['new']:.3f} | "
              f"{raw['new'] / raw['baseline']:.2f} | {norm['baseline']:.3f} | {norm['new']:.3f} | "
              f"{norm['new'] / norm['baseline']:.2f} |")
    print("loop_cost: " + " ".join(ratios))


if __name__ == "__main__":
    main()
