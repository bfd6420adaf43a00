"""The arm physics modes side by side: the guide alone, the arm at rest, cost, training.

Modes (``env_step.MODES``): ``dynamic-12`` (today: velocity motors, 12 dynamics
sub-steps per 0.05 s step), ``dynamic-4``, ``dynamic-1`` (``physics_hz`` 80, 20) and
``kinematic`` (``arm="kinematic"``: q + v·dt set as the joint state, no dynamics step).
On the same seeds and scenarios (episodes 0..N-1 of seed 0, reward ``all``):

* guide: the env's guide action alone (blend rate 0) for the paper's 300 steps: mean
  return, steps to the return cap (episodes that hit it), reached %, collided %, and
  how far each mode's episodes are from ``dynamic-12``'s (mean |Δ return|, outcome
  agreement); and whether the obstacle's trajectory is the same as ``dynamic-12``'s;
* rest: zero action for 300 steps: the end effector's largest drift (mm);
* cost: µs per env step against bare PyBullet (``env_step.measure``);
* train (``--train-episodes N``, 0 skips it): ddpg, td3 and sac at the quick profile for
  N episodes in ``dynamic-12`` and ``kinematic`` at each of ``--train-seeds`` (the
  seed-to-seed spread is what a difference between the modes is judged against): mean
  training return and reached % per block of episodes, the last greedy evaluation, and
  a summary of the last block over the seeds.

    .venv/bin/python benchmarks/physics_modes.py [--scenarios 20] [--rounds 5]
        [--train-episodes 200 --train-seeds 0 1 2 --block 40]

Training uses a temporary HARNESS_HOME and MLflow store; nothing else is written.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from env_step import MODES, measure, report  # noqa: E402

from envs.env import UR5DynamicObstacleEnv  # noqa: E402

REFERENCE = "dynamic-12"
ALGOS = ("ddpg", "td3", "sac")


def guide_episodes(mode: str, scenarios: int) -> list[dict[str, object]]:
    """Episodes 0..scenarios-1 of seed 0 driven by the guide alone, with their outcome."""
    env = UR5DynamicObstacleEnv(reward_subset="all", **MODES[mode])
    out = []
    try:
        for k in range(scenarios):
            _, info = env.reset(seed=0, options={"episode": k})
            path, ee, steps, terminated = [], [], 0, False
            done = False
            while not done:
                _, _, terminated, truncated, info = env.step(info["guide"])
                path.append(tuple(env.scene.obstacle_motion.position))
                ee.append(env.robot.read()[1])
                steps, done = steps + 1, terminated or truncated
            out.append({"return": info["episode_return"], "steps": steps, "capped": terminated,
                        "reached": info["reached"], "collided": info["collided"],
                        "path": path, "ee": np.array(ee)})
    finally:
        env.close()
    return out


def rest_drift_mm(mode: str, steps: int = 300) -> float:
    """Largest end-effector distance (mm) from its start under zero action."""
    env = UR5DynamicObstacleEnv(**MODES[mode])
    try:
        env.reset(seed=0)
        start = np.array(env.robot.read()[1])
        drift = 0.0
        for _ in range(steps):
            env.step(np.zeros(6))
            drift = max(drift, float(np.linalg.norm(np.array(env.robot.read()[1]) - start)))
    finally:
        env.close()
    return 1000.0 * drift


def guide_table(modes: list[str], scenarios: int) -> None:
    """Print the guide-alone and at-rest figures per mode."""
    runs = {m: guide_episodes(m, scenarios) for m in modes}
    ref = runs[REFERENCE]
    print(f"guide alone, {scenarios} scenarios (seed 0, reward all, 300 steps):")
    print(f"  mode        return  steps-to-cap  reached  collided  |Δret|  |Δsteps|  EE vs "
          f"{REFERENCE}  same outcome  same obstacle  rest drift")
    for m in modes:
        eps = runs[m]
        capped = [e["steps"] for e in eps if e["capped"]]
        cap = f"{np.mean(capped):5.1f} ({len(capped)})" if capped else "   - (0)"
        pairs = list(zip(eps, ref, strict=True))
        dret = np.mean([abs(e["return"] - r["return"]) for e, r in pairs])
        dsteps = np.mean([abs(e["steps"] - r["steps"]) for e, r in pairs])
        # Mean end-effector distance to the reference's at the same step (common prefix).
        dee = np.mean([np.linalg.norm(e["ee"][:n] - r["ee"][:n], axis=1).mean()
                       for e, r in pairs for n in [min(len(e["ee"]), len(r["ee"]))]])
        same = sum(e["reached"] == r["reached"] and e["collided"] == r["collided"]
                   for e, r in zip(eps, ref, strict=True))
        # The obstacle's path up to the shorter episode (it does not depend on the arm).
        path_ok = all(e["path"][:len(r["path"])] == r["path"][:len(e["path"])]
                      for e, r in zip(eps, ref, strict=True))
        print(f"  {m:<10} {np.mean([e['return'] for e in eps]):7.1f}  {cap:>12}"
              f"  {100 * np.mean([e['reached'] for e in eps]):5.0f} %"
              f"  {100 * np.mean([e['collided'] for e in eps]):6.0f} %"
              f"  {dret:6.2f}  {dsteps:8.1f}  {1000 * dee:8.1f} mm  {same:>6}/{len(eps)}"
              f"  {'yes' if path_ok else 'NO':>13}"
              f"  {rest_drift_mm(m):7.3f} mm", flush=True)


def train_curves(episodes: int, block: int, seeds: list[int]) -> None:
    """Train each algorithm in both modes at each seed; print the curves and a summary."""
    home = tempfile.mkdtemp(prefix="physics_modes_")
    os.environ["HARNESS_HOME"] = home
    os.environ.pop("MLFLOW_TRACKING_URI", None)
    from mlflow.tracking import MlflowClient

    from harness.config import make_config
    from harness.training.runner import train

    uri = f"sqlite:///{home}/mlflow.db"
    print(f"training, quick profile, {episodes} episodes; per block of {block}: "
          "mean return / reached %; last greedy eval return / reached rate; wall time")
    last: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for algo in ALGOS:
        for seed in seeds:
            for mode in (REFERENCE, "kinematic"):
                rows: list[dict[str, float]] = []
                config = make_config(algo, "quick", seed=seed, episodes=episodes,
                                     eval_every=episodes, gif=False,
                                     env_options=dict(MODES[mode]))
                result = train(config, experiment="physics_modes", tracking_uri=uri,
                               on_episode=lambda _ep, row, rows=rows: rows.append(row))
                ret = np.array([r["return"] for r in rows])
                reach = np.array([r["reached"] for r in rows])
                blocks = "  ".join(
                    f"{ret[i:i + block].mean():6.1f}/{100 * reach[i:i + block].mean():3.0f}"
                    for i in range(0, len(rows), block))
                client = MlflowClient(uri)
                ev = [client.get_metric_history(result.run_id, f"eval/{k}")
                      for k in ("return", "reached_rate")]
                ev_txt = "/".join(f"{h[-1].value:.1f}" if h else "-" for h in ev)
                print(f"  {algo:<4} {mode:<10} s{seed} {result.status:<8} {blocks}  eval "
                      f"{ev_txt}  ({result.wall_s:.0f} s)", flush=True)
                last.setdefault((algo, mode), []).append(
                    (float(ret[-block:].mean()), float(reach[-block:].mean())))
    print(f"last {block} episodes, mean over seeds {seeds} (min..max): return, reached %")
    for (algo, mode), vals in last.items():
        r, h = np.array(vals).T
        print(f"  {algo:<4} {mode:<10} {r.mean():6.1f} ({r.min():.1f}..{r.max():.1f})"
              f"  {100 * h.mean():4.0f} % ({100 * h.min():.0f}..{100 * h.max():.0f})")


def main() -> None:
    """Run the guide, rest, cost and (optionally) training comparisons."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", type=int, default=20, help="0 skips the guide")
    parser.add_argument("--rounds", type=int, default=5,
                        help="cost rounds (env_step.py); 0 skips the cost")
    parser.add_argument("--train-episodes", type=int, default=0, help="0 skips training")
    parser.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1])
    parser.add_argument("--block", type=int, default=10, help="episodes per curve point")
    args = parser.parse_args()
    modes = list(MODES)
    if args.scenarios:
        guide_table(modes, args.scenarios)
    if args.rounds:
        report(measure(modes, args.rounds, 300), modes)
    if args.train_episodes:
        train_curves(args.train_episodes, args.block, args.train_seeds)


if __name__ == "__main__":
    main()
