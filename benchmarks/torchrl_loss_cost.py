"""The stacked update's cost per member: a native learner beside its ``torchrl-*`` twin.

One update as ``harness.training.update.StackedUpdate`` makes it (losses of every group,
one backward, the member-masked Adam steps, the masked soft update) on a fixed random
batch, for K members of width ``--hidden`` and batch ``--batch``, one thread, CPU time.
Native and torchrl run side by side in one process, interleaved repeat by repeat (the
order reversed on odd repeats), so the machine's drift hits both alike; each figure is
the median over repeats of the mean over ``--updates`` updates, divided by K.

    .venv/bin/python benchmarks/torchrl_loss_cost.py [--k 6 12] [--hidden 64] [--batch 64]
        [--algos ddpg td3 sac] [--updates 60] [--repeats 5]

Last line: ``torchrl_loss_cost: <algo>@K=<k>=<torchrl/native> ...``.
"""

from __future__ import annotations

import argparse
import statistics
import time
import warnings

import torch

from harness.config import make_config
from harness.training.algos import LEARNERS, Learner
from harness.training.ensemble import member_generators
from harness.training.update import make_optimizers

OBS, ACT = 24, 6  # the UR5 env's observation and action sizes


def _batch(k: int, b: int, gen: torch.Generator) -> dict[str, torch.Tensor]:
    return {"obs": torch.randn(k, b, OBS, generator=gen),
            "action": torch.rand(k, b, ACT, generator=gen) * 2 - 1,
            "reward": torch.randn(k, b, generator=gen),
            "terminated": (torch.rand(k, b, generator=gen) < 0.05).float(),
            "next_obs": torch.randn(k, b, OBS, generator=gen)}


def _learner(algo: str, k: int, hidden: int, batch: int) -> Learner:
    configs = [make_config(algo, "quick", seed=s, hidden=hidden, batch_size=batch)
               for s in range(k)]
    return LEARNERS[algo](configs, OBS, ACT, "cpu", member_generators(range(k), "cpu"))


def update_ms(learner: Learner, updates: int, batch: int) -> float:
    """CPU ms per stacked update (after two warm-up updates)."""
    gen = torch.Generator().manual_seed(0)
    k = learner.k
    data = _batch(k, batch, gen)
    noise = torch.randn(k, batch, learner.noise_dim, generator=gen) if learner.noise_dim \
        else torch.empty(0)
    opts = make_optimizers(learner, learner.configs[0].lr)
    mask = torch.ones(k, dtype=torch.bool)
    count = torch.zeros(k, dtype=torch.long)

    def step() -> None:
        count.add_(1)
        due = learner.due(count, mask)
        groups = [g for g in opts if bool(due[g].any())]
        losses = learner.losses(data, noise, groups)
        total = sum(torch.where(due[g], v, 0.0).sum() for g, v in losses.items())
        for g in groups:
            opts[g].zero_grad()
        total.backward()  # type: ignore[union-attr]
        for g in groups:
            opts[g].step(due[g])
            learner.after_step(g, due[g])
        learner.soft_update(due["target"], learner.configs[0].tau)

    for _ in range(2):
        step()
    start = time.process_time()
    for _ in range(updates):
        step()
    return (time.process_time() - start) * 1e3 / updates


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--k", type=int, nargs="+", default=[6, 12])
    parser.add_argument("--hidden", type=int, default=64)
    parser.add_argument("--batch", type=int, default=64)
    parser.add_argument("--algos", nargs="+", default=["ddpg", "td3", "sac"])
    parser.add_argument("--updates", type=int, default=60)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    torch.set_num_threads(1)
    warnings.filterwarnings("ignore", message="No target network updater")
    ratios = []
    print(f"{'algo':6} {'K':>3} {'native ms/member':>17} {'torchrl ms/member':>18} {'ratio':>6}")
    for algo in args.algos:
        for k in args.k:
            pair = {"native": _learner(algo, k, args.hidden, args.batch),
                    "torchrl": _learner(f"torchrl-{algo}", k, args.hidden, args.batch)}
            times: dict[str, list[float]] = {"native": [], "torchrl": []}
            for r in range(args.repeats):
                for name in (list(pair) if r % 2 == 0 else list(pair)[::-1]):
                    times[name].append(update_ms(pair[name], args.updates, args.batch) / k)
            native, ours = (statistics.median(times[n]) for n in ("native", "torchrl"))
            ratios.append(f"{algo}@K={k}={ours / native:.2f}")
            print(f"{algo:6} {k:>3} {native:>17.3f} {ours:>18.3f} {ours / native:>6.2f}")
    print("torchrl_loss_cost: " + " ".join(ratios))


if __name__ == "__main__":
    main()
