"""``UR5DynamicObstacle-v0``: a UR5 reaching a fixed target past a moving sphere (SPEC §1-4).

Composed as panda-gym's ``RobotTaskEnv``: a robot (:class:`envs.ur5.UR5`, the velocity
command), a task (:class:`envs.task.ReachTask`: the scene, the distances, the reward and
the success rule) and the options (:class:`envs.options.EnvOptions`, checked once).
``step`` only delegates: robot (velocity command) → sim (sub-steps) → task (the ball) →
observation → reward terms → reward → the episode's end. With ``arm="kinematic"`` the
first two are one: the robot integrates the command itself, and PyBullet is only queried.
"""

from __future__ import annotations

import math
from typing import Any

import gymnasium as gym
import numpy as np

from envs import rewards
from envs.guide import guide_action
from envs.options import (
    ACTION_SCALES,
    ARMS,
    TABLE1_VELOCITY,
    EnvOptions,
    check_options,
    option_defaults,
)
from envs.scene import ROBOT_BASE
from envs.sim import MAX_DISTANCE, Sim
from envs.task import ReachTask
from envs.ur5 import UR5

__all__ = ["ACTION_SCALES", "ARMS", "INFO_KEYS", "RENDER_SIZE", "TABLE1_VELOCITY",
           "EnvOptions", "UR5DynamicObstacleEnv", "check_options", "option_defaults"]

INFO_KEYS = (
    "guide",
    "r_target",
    "r_obstacle",
    "r_energy",
    "r_time",
    "episode_return",
    "success",
    "reached",
    "collided",
    "d_target",
)
RENDER_SIZE = (320, 240)  # width, height
CAMERA = {"eye": (0.9, -2.0, 1.5), "target": (0.4, 0.0, 0.55), "fov": 50.0, "near": 0.05,
          "far": 10.0}


class UR5DynamicObstacleEnv(gym.Env):
    """Gymnasium env of the paper's task on PyBullet.

    Observation (float32, 12): q1..q6 (rad), end-effector x, y, z (m), d_target (m),
    d_obstacle1 (m, arm ↔ moving sphere), d_obstacle2 (m, arm ↔ ground and platform);
    distances clipped at 0 (penetration) and at ``envs.sim.MAX_DISTANCE``.
    Action (float32, 6) in [-1, 1]: joint i turns at a_i × its velocity scale (the URDF
    velocity limit, or 2π rad/s with ``action_scale="table1"``).

    Keyword arguments: the fields of :class:`envs.options.EnvOptions` (their meaning in
    docs/environment.md "Constructor kwargs"). Every one is checked (``ValueError``
    naming it); :func:`check_options` runs the same checks without building a world.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(self, **options: Any) -> None:
        o = self.options = EnvOptions.of(options)
        self.reward_subset, self.return_cap, self.action_scale = (
            o.reward_subset, o.return_cap, o.action_scale)
        self.arm, self.render_mode, self.reward_params = o.arm, o.render_mode, o.reward_params
        self.max_steps, self.max_return = int(o.max_steps), float(o.max_return)
        self.dt = float(o.dt)
        self.guide_gain, self.guide_damping = float(o.guide_gain), float(o.guide_damping)
        self.target_radius = float(o.target_radius)
        self._terminate_at_cap = o.return_cap == "terminate"
        self._kinematic = o.arm == "kinematic"

        self.sim = Sim(o.physics_hz, o.n_substeps)
        try:
            scale = None if o.action_scale == "urdf" else [TABLE1_VELOCITY] * 6
            self.robot = UR5(self.sim, ROBOT_BASE, velocity_scale=scale,
                             visual=o.render_mode is not None)
            self.task = ReachTask(self.sim, self.robot, o)
        except Exception:
            self.sim.close()  # a failed build must not leak the client
            raise
        self.scene = self.task.scene
        # The guide normalises by the same scale the robot applies, so executing the
        # guide's action turns the joints by its Δq whatever action_scale is.
        self._vscale = self.robot.velocity_scale.tolist()

        self.action_space = gym.spaces.Box(-1.0, 1.0, shape=(6,), dtype=np.float32)
        big = MAX_DISTANCE
        obs_low = np.concatenate([self.robot.lower - 0.1, [-big, -big, -big], [0.0, 0.0, 0.0]])
        obs_high = np.concatenate([self.robot.upper + 0.1, [big, big, big], [big, big, big]])
        self.observation_space = gym.spaces.Box(
            obs_low.astype(np.float32), obs_high.astype(np.float32), dtype=np.float32
        )

        self._base_seed: int | None = None
        self._episode = 0  # index the next reset will use
        self._reset_state()

    # ------------------------------------------------------------------ episode state
    def _reset_state(self) -> None:
        self._steps = 0
        self._return = 0.0
        self._reached = False
        self._collided = False
        self._done = True

    @property
    def episode_index(self) -> int:
        """Index (within the seeded sequence) of the episode now running."""
        return self._episode - 1

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Start an episode. Its randomness is ``default_rng([base_seed, episode])``.

        ``seed`` sets the base seed and the episode counter to 0; ``options={"episode": k}``
        sets the counter, so episode k of a seeded sequence can be replayed on its own.
        """
        super().reset(seed=seed)
        if seed is not None:
            if int(seed) < 0:
                raise ValueError(f"seed must be >= 0, got {seed}")
            self._base_seed, self._episode = int(seed), 0
        elif self._base_seed is None:
            self._base_seed = int(self.np_random.integers(2**62))
        if options and "episode" in options:
            k = int(options["episode"])
            if k < 0:
                raise ValueError(f"options['episode'] must be >= 0, got {k}")
            self._episode = k
        rng = np.random.default_rng([self._base_seed, self._episode])
        self._episode += 1

        self.robot.reset()
        self.task.reset(rng)
        self._reset_state()
        self._done = False
        obs = self._observe()
        return obs, self._info(dict.fromkeys(rewards.TERMS, 0.0))

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one normalised joint-velocity action for ``dt`` seconds.

        The episode ends truncated at ``max_steps``, and at the return cap terminated
        (``return_cap="terminate"``) or truncated (``"truncate"``).
        """
        act = self._checked(action)
        if self._kinematic:
            self.robot.drive_kinematic(act, self.dt)
        else:
            self.robot.apply_action(act)
            self.sim.step()
        self.task.step(self.dt)
        obs = self._observe()
        self._steps += 1

        terms = self.task.compute_terms(self._d_target, self._d1, self._d2, math.hypot(*act))
        reward, capped = rewards.cap_reward(
            self.task.compute_reward(terms), self._return, self.max_return)
        # At the cap the return is set, not summed, so it reads exactly max_return.
        self._return = self.max_return if capped else self._return + reward
        terminated = capped and self._terminate_at_cap
        truncated = not terminated and (capped or self._steps >= self.max_steps)
        self._done = terminated or truncated
        return obs, float(reward), terminated, truncated, self._info(terms)

    def _checked(self, action: Any) -> list[float]:
        """The action as 6 floats in [-1, 1]; out-of-range values saturate."""
        arr = np.asarray(action, dtype=np.float64)
        if arr.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {arr.shape}")
        act = arr.tolist()
        if not all(map(math.isfinite, act)):
            raise ValueError(f"action must be finite (no NaN/inf), got {act}")
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        return [min(max(x, -1.0), 1.0) for x in act]

    # ------------------------------------------------------------------ observation
    def _observe(self) -> np.ndarray:
        """Read the state once; also refreshes the guide and the episode flags."""
        q, ee = self.robot.read()
        self._d_target, raw1, raw2 = self.task.distances(ee)
        self._collided |= self.task.is_collision(raw1, raw2)
        self._reached |= self.task.is_reached(self._d_target)
        self._d1, self._d2 = max(raw1, 0.0), max(raw2, 0.0)
        self._guide = guide_action(
            self.robot.jacobian(q), ee, self.task.target_position, self.dt, self._vscale,
            self.guide_gain, self.guide_damping,
        )  # fmt: skip
        return np.array([*q, *ee, self._d_target, self._d1, self._d2], dtype=np.float32)

    def _info(self, terms: dict[str, float]) -> dict[str, Any]:
        return {
            "guide": self._guide,  # a fresh array every step, never mutated
            "r_target": float(terms["target"]),
            "r_obstacle": float(terms["obstacle"]),
            "r_energy": float(terms["energy"]),
            "r_time": float(terms["time"]),
            "episode_return": float(self._return),
            "success": 1.0 if self.task.is_success(self._return) else 0.0,
            "reached": 1.0 if self._reached else 0.0,
            "collided": 1.0 if self._collided else 0.0,
            "d_target": float(self._d_target),
        }

    # ------------------------------------------------------------------ render / close
    def render(self) -> np.ndarray | None:
        """An RGB image (240, 320, 3) uint8 from a fixed camera (headless tiny renderer)."""
        if self.render_mode != "rgb_array":
            return None
        return self.sim.camera_image(RENDER_SIZE, **CAMERA)

    def close(self) -> None:
        """Release the PyBullet client."""
        self.sim.close()
