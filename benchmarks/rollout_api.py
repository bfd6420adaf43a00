"""What TorchRL's env API costs the rollout: array-level steps vs ``step_and_maybe_reset``.

K members' envs (default 10, the standard profile's configuration on the kinematic arm,
whose step is the cheapest, so the API's share is the largest) are stepped under uniform
random actions two ways, alternately, in one process and one thread, each timed in CPU
time over ``--frames`` frames (episodes reset when they end):

- **arrays**: ``MemberEnvs.step_members`` on a numpy action, resetting ended members
  with ``reset_members`` (the rollout before it went through TorchRL);
- **tensordict**: ``EnvBase.step_and_maybe_reset`` on a root tensordict holding the action
  (what ``harness.training.rollout.LockStepRollout`` does, and TorchRL's ``Collector``).

The difference a frame, divided by K, is the API's cost a member-step; the issue's bound
is 5 % of a member-step (≈ 0.4–1 ms on these machines, ``benchmarks/loop_cost.py``).

    .venv/bin/python benchmarks/rollout_api.py [--k 10] [--frames 600] [--repeats 3]
        [--arm kinematic]

Last line: ``rollout_api: extra_ms_per_member_step=<tensordict − arrays, per member>``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from harness.config import make_config
from harness.training.population_env import MemberEnvs


def arrays(env: MemberEnvs, rng: np.random.Generator, frames: int) -> float:
    """CPU seconds of ``frames`` array-level frames."""
    k = env.batch_size[0]
    env.reset_members(np.ones(k, dtype=bool))
    t0 = time.process_time()
    for _ in range(frames):
        action = rng.uniform(-1.0, 1.0, (k, env.act_dim)).astype(np.float32)
        _, terminated, truncated, _ = env.step_members(action)
        done = terminated | truncated
        if done.any():
            env.reset_members(done)
    return time.process_time() - t0


def tensordict(env: MemberEnvs, rng: np.random.Generator, frames: int) -> float:
    """CPU seconds of ``frames`` tensordict frames (``step_and_maybe_reset``)."""
    k = env.batch_size[0]
    root = env.reset()
    t0 = time.process_time()
    for _ in range(frames):
        action = rng.uniform(-1.0, 1.0, (k, env.act_dim)).astype(np.float32)
        root.set("action", torch.from_numpy(action))
        _, root = env.step_and_maybe_reset(root)
    return time.process_time() - t0


def step_reset(env: MemberEnvs, rng: np.random.Generator, frames: int) -> float:
    """CPU seconds of ``frames`` tensordict frames as the rollout takes them: ``step``,
    then ``reset`` with a ``_reset`` mask on the next state when an episode ended."""
    k = env.batch_size[0]
    root = env.reset()
    t0 = time.process_time()
    for _ in range(frames):
        action = rng.uniform(-1.0, 1.0, (k, env.act_dim)).astype(np.float32)
        root.set("action", torch.from_numpy(action))
        nxt = env.step(root).get("next")
        done = nxt.get("done")
        if bool(done.any()):
            nxt.set("_reset", done)
            nxt = env.reset(nxt)
        root = nxt
    return time.process_time() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--k", type=int, default=10)
    parser.add_argument("--frames", type=int, default=600)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--arm", default="kinematic", choices=("kinematic", "dynamic"))
    args = parser.parse_args()
    torch.set_num_threads(1)
    configs = [make_config("td3", "standard", seed=s, strategy="dynamic",
                           env_options={"arm": args.arm}) for s in range(args.k)]
    env = MemberEnvs(configs, [0] * args.k)
    rng = np.random.default_rng(0)
    times: dict[str, list[float]] = {"arrays": [], "tensordict": [], "step+reset": []}
    for r in range(args.repeats):
        sides = [("arrays", arrays), ("tensordict", tensordict), ("step+reset", step_reset)]
        for name, run in sides if r % 2 == 0 else sides[::-1]:
            times[name].append(1e3 * run(env, rng, args.frames) / args.frames)
        print(f"repeat {r}: " + ", ".join(f"{n} {v[-1]:.3f} ms a frame" for n, v in times.items())
              + f" (K = {args.k})", flush=True)
    env.close()
    a, t = statistics.median(times["arrays"]), statistics.median(times["tensordict"])
    extra = (t - a) / args.k
    print(f"K = {args.k}, {args.arm} arm: arrays {a:.3f} ms a frame, tensordict {t:.3f} ms "
          f"(×{t / a:.2f}); the API adds {extra:.4f} ms a member-step (CPU, median of "
          f"{args.repeats})")
    print(f"rollout_api: extra_ms_per_member_step={extra:.4f}")


if __name__ == "__main__":
    main()
