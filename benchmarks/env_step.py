"""Env steps/s per arm physics mode, against a bare PyBullet loop of the same physics.

Each mode (``MODES``: today's 12 dynamics sub-steps, 4, 1, and the kinematic arm) runs in
one process on its own world, with the same pre-drawn random actions, from the same
start pose, the modes and the two loops alternating round by round so a noisy machine
slows all alike. The bare loop does only what any env with this observation and this
physics must do: the velocity command and the sub-steps (kinematic: one joint-state set
of a path integrated before the clock starts), the obstacle's move, the three
closest-point queries and the joint/end-effector reads. Everything else the env does
(Jacobian and guide, reward terms, bookkeeping, the gymnasium wrappers of ``gym.make``)
is the overhead measured. ``step12`` is ``stepSimulation`` alone, 12 times: today's
dynamics per env step, the yardstick of every mode.

    .venv/bin/python benchmarks/env_step.py [--rounds 7] [--steps 300] [--modes ...]

Times are CPU seconds of this process (``time.process_time``), so other processes on a
shared machine distort them less than wall-clock time; figures are medians over rounds.
``ratio`` is env steps/s over bare steps/s (≤ 1; the env's own overhead), as before the
modes existed. Last line: ``env_step: ratio=<dynamic-12's ratio> kinematic=<dynamic-12
env µs / kinematic env µs>x`` (the kinematic arm's speed-up of the whole env step).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Sequence

import gymnasium as gym
import numpy as np
import pybullet as pb

import envs  # noqa: F401  (registers the env id)
from envs.sim import MAX_DISTANCE

# Mode name -> env kwargs. dt 0.05 s: physics_hz 240/80/20 = 12/4/1 sub-steps per step.
MODES: dict[str, dict[str, object]] = {
    "dynamic-12": {},
    "dynamic-4": {"physics_hz": 80},
    "dynamic-1": {"physics_hz": 20},
    "kinematic": {"arm": "kinematic"},
}
TODAY_SUBSTEPS = 12


def _kinematic_path(u, actions: np.ndarray) -> list[list[list[float]]]:
    """The joint positions the kinematic arm takes under ``actions``, from the start pose."""
    r = u.robot
    q = np.asarray(r.start_pose, dtype=float)
    path = []
    for a in actions:
        v = np.clip(np.clip(a, -1, 1) * r.velocity_scale, -r.velocity_limits, r.velocity_limits)
        q = np.clip(q + v * u.dt, r.lower, r.upper)
        path.append([[x] for x in q.tolist()])
    return path


def bare_loop(env, actions: np.ndarray, seed: int) -> float:
    """Run the bare PyBullet loop of ``env``'s physics over ``actions``; returns seconds.

    The obstacle (and a kinematic arm) follow paths drawn before the clock starts, so the
    distance queries see the same geometry as in the env.
    """
    u = env.unwrapped
    cid, robot, joints = u.sim.client_id, u.robot.body, u.robot.joint_indices
    ee, n_sub = u.robot.ee_link, u.sim.n_substeps
    vlim, forces = u.robot.velocity_limits, u.robot.effort_limits
    ob, ground, platform = u.scene.obstacle, u.scene.ground, u.scene.platform
    motion = u.scene.obstacle_motion
    motion.reset(np.random.default_rng(seed))
    path = [list(motion.step(u.dt)) for _ in range(len(actions))]
    arm = _kinematic_path(u, actions) if u.arm == "kinematic" else None
    zero = [[0.0]] * 6
    for j, q in zip(joints, u.robot.start_pose, strict=True):
        pb.resetJointState(robot, j, float(q), 0.0, physicsClientId=cid)
    quat = (0.0, 0.0, 0.0, 1.0)
    t0 = time.process_time()
    for t, (a, pos) in enumerate(zip(actions, path, strict=True)):
        if arm is not None:
            pb.resetJointStatesMultiDof(robot, joints, arm[t], zero, physicsClientId=cid)
        else:
            pb.setJointMotorControlArray(
                robot, joints, pb.VELOCITY_CONTROL, targetVelocities=(a * vlim).tolist(),
                forces=forces, physicsClientId=cid,
            )  # fmt: skip
            for _ in range(n_sub):
                pb.stepSimulation(physicsClientId=cid)
        pb.resetBasePositionAndOrientation(ob, pos, quat, physicsClientId=cid)
        for body in (ob, ground, platform):
            pb.getClosestPoints(robot, body, MAX_DISTANCE, physicsClientId=cid)
        pb.getJointStates(robot, joints, physicsClientId=cid)
        pb.getLinkState(robot, ee, computeForwardKinematics=1, physicsClientId=cid)
    return time.process_time() - t0


def step12_loop(env, steps: int) -> float:
    """``stepSimulation`` alone, ``TODAY_SUBSTEPS`` times per env step; returns seconds."""
    u = env.unwrapped
    cid = u.sim.client_id
    u.robot.reset()
    t0 = time.process_time()
    for _ in range(steps * TODAY_SUBSTEPS):
        pb.stepSimulation(physicsClientId=cid)
    return time.process_time() - t0


def env_loop(env, actions: np.ndarray, seed: int) -> float:
    """Run the env over ``actions`` (one episode from reset); returns seconds."""
    env.reset(seed=seed)
    t0 = time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return time.process_time() - t0


def measure(modes: Sequence[str], rounds: int, steps: int) -> dict[str, dict[str, float]]:
    """Median µs per step of each mode's env and bare loop, and of ``step12``.

    Returns ``{mode: {"env": µs, "bare": µs, "ratio": bare µs / env µs}, "step12":
    {"bare": µs}}`` (``ratio``, = env steps/s over bare steps/s, the median of the
    per-round ratios); prints one line per round.
    """
    made = {m: gym.make("UR5DynamicObstacle-v0", **MODES[m]) for m in modes}
    rng = np.random.default_rng(0)
    us: dict[str, dict[str, list[float]]] = {m: {"env": [], "bare": []} for m in modes}
    step12: list[float] = []
    for r in range(rounds):
        actions = rng.uniform(-1.0, 1.0, size=(steps, 6)).astype(np.float32)
        # Rotate the order so no mode or loop always gets the warmer cache.
        jobs = [(m, w) for m in modes for w in ("env", "bare")] + [("step12", "bare")]
        jobs = jobs[r % len(jobs):] + jobs[:r % len(jobs)]
        for mode, which in jobs:
            if mode == "step12":
                step12.append(1e6 * step12_loop(made[modes[0]], steps) / steps)
                continue
            env = made[mode]
            if which == "env":
                sec = env_loop(env, actions, seed=r)
            else:
                env.reset(seed=r)
                sec = bare_loop(env, actions, seed=r)
            us[mode][which].append(1e6 * sec / steps)
        cells = "  ".join(f"{m} {us[m]['env'][-1]:6.0f}/{us[m]['bare'][-1]:4.0f}" for m in modes)
        print(f"round {r} (µs/step env/bare): {cells}  step12 {step12[-1]:4.0f}", flush=True)
    for env in made.values():
        env.close()
    out: dict[str, dict[str, float]] = {"step12": {"bare": statistics.median(step12)}}
    for m in modes:
        ratios = [b / e for e, b in zip(us[m]["env"], us[m]["bare"], strict=True)]
        out[m] = {"env": statistics.median(us[m]["env"]), "bare": statistics.median(us[m]["bare"]),
                  "ratio": statistics.median(ratios)}
    return out


def report(out: dict[str, dict[str, float]], modes: Sequence[str]) -> None:
    """Print the medians per mode, each against ``step12`` (today's dynamics alone)."""
    s12 = out["step12"]["bare"]
    print(f"median (CPU µs per env step); stepSimulation x{TODAY_SUBSTEPS} alone: {s12:.0f} µs")
    for m in modes:
        o = out[m]
        print(f"  {m:<10} env {o['env']:6.0f}  bare {o['bare']:5.0f}  ratio {o['ratio']:.2f}"
              f"  env/step12 {o['env'] / s12:.2f}")


def main() -> None:
    """Measure the modes; print per-round figures, the medians and the summary line."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--steps", type=int, default=300, help="steps per round and loop")
    parser.add_argument("--modes", nargs="+", choices=list(MODES), default=list(MODES))
    args = parser.parse_args()
    modes = list(dict.fromkeys(["dynamic-12", *args.modes]))  # the reference always runs
    out = measure(modes, args.rounds, args.steps)
    report(out, modes)
    kin = out["dynamic-12"]["env"] / out["kinematic"]["env"] if "kinematic" in out else math.nan
    print(f"env_step: ratio={out['dynamic-12']['ratio']:.2f} kinematic={kin:.2f}x")


if __name__ == "__main__":
    main()
