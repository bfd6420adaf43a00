"""Steady-state env steps/s of one training run: ours vs stable-baselines3 vs the floor.

One thread, width 256 / batch 256 (the paper profile), one gradient update per env
step, on ``UR5DynamicObstacle-v0``. Measured side by side in one process, alternately
within each repeat (the order reversed on odd repeats, so drift hits every side alike):

- **ours SAC / TD3**: the real ``harness.training.runner.train`` (env, lock-step rollout,
  action selection, replay, update, per-episode MLflow logging), timed from the episode ends
  its ``on_episode`` hook reports: the window opens at the first episode end after
  ``WARM_STEPS`` (> one batch, so every timed step has its update) and closes at the end
  of the last timed episode; one more episode follows, untimed, so the final greedy
  evaluation stays out of the window. Steps are counted from the episodes' lengths.
- **SB3 SAC / TD3**: ``stable_baselines3`` on the same gymnasium env built by
  ``harness.training.env_adapter.make_gym_env`` for the same config, the same hyper-parameters
  (net_arch [256, 256], batch 256, lr 4e-4, τ 0.005, γ 0.99, buffer 1e6, train_freq 1,
  gradient_steps 1, learning_starts = the batch, so both start updating at the
  257th step; SAC ent_coef fixed at ours' α = 0.9; TD3 policy_delay 2, target noise
  0.2 clipped at 0.5, NormalActionNoise σ 0.95 ≈ ours' decayed σ), device cpu, timed
  by a callback over the same window of steps. SB3's SAC is SAC v2 (twin Q + target
  Q, no V network); ours is SAC v1 (V + V-target, two Q-critics), as in the paper.
- **plain floor**: the leanest honest plain-torch version of ours' SAC-v1 update — the
  same math (fixed α, each Q-critic on its half of the batch, a fresh sample and min Q
  for the V-target under no_grad, a second reparameterised sample and min Q for the
  actor loss, as TorchRL's ``SACLoss`` and ours compute it), written as lean as torch
  allows (the two Q-critics stacked into batched matmuls, one backward, fused Adam, one
  foreach soft update) on random replay rows; no env at all, so its updates/s bound
  ours' env steps/s from above. ``--shared-sample`` times the leaner variant that uses
  one sample for both (the original SAC code's choice; not what ours computes).
- **env alone**: the gymnasium env under uniform random actions, no learner. With the
  floor it gives the ceiling of any learner on this env, 1 / (1/floor + 1/env), and so
  the highest ``ratio`` one could reach (the env's own cost is in ours, not in the floor).

    .venv/bin/python benchmarks/train_throughput.py [--steps 400] [--repeats 2] [--clock cpu|wall]

Each window is timed in the process's CPU time by default (``--clock cpu``; every side is
one thread in this process, MLflow's writes included), so a neighbour's load on a shared
machine slows the wall clock but not the rates; "steps/s" are then steps per CPU-second.
    .venv/bin/python benchmarks/train_throughput.py --profile [--algo sac|td3] [--steps 400]

``--profile`` runs ours SAC (or ``--algo td3``) once under cProfile for the timed window
only and prints the top 15 functions by tottime and a coarse breakdown (cumulative time
of the update and its parts, the env, action selection, the replay, MLflow). SB3 is the
optional ``peers`` extra (``pip install -e '.[peers]'``); only this module imports it.

Last line: ``train_throughput: ratio=<ours_sac/plain> vs_sb3=<ours_sac/sb3_sac>
vs_sb3_td3=<ours_td3/sb3_td3>``.
"""

from __future__ import annotations

import argparse
import cProfile
import math
import os
import pstats
import statistics
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from harness.config import RunConfig, make_config
from harness.training.env_adapter import make_gym_env
from harness.training.runner import train

WIDTH, BATCH, OBS, ACT = 256, 256, 12, 6
LR, TAU, GAMMA, BUFFER, ALPHA = 4e-4, 0.005, 0.99, 1_000_000, 0.9
MAX_STEPS = 100  # per episode: short episodes give the window fine-grained edges
WARM_STEPS = 300  # ≥ 3 episodes: updates start at step BATCH + 1, the window after this
TD3_SIGMA = 0.95  # ours' σ = 1.0 · 0.99^(episode − 1) over the timed episodes
# Every window is timed by one clock: the process's CPU time by default, so that the
# neighbours' load on a shared machine (which swung one run's SB3 SAC from 57 to 9 steps/s)
# stays out of the ratios; ``--clock wall`` for what a user waits on an idle machine.
CLOCKS: dict[str, Callable[[], float]] = {"cpu": time.process_time, "wall": time.perf_counter}
_CLOCK = ["cpu"]


def clock() -> float:
    """Now, on the clock ``--clock`` chose."""
    return CLOCKS[_CLOCK[0]]()


# -- ours ---------------------------------------------------------------------------
def _config(algo: str, steps: int, seed: int, strategy: str) -> tuple[RunConfig, int]:
    """The paper-profile config of one timed run and its number of warm-up episodes."""
    warm_episodes = math.ceil(WARM_STEPS / MAX_STEPS)
    # One extra episode at the end: its greedy evaluation is not timed.
    episodes = warm_episodes + math.ceil(steps / MAX_STEPS) + 1
    config = make_config(algo, "paper", episodes=episodes, max_steps=MAX_STEPS,
                         strategy=strategy, eval_every=10_000, eval_episodes=1,
                         checkpoint_every=10_000, gif=False, seed=seed, device="cpu")
    assert (config.hidden, config.batch_size, config.lr, config.tau, config.gamma,
            config.buffer_size, config.updates_per_step) == (WIDTH, BATCH, LR, TAU, GAMMA,
                                                             BUFFER, 1), "paper profile moved"
    return config, warm_episodes


def ours(algo: str, steps: int, seed: int, strategy: str = "random",
         window: Callable[[bool], None] | None = None,
         device: str = "cpu") -> tuple[float, int, float]:
    """(env steps/s over the timed window, steps timed, MLflow share of the wall time).

    ``window(True)`` / ``window(False)`` is called as the window opens / closes.
    """
    config, _ = _config(algo, steps, seed, strategy)
    config = config.model_copy(update={"device": device})
    last = config.episodes - 1  # the last timed episode
    marks: dict[int, tuple[float, int]] = {}
    total = [0]
    first: list[int] = []  # the episode whose end opens the window

    def on_episode(episode: int, row: dict[str, float]) -> None:
        now = clock()
        total[0] += int(row["length"])
        marks[episode] = (now, total[0])
        opens = not first and total[0] >= WARM_STEPS and episode < last
        if opens:
            first.append(episode)
        if window is not None and (opens or (episode == last and first)):
            window(opens)

    old = {k: os.environ.get(k) for k in ("HARNESS_HOME", "MLFLOW_TRACKING_URI")}
    with tempfile.TemporaryDirectory() as home:
        os.environ["HARNESS_HOME"] = home
        os.environ.pop("MLFLOW_TRACKING_URI", None)
        try:
            result = train(config, experiment="bench", on_episode=on_episode)
        finally:
            for k, v in old.items():
                if v is None:
                    os.environ.pop(k, None)
                else:
                    os.environ[k] = v
    assert result.status == "FINISHED", result.reason
    assert first, f"fewer than {WARM_STEPS} steps before the last episode"
    (t0, n0), (t1, n1) = marks[first[0]], marks[last]
    assert n0 > BATCH, f"the window opens at step {n0}, before updates start"
    return (n1 - n0) / (t1 - t0), n1 - n0, result.tracking_s / result.wall_s


# -- stable-baselines3 -------------------------------------------------------------------
def _sb3() -> Any:
    try:
        import stable_baselines3
    except ImportError:
        print("train_throughput: stable-baselines3 is not installed; it is the optional "
              "peers extra: pip install -e '.[peers]'", file=sys.stderr)
        sys.exit(2)
    return stable_baselines3


def sb3(algo: str, steps: int, seed: int) -> tuple[float, int]:
    """(env steps/s of SB3's ``algo`` over steps WARM_STEPS → WARM_STEPS + steps, steps)."""
    sb = _sb3()
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    start, end = WARM_STEPS, WARM_STEPS + steps
    marks: dict[int, float] = {}

    class Window(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps in (start, end):
                marks[self.num_timesteps] = clock()
            return True

    config, _ = _config(algo, steps, seed, "random")
    env = make_gym_env(config)
    common = dict(learning_rate=LR, buffer_size=BUFFER, learning_starts=BATCH,
                  batch_size=BATCH, tau=TAU, gamma=GAMMA, train_freq=1, gradient_steps=1,
                  policy_kwargs=dict(net_arch=[WIDTH, WIDTH]), device="cpu", seed=seed,
                  verbose=0)
    if algo == "sac":
        model = sb.SAC("MlpPolicy", env, ent_coef=ALPHA, **common)
    else:
        noise = NormalActionNoise(np.zeros(ACT), TD3_SIGMA * np.ones(ACT))
        model = sb.TD3("MlpPolicy", env, action_noise=noise, policy_delay=2,
                       target_policy_noise=0.2, target_noise_clip=0.5, **common)
    assert torch.get_num_threads() == 1, "SB3 changed the thread count"
    try:
        model.learn(total_timesteps=end, callback=Window(), progress_bar=False)
    finally:
        model.env.close()
    return steps / (marks[end] - marks[start]), steps


def env_steps_per_s(steps: int, seed: int) -> float:
    """Steps/s of the gymnasium env alone under uniform random actions (no learner)."""
    config, _ = _config("sac", steps, seed, "random")
    env = make_gym_env(config)
    rng = np.random.default_rng(seed)
    actions = rng.uniform(-1.0, 1.0, (steps + 1, ACT)).astype(np.float32)
    try:
        env.reset(seed=seed)
        t0 = clock()
        for a in actions[:steps]:
            if any(env.step(a)[2:4]):
                env.reset()
        return steps / (clock() - t0)
    finally:
        env.close()


# -- the floor ---------------------------------------------------------------------------
class _Stack(nn.Module):
    """``copies`` MLPs in -> W -> W -> out with stacked weights, applied with baddbmm."""

    def __init__(self, copies: int, i: int, o: int) -> None:
        super().__init__()
        dims = [i, WIDTH, WIDTH, o]
        self.w = nn.ParameterList(nn.Parameter(torch.randn(copies, a, b) / a ** 0.5)
                                  for a, b in zip(dims, dims[1:], strict=False))
        self.b = nn.ParameterList(nn.Parameter(torch.zeros(copies, 1, b)) for b in dims[1:])

    def forward(self, x: torch.Tensor) -> torch.Tensor:  # [copies, B, i] -> [copies, B, o]
        x = torch.relu(torch.baddbmm(self.b[0], x, self.w[0]))
        x = torch.relu(torch.baddbmm(self.b[1], x, self.w[1]))
        return torch.baddbmm(self.b[2], x, self.w[2])


_SCALE_BIAS = math.log(math.expm1(0.99))  # softplus(0 + b) + 0.01 = 1, as ours
_LOG_NORM = 0.5 * math.log(2 * math.pi)


SHARED_SAMPLE = [False]  # --shared-sample


def plain_updates_per_s(updates: int, seed: int) -> float:
    """Updates/s of the leanest honest SAC-v1 update (module docstring) on random rows."""
    torch.manual_seed(seed)
    actor, q, v, v_target = _Stack(1, OBS, 2 * ACT), _Stack(2, OBS + ACT, 1), \
        _Stack(1, OBS, 1), _Stack(1, OBS, 1)
    v_target.load_state_dict(v.state_dict())
    v_target.requires_grad_(False)
    q_params = list(q.parameters())
    opts = [torch.optim.Adam(actor.parameters(), lr=LR, fused=True),
            torch.optim.Adam([*q_params, *v.parameters()], lr=LR, fused=True)]
    online, target = list(v.parameters()), list(v_target.parameters())
    n = 20_000  # replay rows: obs, action, reward, terminated, next obs in one tensor
    data = torch.cat([torch.randn(n, OBS), torch.rand(n, ACT) * 2 - 1, torch.randn(n, 1),
                      torch.zeros(n, 1), torch.randn(n, OBS)], -1)
    half = BATCH // 2

    def update() -> None:
        rows = data[torch.randint(0, n, (BATCH,))].unsqueeze(0)
        obs, act, rew, term, nxt = rows.split([OBS, ACT, 1, 1, OBS], -1)
        with torch.no_grad():  # y = r + γ (1 − d) V'(s')
            y = (rew + GAMMA * (1 - term) * v_target(nxt)).view(2, half, 1)
        # Each Q-critic on its half of the batch (both in one batched matmul per layer).
        q_loss = (q(torch.cat([obs, act], -1).view(2, half, OBS + ACT)) - y).pow(2).mean()
        def sample() -> tuple[torch.Tensor, torch.Tensor]:
            loc, raw = actor(obs).chunk(2, -1)
            scale = F.softplus(raw + _SCALE_BIAS) + 0.01
            eps = torch.randn_like(loc)
            u = loc + scale * eps
            logp = (-0.5 * eps.pow(2) - scale.log() - _LOG_NORM
                    - 2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1, keepdim=True)
            return torch.tanh(u), logp

        def min_q(action: torch.Tensor) -> torch.Tensor:
            return q(torch.cat([obs, action], -1).expand(2, BATCH, OBS + ACT)).min(0).values

        a, logp = sample()
        for p in q_params:  # the actor's loss moves the actor only
            p.requires_grad_(False)
        q_pi = min_q(a)
        for p in q_params:
            p.requires_grad_(True)
        actor_loss = (ALPHA * logp - q_pi).mean()
        if SHARED_SAMPLE[0]:  # one sample for the V-target too (leaner, not ours' math)
            v_goal = (q_pi - ALPHA * logp).detach()
        else:
            with torch.no_grad():  # a fresh sample, as TorchRL's SACLoss and ours
                a_v, logp_v = sample()
                v_goal = min_q(a_v) - ALPHA * logp_v
        v_loss = (v(obs) - v_goal).pow(2).mean()
        for opt in opts:
            opt.zero_grad(set_to_none=True)
        (q_loss + v_loss + actor_loss).backward()
        for opt in opts:
            opt.step()
        with torch.no_grad():
            torch._foreach_lerp_(target, online, TAU)

    for _ in range(20):
        update()
    t0 = clock()
    for _ in range(updates):
        update()
    return updates / (clock() - t0)


# -- the benchmark -------------------------------------------------------------------------
def profile(algo: str, steps: int, strategy: str) -> None:
    """Ours ``algo`` under cProfile over the timed window: top 15 by tottime, and a breakdown."""
    prof = cProfile.Profile(clock)  # the window's clock: CPU time unless --clock wall
    span: dict[str, float] = {}

    def window(opening: bool) -> None:
        if opening:
            span["t0"] = clock()
            prof.enable()
        else:
            prof.disable()
            span["t1"] = clock()

    rate, n, share = ours(algo, steps, seed=0, strategy=strategy, window=window)
    wall = span["t1"] - span["t0"]
    print(f"ours {algo.upper()} under cProfile: {rate:.1f} env steps/s over {n} steps "
          f"({wall:.1f} s; profiling slows it), MLflow share of the run {share:.1%}")
    stats = pstats.Stats(prof)
    rows = stats.stats  # type: ignore[attr-defined]  # {(file, line, name): (cc, nc, tt, ct, _)}

    def where(key: tuple[str, int, str]) -> str:
        file, line, name = key
        if file == "~":
            return name
        parts = file.split(os.sep)
        for anchor in ("site-packages", "main"):
            if anchor in parts:
                parts = parts[parts.index(anchor) + 1:]
                break
        return f"{'/'.join(parts[-3:])}:{line}({name})"

    print(f"top 15 by tottime of {wall:.2f} s ({n} steps):")
    print(f"  {'tottime':>8} {'ms/step':>8} {'cumtime':>8} {'ncalls':>8}  function")
    top = sorted(rows.items(), key=lambda kv: kv[1][2], reverse=True)[:15]
    for key, (_cc, nc, tt, ct, _callers) in top:
        print(f"  {tt:8.3f} {1e3 * tt / n:8.3f} {ct:8.3f} {nc:8d}  {where(key)}")
    # Coarse breakdown: cumulative time of a few named places (those that exist now);
    # the top-level lines are disjoint, indented ones are parts of the line above them.
    parts = [(0, "update (loss, backward, Adam, soft update)", "harness/training/update.py",
              "__call__"),
             (1, "losses (forward)", f"harness/training/algos/{algo}.py", "losses"),
             (1, "backward", "torch/_tensor.py", "backward"),
             (1, "optimiser step", "harness/training/ensemble.py", "step"),
             (1, "replay sample", "harness/training/replay_buffer.py", "sample"),
             (0, "rollout (env steps and resets)", "harness/training/rollout.py", "step"),
             (1, "env step (PyBullet, reward, guide)", "envs/env.py", "step"),
             (1, "env reset", "envs/env.py", "reset"),
             (0, "policy (action selection)", "harness/training/acting.py", "explore"),
             (0, "replay add", "harness/training/replay_buffer.py", "add"),
             (0, "episode end (metrics, MLflow)", "harness/training/trainer.py", "_end_episode"),
             (1, "MLflow log_metrics", "harness/store/run_tracker.py", "log_metrics")]
    print("breakdown (cumulative seconds, share of the window, ms per env step):")
    top_level = 0.0
    for depth, label, file, name in parts:
        hits = [v[3] for (f, _line, fn), v in rows.items()
                if fn == name and f.replace(os.sep, "/").endswith(file)]
        if hits:
            ct = max(hits)
            top_level += ct if depth == 0 else 0.0
            label = "  " * depth + label
            print(f"  {label:<44} {ct:7.3f} s {ct / wall:6.1%}  {1e3 * ct / n:6.2f} ms/step")
    rest = wall - top_level
    print(f"  {'rest of the loop (bookkeeping, masks)':<44} {rest:7.3f} s {rest / wall:6.1%}  "
          f"{1e3 * rest / n:6.2f} ms/step")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=400, help="timed env steps per measurement")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--strategy", choices=("random", "dynamic"), default="random",
                        help="ours' action selection (random = the policy alone, as SB3's)")
    parser.add_argument("--profile", action="store_true",
                        help="only ours under cProfile: top 15 functions by tottime")
    parser.add_argument("--algo", choices=("sac", "td3"), default="sac",
                        help="the algorithm --profile runs")
    parser.add_argument("--clock", choices=tuple(CLOCKS), default="cpu",
                        help="what times each window: the process's CPU time (default; "
                        "robust to a loaded machine) or wall time (idle machines only)")
    parser.add_argument("--shared-sample", action="store_true",
                        help="the floor shares one policy sample between the V-target and "
                        "the actor loss (leaner than ours' math)")
    args = parser.parse_args()
    SHARED_SAMPLE[0] = args.shared_sample
    _CLOCK[0] = args.clock
    torch.set_num_threads(1)
    if args.profile:
        profile(args.algo, args.steps, args.strategy)
        return
    _sb3()  # a missing peer fails now, in one line, not after minutes of measuring
    names = ("ours_sac", "sb3_sac", "plain", "ours_td3", "sb3_td3", "env")
    rates: dict[str, list[float]] = {k: [] for k in names}
    shares: dict[str, list[float]] = {"sac": [], "td3": []}

    def measure(name: str, seed: int) -> str:
        if name.startswith("ours_"):
            algo = name[5:]
            rate, n, share = ours(algo, args.steps, seed, args.strategy)
            shares[algo].append(share)
            text = f"{name} {rate:6.1f} env steps/s ({n} steps, MLflow {share:.1%})"
        elif name.startswith("sb3_"):
            rate, n = sb3(name[4:], args.steps, seed)
            text = f"{name} {rate:6.1f} env steps/s ({n} steps)"
        elif name == "plain":
            rate = plain_updates_per_s(args.steps, seed)
            text = f"{name} {rate:6.1f} updates/s ({args.steps} updates)"
        else:
            rate = env_steps_per_s(args.steps, seed)
            text = f"{name} alone {rate:6.0f} steps/s"
        rates[name].append(rate)
        return text

    for i in range(args.repeats):
        order = names if i % 2 == 0 else names[::-1]
        print(f"repeat {i}: " + " | ".join(measure(name, seed=i) for name in order), flush=True)
    med = {k: statistics.median(v) for k, v in rates.items()}
    print(f"median over {args.repeats} repeats, {args.steps} timed steps each, one thread, "
          f"width {WIDTH}, batch {BATCH}, ours' strategy {args.strategy}, "
          f"{args.clock} time:")
    print(f"  ours SAC (env + rollout + update + MLflow):   {med['ours_sac']:6.1f} env steps/s")
    print(f"  SB3 SAC (same env and hyper-parameters):     {med['sb3_sac']:6.1f} env steps/s")
    print(f"  plain-torch SAC-v1 update floor (no env):    {med['plain']:6.1f} updates/s")
    ceiling = 1.0 / (1.0 / med["plain"] + 1.0 / med["env"])
    print(f"  env alone (random actions, no learner):      {med['env']:6.0f} steps/s")
    print(f"  floor + env, nothing else (the ceiling):     {ceiling:6.1f} env steps/s "
          f"= ratio {ceiling / med['plain']:.2f}")
    print(f"  ours TD3:                                    {med['ours_td3']:6.1f} env steps/s")
    print(f"  SB3 TD3:                                     {med['sb3_td3']:6.1f} env steps/s")
    print(f"  MLflow share of ours' wall time: SAC {statistics.median(shares['sac']):.1%}, "
          f"TD3 {statistics.median(shares['td3']):.1%}")
    print(f"train_throughput: ratio={med['ours_sac'] / med['plain']:.2f} "
          f"vs_sb3={med['ours_sac'] / med['sb3_sac']:.2f} "
          f"vs_sb3_td3={med['ours_td3'] / med['sb3_td3']:.2f}")


if __name__ == "__main__":
    main()
