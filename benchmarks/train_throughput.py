"""Env steps per second of the harness's SAC training loop vs a plain-torch SAC update loop.

Both at width 256, batch 256, one update per step, one thread. The harness side is the
real thing (env, collector, action selection, replay buffer, TorchRL SACLoss, MLflow);
the plain side does the same update math (SAC with a value network, two Q-critics,
three Adam optimisers, soft target update) on random tensors, no env at all. The two
are timed alternately, ``--repeats`` times each, and the medians compared. Also reports
the share of the harness's wall time spent in MLflow calls.

    .venv/bin/python benchmarks/train_throughput.py [--steps 300] [--repeats 2]

Last line: ``train_throughput: ratio=<harness/plain>``.
"""

from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time

import torch
from torch import nn

from harness.config import make_config
from harness.train import train

WIDTH, BATCH, OBS, ACT = 256, 256, 12, 6


def harness_steps_per_s(steps: int, seed: int, algo: str = "sac",
                        device: str = "cpu") -> tuple[float, float]:
    """Steady-state env steps/s of ``train`` at the paper profile once updates run,
    and the share of wall time spent in MLflow."""
    max_steps = 100
    warm_episodes = 3  # > BATCH transitions: every later step does one update
    # One extra episode at the end: the last episode's greedy evaluation is not timed.
    last = warm_episodes + steps // max_steps
    episodes = last + 1
    config = make_config(algo, "paper", episodes=episodes, max_steps=max_steps,
                         eval_every=10_000, eval_episodes=1, checkpoint_every=10_000,
                         gif=False, seed=seed, device=device)
    marks: dict[int, float] = {}
    with tempfile.TemporaryDirectory() as home:
        os.environ["HARNESS_HOME"] = home
        os.environ.pop("MLFLOW_TRACKING_URI", None)
        result = train(config, experiment="bench",
                       on_episode=lambda ep, _row: marks.__setitem__(ep, time.perf_counter()))
    assert result.status == "FINISHED", result.reason
    timed = (last - warm_episodes) * max_steps
    return timed / (marks[last] - marks[warm_episodes]), result.tracking_s / result.wall_s


def _mlp(i: int, o: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(i, WIDTH), nn.ReLU(), nn.Linear(WIDTH, WIDTH), nn.ReLU(),
                         nn.Linear(WIDTH, o))


class _Plain(nn.Module):
    """SAC v1 as TorchRL's SACLoss computes it, written out in plain torch."""

    def __init__(self) -> None:
        super().__init__()
        self.actor = _mlp(OBS, 2 * ACT)
        self.q = nn.ModuleList([_mlp(OBS + ACT, 1), _mlp(OBS + ACT, 1)])
        self.v, self.v_target = _mlp(OBS, 1), _mlp(OBS, 1)
        self.v_target.load_state_dict(self.v.state_dict())
        self.log_alpha = nn.Parameter(torch.tensor(0.9).log())

    def sample(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, scale = self.actor(obs).chunk(2, -1)
        scale = nn.functional.softplus(scale) + 1e-4
        u = loc + scale * torch.randn_like(loc)
        action = torch.tanh(u)
        logp = (torch.distributions.Normal(loc, scale).log_prob(u)
                - torch.log1p(-action.pow(2) + 1e-6)).sum(-1)
        return action, logp


def plain_steps_per_s(steps: int) -> float:
    """Updates/s of the same SAC-v1 update math on random replay data (no env)."""
    net = _Plain()
    opt_actor = torch.optim.Adam(net.actor.parameters(), lr=4e-4)
    opt_critic = torch.optim.Adam([*net.q.parameters(), *net.v.parameters()], lr=4e-4)
    opt_alpha = torch.optim.Adam([net.log_alpha], lr=4e-4)
    n = 20_000
    data = {"obs": torch.randn(n, OBS), "act": torch.rand(n, ACT) * 2 - 1,
            "rew": torch.randn(n), "next": torch.randn(n, OBS), "done": torch.zeros(n)}
    half = BATCH // 2

    def update() -> None:
        idx = torch.randint(0, n, (BATCH,))
        obs, act, rew, nxt, done = (data[k][idx] for k in ("obs", "act", "rew", "next", "done"))
        alpha = net.log_alpha.exp().detach()
        # Q-loss: each critic on its half of the batch, target r + γ V_target(s').
        with torch.no_grad():
            target = rew + 0.99 * (1 - done) * net.v_target(nxt).squeeze(-1)
        sa = torch.cat([obs, act], -1)
        q_loss = sum((net.q[i](sa[i * half:(i + 1) * half]).squeeze(-1)
                      - target[i * half:(i + 1) * half]).pow(2).mean() for i in range(2))
        # V-loss: V(s) towards min Q at a fresh action minus α log π (Q held fixed).
        with torch.no_grad():
            a_v, logp_v = net.sample(obs)
            sa_v = torch.cat([obs, a_v], -1)
            v_target = torch.min(*(q(sa_v) for q in net.q)).squeeze(-1) - alpha * logp_v
        v_loss = (net.v(obs).squeeze(-1) - v_target).pow(2).mean()
        # Actor loss through the (frozen) critics, then the α loss.
        a_pi, logp = net.sample(obs)
        net.q.requires_grad_(False)
        sa_pi = torch.cat([obs, a_pi], -1)
        actor_loss = (alpha * logp - torch.min(*(q(sa_pi) for q in net.q)).squeeze(-1)).mean()
        net.q.requires_grad_(True)
        alpha_loss = -(net.log_alpha * (logp.detach() - ACT)).mean()
        for opt in (opt_actor, opt_critic, opt_alpha):
            opt.zero_grad(set_to_none=True)
        (q_loss + v_loss + actor_loss + alpha_loss).backward()
        for opt in (opt_actor, opt_critic, opt_alpha):
            opt.step()
        with torch.no_grad():
            for p, tp in zip(net.v.parameters(), net.v_target.parameters(), strict=True):
                tp.lerp_(p, 0.005)

    for _ in range(20):
        update()
    t0 = time.perf_counter()
    for _ in range(steps):
        update()
    return steps / (time.perf_counter() - t0)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=300, help="timed steps per measurement")
    parser.add_argument("--repeats", type=int, default=2)
    args = parser.parse_args()
    torch.set_num_threads(1)
    harness, plain, shares = [], [], []
    for i in range(args.repeats):
        h, share = harness_steps_per_s(args.steps, seed=i)
        harness.append(h)
        shares.append(share)
        plain.append(plain_steps_per_s(args.steps))
        print(f"repeat {i}: harness {h:.1f} steps/s  plain {plain[-1]:.1f} steps/s  "
              f"mlflow share {share:.2%}")
    h, p = statistics.median(harness), statistics.median(plain)
    print(f"harness (env + collector + SACLoss + MLflow): {h:.1f} env steps/s")
    print(f"plain torch SAC update on random tensors:      {p:.1f} steps/s")
    print(f"MLflow share of the harness's wall time: {statistics.median(shares):.2%}")
    print(f"train_throughput: ratio={h / p:.2f}")


if __name__ == "__main__":
    main()
