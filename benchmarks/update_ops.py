"""The stacked update's and the acting step's aten op count and CPU time, baseline vs now.

For each case (ddpg, td3, sac, and each with the remedy ``critic_norm: layernorm`` +
``bc_alpha: 2.5``) at each K (default 1 and 10): a ``Trainer.fresh`` population of the
standard profile (width 64, batch 64) on the kinematic arm, its replay filled with
random rows (as ``benchmarks/population.py``'s ``update_cpu_s``), then

- ops: the ``aten::*`` events ``torch.profiler`` records per update (nested ones
  included) and per acting step (``explore``): deterministic, the figure to quote on a
  noisy shared machine;
- ms: the median over ``--repeats`` of the mean CPU time (``time.process_time``, one
  thread) per update and per acting step;
- digest: a hash of every tensor the learner, the optimisers and the episode means hold
  after a fixed sequence of updates and acting steps from a fresh population (some
  updates with a member left out), so two trees compare bit for bit.

``--tree PATH`` measures that source tree too (a frozen baseline worktree, e.g.
``git worktree add -f /tmp/wt-ops-base HEAD --detach``): each tree in a subprocess with
``PYTHONPATH`` set to it, the two in turn ``--rounds`` times (each ms the median over the
rounds), then both side by side with the ratios and whether the digests are equal. Run
under ``nice -n 10`` on a shared machine.

    .venv/bin/python benchmarks/update_ops.py [--tree /tmp/wt-ops-base] [--k 1 10]
        [--cases ddpg td3 sac ddpg+remedy ...] [--updates 40] [--repeats 5] [--rounds 3]

Last line: ``update_ops: bitwise=<all digests equal|n/a>``.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import torch

CASES = ("ddpg", "td3", "sac", "ddpg+remedy", "td3+remedy", "sac+remedy")
REMEDY = {"critic_norm": "layernorm", "bc_alpha": 2.5}


def make_trainer(case: str, k: int) -> Any:
    """A fresh standard-profile population of ``k`` members, its replay filled at random."""
    from harness.config import make_config
    from harness.training.trainer import Trainer

    algo, _, remedy = case.partition("+")
    extra = REMEDY if remedy else {}
    configs = [make_config(algo, "standard", seed=s, device="cpu", threads=1,
                           env_options={"arm": "kinematic"}, **extra) for s in range(k)]
    trainer = Trainer.fresh(configs, [None] * k)
    g = torch.Generator().manual_seed(0)
    obs, act = trainer.learner.obs_dim, trainer.learner.act_dim
    every = torch.ones(k, dtype=torch.bool)
    for _ in range(2 * configs[0].batch_size):
        trainer.replay.add({"obs": torch.randn(k, obs, generator=g),
                            "action": torch.rand(k, act, generator=g) * 2 - 1,
                            "reward": torch.randn(k, generator=g),
                            "terminated": (torch.rand(k, generator=g) < 0.05).float(),
                            "next_obs": torch.randn(k, obs, generator=g)}, every)
    return trainer


def _act_inputs(trainer: Any, i: int) -> tuple[torch.Tensor, ...]:
    """``explore``'s per-frame inputs: every member active, none warm, rate 0.5."""
    k, learner = trainer.k, trainer.learner
    g = torch.Generator().manual_seed(1000 + i)
    return (torch.ones(k, dtype=torch.bool), torch.zeros(k, dtype=torch.bool),
            torch.full((k,), 0.5), torch.randn(k, learner.obs_dim, generator=g),
            torch.rand(k, learner.act_dim, generator=g) * 2 - 1)


def _act(trainer: Any, inputs: tuple[torch.Tensor, ...]) -> None:
    from harness.training.acting import explore

    active, warm, rate, obs, guide = inputs
    explore(trainer.learner, trainer.cfg, trainer.gens, active, warm, rate, obs, guide)


def count_ops(fn: Any, calls: int) -> float:
    """``aten::*`` events recorded per call of ``fn`` (nested ones included)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(calls):
            fn()
    return sum(e.count for e in prof.key_averages() if e.key.startswith("aten::")) / calls


def cpu_ms(fn: Any, calls: int, repeats: int) -> float:
    """Median over ``repeats`` of the mean CPU ms per call of ``fn``."""
    out = []
    for _ in range(repeats):
        t0 = time.process_time()
        for _ in range(calls):
            fn()
        out.append(1e3 * (time.process_time() - t0) / calls)
    return statistics.median(out)


def digest(case: str, k: int, steps: int = 30) -> str:
    """Hash of every action and of the state after ``steps`` acting steps and updates from
    a fresh population (every third update leaves one member out, every fourth acting
    step another; member 0 acts uniformly in the first three)."""
    from harness.training.acting import explore

    trainer = make_trainer(case, k)
    h = hashlib.sha256()
    for i in range(steps):
        active, warm, rate, obs, guide = _act_inputs(trainer, i)
        if k > 1 and i % 4 == 1:
            active[(i + 1) % k] = False
        warm[0] = i < 3
        action, _ = explore(trainer.learner, trainer.cfg, trainer.gens, active, warm, rate,
                            obs, guide)
        h.update(action.contiguous().numpy().tobytes())
        can = torch.ones(k, dtype=torch.bool)
        if k > 1 and i % 3 == 0:
            can[i % k] = False
        trainer.update(can)
    tensors = [*trainer.learner.flat_state().values(), trainer.update.means.sums,
               trainer.update.means.counts, *(g.get_state() for g in trainer.gens)]
    for opt in trainer.optimizers.values():
        state = opt.state_dict()
        tensors += [state["step"], *state["exp_avg"], *state["exp_avg_sq"]]
    for t in tensors:
        h.update(t.detach().contiguous().numpy().tobytes())
    return h.hexdigest()[:16]


def measure(cases: list[str], ks: list[int], updates: int, repeats: int,
            with_digest: bool = True) -> dict[str, Any]:
    """Every figure of every case at every K (module docstring), keyed ``case@K``."""
    torch.set_num_threads(1)
    out: dict[str, Any] = {}
    for case in cases:
        for k in ks:
            trainer = make_trainer(case, k)
            every = torch.ones(k, dtype=torch.bool)
            inputs = _act_inputs(trainer, 0)

            def update(trainer: Any = trainer, every: torch.Tensor = every) -> None:
                trainer.update(every)

            def act(trainer: Any = trainer, inputs: tuple = inputs) -> None:
                _act(trainer, inputs)

            for _ in range(5):
                update()
                act()
            # Times first: the profiler's own bookkeeping stays out of them.
            ms = {"update_ms": cpu_ms(update, updates, repeats),
                  "act_ms": cpu_ms(act, 4 * updates, repeats)}
            out[f"{case}@{k}"] = {
                "update_ops": count_ops(update, 20), "act_ops": count_ops(act, 20), **ms,
                "digest": digest(case, k) if with_digest else ""}
            print(f"  {case}@K={k}: {out[f'{case}@{k}']}", file=sys.stderr, flush=True)
    import harness

    out["_tree"] = str(Path(harness.__file__).resolve().parent.parent)
    return out


def measure_tree(tree: str, args: argparse.Namespace, with_digest: bool) -> dict[str, Any]:
    """:func:`measure` run on the source tree ``tree``, in a subprocess."""
    cmd = [sys.executable, str(Path(__file__).resolve()), "--json", "--updates",
           str(args.updates), "--repeats", str(args.repeats), "--k", *map(str, args.k),
           "--cases", *args.cases, *([] if with_digest else ["--no-digest"])]
    env = {**os.environ, "PYTHONPATH": str(Path(tree).resolve())}
    done = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def rounds(tree: str, args: argparse.Namespace) -> dict[str, Any]:
    """The trees' figures, the baseline and this one measured in turn ``--rounds`` times
    (so the machine's drift hits both alike): each ms the median over the rounds."""
    here = str(Path(__file__).resolve().parent.parent)
    runs: dict[str, list[dict[str, Any]]] = {"base": [], "new": []}
    for r in range(args.rounds):
        for side, path in (("base", tree), ("new", here))[::1 if r % 2 == 0 else -1]:
            runs[side].append(measure_tree(path, args, with_digest=r == 0))
    out = {}
    for side, got in runs.items():
        first = got[0]  # round 0: the one with the digests (ops are the same every round)
        merged = {"_tree": first["_tree"]}
        for key in (k for k in first if not k.startswith("_")):
            merged[key] = {**first[key], **{name: statistics.median(g[key][name] for g in got)
                                            for name in ("update_ms", "act_ms")}}
        out[side] = merged
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--tree", help="also measure this source tree (the baseline)")
    parser.add_argument("--k", type=int, nargs="+", default=[1, 10])
    parser.add_argument("--cases", nargs="+", default=list(CASES), choices=CASES)
    parser.add_argument("--updates", type=int, default=40)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--rounds", type=int, default=3,
                        help="with --tree: baseline and new measured in turn this many times")
    parser.add_argument("--json", action="store_true", help="print this tree's figures as JSON")
    parser.add_argument("--no-digest", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.json:
        print(json.dumps(measure(args.cases, args.k, args.updates, args.repeats,
                                 with_digest=not args.no_digest)))
        return
    base = None
    if args.tree:
        both = rounds(args.tree, args)
        base, new = both["base"], both["new"]
    else:
        new = measure(args.cases, args.k, args.updates, args.repeats)
    if base:
        print(f"baseline: {base['_tree']}   new: {new['_tree']}")
    head = f"{'case':>14} {'K':>3} | {'update ops':>18} | {'update ms':>18} | " \
           f"{'act ops':>14} | {'act ms':>18} | bitwise"
    print(head)
    same = []
    for key in (k for k in new if not k.startswith("_")):
        case, k = key.split("@")
        n = new[key]
        if base is None:
            print(f"{case:>14} {k:>3} | {n['update_ops']:>18.0f} | {n['update_ms']:>18.3f} | "
                  f"{n['act_ops']:>14.0f} | {n['act_ms']:>18.3f} | {n['digest']}")
            continue
        b = base[key]
        same.append(b["digest"] == n["digest"])

        def pair(name: str, fmt: str, b: dict = b, n: dict = n) -> str:
            return f"{b[name]:{fmt}}→{n[name]:{fmt}} ×{n[name] / b[name]:.2f}"

        print(f"{case:>14} {k:>3} | {pair('update_ops', '.0f'):>18} | "
              f"{pair('update_ms', '.2f'):>18} | {pair('act_ops', '.0f'):>14} | "
              f"{pair('act_ms', '.3f'):>18} | {'same' if same[-1] else 'DIFFERENT'}")
    verdict = ("all digests equal" if all(same) else "DIFFERENT") if same else "n/a"
    print(f"update_ops: bitwise={verdict}")


if __name__ == "__main__":
    main()
