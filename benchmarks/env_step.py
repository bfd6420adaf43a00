"""Env steps/s against a bare PyBullet loop doing the same sub-steps and distance queries.

Both run in one process on the same world (the env's own client and bodies), with the
same pre-drawn random actions, from the same start pose, alternating round by round so
a noisy machine slows both alike. The bare loop does only what any env with this
observation must do: the velocity command, the sub-steps, the obstacle's move, the three
closest-point queries and the joint/end-effector reads. Everything else the env does
(Jacobian and guide, reward terms, bookkeeping, the gymnasium wrappers of ``gym.make``)
is the overhead measured.

    .venv/bin/python benchmarks/env_step.py [--rounds 5] [--steps 300]

Times are CPU seconds of this process (``time.process_time``), so other processes on a
shared machine distort them less than wall-clock time; the ratio is the median of the
per-round ratios. Last line: ``env_step: ratio=<env/bare>``.
"""

from __future__ import annotations

import argparse
import statistics
import time

import gymnasium as gym
import numpy as np
import pybullet as pb

import envs  # noqa: F401  (registers the env id)
from envs.sim import MAX_DISTANCE


def bare_loop(env, actions: np.ndarray, seed: int) -> float:
    """Run the bare PyBullet loop over ``actions``; returns seconds.

    The obstacle follows a path of the env's own kinematics, drawn before the clock
    starts, so the distance queries see the same geometry as in the env.
    """
    u = env.unwrapped
    cid, robot, joints = u.sim.client_id, u.robot.body, u.robot.joint_indices
    ee, n_sub = u.robot.ee_link, u.sim.n_substeps
    vlim, forces = u.robot.velocity_limits, u.robot.effort_limits
    ob, ground, platform = u.scene.obstacle, u.scene.ground, u.scene.platform
    motion = u.scene.obstacle_motion
    motion.reset(np.random.default_rng(seed))
    path = [list(motion.step(u.dt)) for _ in range(len(actions))]
    for j, q in zip(joints, u.robot.start_pose, strict=True):
        pb.resetJointState(robot, j, float(q), 0.0, physicsClientId=cid)
    quat = (0.0, 0.0, 0.0, 1.0)
    t0 = time.process_time()
    for a, pos in zip(actions, path, strict=True):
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


def env_loop(env, actions: np.ndarray, seed: int) -> float:
    """Run the env over ``actions`` (one episode from reset); returns seconds."""
    env.reset(seed=seed)
    t0 = time.process_time()
    for a in actions:
        _, _, terminated, truncated, _ = env.step(a)
        if terminated or truncated:
            env.reset()
    return time.process_time() - t0


def main() -> None:
    """Alternate env and bare rounds; print per-round rates and the median ratio."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=7)
    parser.add_argument("--steps", type=int, default=300, help="steps per round and loop")
    args = parser.parse_args()

    env = gym.make("UR5DynamicObstacle-v0")
    rng = np.random.default_rng(0)
    env_rates, bare_rates = [], []
    for r in range(args.rounds):
        actions = rng.uniform(-1.0, 1.0, size=(args.steps, 6)).astype(np.float32)
        # Alternate which goes first so neither always gets the warmer cache.
        order = ("env", "bare") if r % 2 == 0 else ("bare", "env")
        for which in order:
            if which == "env":
                env_rates.append(args.steps / env_loop(env, actions, seed=r))
            else:
                env.reset(seed=r)
                bare_rates.append(args.steps / bare_loop(env, actions, seed=r))
        print(
            f"round {r}: env {env_rates[-1]:7.1f} steps/s   bare {bare_rates[-1]:7.1f} steps/s"
            f"   ratio {env_rates[-1] / bare_rates[-1]:.3f}"
        )
    env.close()
    env_med, bare_med = statistics.median(env_rates), statistics.median(bare_rates)
    ratios = [e / b for e, b in zip(env_rates, bare_rates, strict=True)]
    print(f"median (CPU time): env {env_med:.1f} steps/s, bare {bare_med:.1f} steps/s")
    print(f"env_step: ratio={statistics.median(ratios):.2f}")


if __name__ == "__main__":
    main()
