"""The task: reach the target on the platform past the moving ball (SPEC §1-4).

The task half of panda-gym's ``RobotTaskEnv`` split: it owns the scene (ground, base,
platform, target, ball), measures the arm against it, and holds the reward
(:meth:`ReachTask.compute_reward`, the subset's sum of the terms
:func:`envs.rewards.compute_terms` defines) and the success rule
(:meth:`ReachTask.is_success`, :func:`envs.rewards.succeeded`). The terms themselves are
defined in :mod:`envs.rewards` only.
"""

from __future__ import annotations

import math

import numpy as np

from envs import rewards
from envs.options import EnvOptions
from envs.scene import Scene, SceneConfig
from envs.sim import MAX_DISTANCE, Sim
from envs.ur5 import UR5

Vec3 = tuple[float, float, float]


class ReachTask:
    """The scene and the rules of one env: distances, reward terms, reward, success.

    Distances are in metres here and converted to the centimetres of
    :mod:`envs.rewards` in :meth:`compute_terms`.
    """

    def __init__(self, sim: Sim, robot: UR5, options: EnvOptions) -> None:
        low, high = options.region
        self.sim = sim
        self.scene = Scene(sim, SceneConfig(
            target_radius=options.target_radius,
            obstacle_radius=options.obstacle_radius,
            obstacle_speed=options.obstacle_speed,
            obstacle_noise=options.obstacle_noise / 100.0,  # cm/s → m/s
            obstacle_enabled=options.obstacle_enabled,
            obstacle_low=tuple(low),
            obstacle_high=tuple(high),
            randomize_target=options.randomize_target,
        ))  # fmt: skip
        # Arm ↔ base box contact would only ever be base_link resting on its mount.
        sim.disable_contact(robot.body, self.scene.base_box, robot.base_link, -1)
        self.body, self.links = robot.body, robot.moving_links
        self.target_radius = float(options.target_radius)
        self.params = options.reward_params
        self.subset_terms = rewards.SUBSETS[options.reward_subset]

    @property
    def target_position(self) -> Vec3:
        """The target's centre (m), fixed within an episode."""
        return self.scene.target_position

    def reset(self, rng: np.random.Generator) -> None:
        """Place the target (drawn if randomised) and the ball clear of the arm."""
        self.scene.reset(rng, self.body, self.links)

    def step(self, dt: float) -> None:
        """Move the ball by one env step."""
        self.scene.step(dt)

    def distances(self, ee: Vec3) -> tuple[float, float, float]:
        """``(d_target, d_obstacle1, d_obstacle2)`` in metres, the last two signed (< 0 is
        penetration): end-effector ↔ target, arm ↔ ball (``MAX_DISTANCE`` with no ball),
        arm ↔ ground and platform."""
        d_target = math.dist(self.scene.target_position, ee)
        sim, body, links, scene = self.sim, self.body, self.links, self.scene
        raw1 = MAX_DISTANCE
        if scene.obstacle is not None:
            raw1 = sim.min_distance(body, links, scene.obstacle)
        raw2 = min(sim.min_distance(body, links, scene.ground),
                   sim.min_distance(body, links, scene.platform))
        return d_target, raw1, raw2

    def is_reached(self, d_target: float) -> bool:
        """The end-effector is inside the target sphere."""
        return d_target < self.target_radius

    @staticmethod
    def is_collision(d_obstacle1: float, d_obstacle2: float) -> bool:
        """The arm touches or penetrates the ball, the ground or the platform."""
        return d_obstacle1 <= 0.0 or d_obstacle2 <= 0.0

    def compute_terms(self, d_target: float, d_obstacle1: float, d_obstacle2: float,
                      a_norm: float) -> dict[str, float]:
        """All four reward terms of one step (distances in m, clipped at 0), any subset."""
        return rewards.compute_terms(
            d_target * 100.0, d_obstacle1 * 100.0, d_obstacle2 * 100.0, a_norm, self.params)

    def compute_reward(self, terms: dict[str, float]) -> float:
        """The step's reward before the cap: the sum of the subset's terms (Table 5)."""
        return sum(terms[n] for n in self.subset_terms)

    @staticmethod
    def is_success(episode_return: float) -> bool:
        """The paper's success (§5.2): the episode's return is above 0."""
        return rewards.succeeded(episode_return)
