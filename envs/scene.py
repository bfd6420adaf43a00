"""The scene: ground, mobile base, working platform, target and the seeded moving obstacle.

All lengths in metres, world frame: z up, the arm faces +x (its forearm points along +x
at the start pose). See docs/environment.md for why each number is what it is.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from envs.sim import Sim

Vec3 = tuple[float, float, float]

# Mobile base: a 0.5 x 0.5 x 0.4 m box on the ground; the UR5 stands on its top centre.
BASE_BOX_HALF: Vec3 = (0.25, 0.25, 0.20)
BASE_BOX_CENTER: Vec3 = (0.0, 0.0, 0.20)
ROBOT_BASE: Vec3 = (0.0, 0.0, 0.40)
# Working platform: 0.7 (x) x 1.0 (y) x 0.3 (z) m, 10 cm in front of the base box.
PLATFORM_HALF: Vec3 = (0.35, 0.50, 0.15)
PLATFORM_CENTER: Vec3 = (0.70, 0.0, 0.15)
PLATFORM_TOP = PLATFORM_CENTER[2] + PLATFORM_HALF[2]
# The default (fixed) target rests on the platform; y matches the flange's offset at the
# start pose so the reach is mostly forward and down (0.52 m from the start EE).
TARGET_XY: tuple[float, float] = (0.65, 0.10)
# randomize_target draws the target's x, y uniformly from this rectangle on the platform.
TARGET_XY_LOW: tuple[float, float] = (0.50, -0.20)
TARGET_XY_HIGH: tuple[float, float] = (0.75, 0.30)
# Region of the obstacle's centre. Its lowest point (centre z - R = 0.40 m with R = 0.25)
# stays 10 cm above the platform, just above the target's top (0.38 m), so the target is
# never covered, but the sphere sweeps through the space the forearm and wrist occupy
# between the start pose and the target.
OBSTACLE_LOW: Vec3 = (0.40, -0.70, 0.65)
OBSTACLE_HIGH: Vec3 = (0.85, 0.70, 1.05)
SPAWN_CLEARANCE = 0.10  # m between the arm and the obstacle's surface at reset
SPAWN_TRIES = 100

RED = (0.9, 0.1, 0.1, 1.0)
PURPLE = (0.55, 0.2, 0.75, 0.85)
GREY = (0.35, 0.35, 0.4, 1.0)
WOOD = (0.7, 0.55, 0.35, 1.0)


class MovingObstacle:
    """Kinematics of the wandering sphere (plain Python: it runs every step).

    The nominal velocity has constant magnitude ``speed`` (m/s); each step adds Gaussian
    noise N(0, noise²) per axis (m/s) that does not accumulate. The centre reflects
    specularly at the walls of the box ``[low, high]`` (position mirrored, the nominal
    velocity's component flipped).
    """

    def __init__(self, low: Vec3, high: Vec3, speed: float, noise: float) -> None:
        self.low = tuple(float(x) for x in low)
        self.high = tuple(float(x) for x in high)
        if len(self.low) != 3 or len(self.high) != 3:
            raise ValueError(f"obstacle region needs two 3-vectors, got {low}, {high}")
        if any(h < lo for lo, h in zip(self.low, self.high, strict=True)):
            raise ValueError(f"obstacle region high {high} is below low {low}")
        self.speed = float(speed)
        self.noise = float(noise)
        self.position = [(lo + h) / 2 for lo, h in zip(self.low, self.high, strict=True)]
        self.velocity = [0.0, 0.0, 0.0]  # nominal velocity (m/s), |velocity| == speed
        self._rng = np.random.default_rng(0)

    def reset(self, rng: np.random.Generator) -> None:
        """Draw a uniform start position in the box and a uniform direction."""
        self._rng = rng
        self.position = rng.uniform(self.low, self.high).tolist()
        direction = rng.normal(size=3)
        self.velocity = (self.speed * direction / np.linalg.norm(direction)).tolist()

    def step(self, dt: float) -> list[float]:
        """Move one step of ``dt`` seconds; returns the new centre."""
        noise = self._rng.normal(0.0, self.noise, 3).tolist() if self.noise else (0.0, 0.0, 0.0)
        pos, vel = self.position, self.velocity
        for i in range(3):
            x = pos[i] + (vel[i] + noise[i]) * dt
            lo, hi = self.low[i], self.high[i]
            if x < lo or x > hi:
                x = 2 * lo - x if x < lo else 2 * hi - x
                vel[i] = -vel[i]
                x = min(max(x, lo), hi)  # a step longer than the box (never by default)
            pos[i] = x
        return pos


@dataclass(frozen=True)
class SceneConfig:
    """What varies between scenes; the defaults are the paper's setting."""

    target_radius: float = 0.04
    obstacle_radius: float = 0.25
    obstacle_speed: float = 0.35  # m/s
    obstacle_noise: float = 0.02  # m/s, per axis per step
    obstacle_enabled: bool = True
    obstacle_low: Vec3 = OBSTACLE_LOW
    obstacle_high: Vec3 = OBSTACLE_HIGH
    randomize_target: bool = False


class Scene:
    """Builds the static bodies and owns the target and the moving obstacle."""

    def __init__(self, sim: Sim, cfg: SceneConfig) -> None:
        self.sim = sim
        self.cfg = cfg
        self.ground = sim.plane()
        self.base_box = sim.box(BASE_BOX_HALF, BASE_BOX_CENTER, GREY)
        self.platform = sim.box(PLATFORM_HALF, PLATFORM_CENTER, WOOD)
        self.target_position: Vec3 = (*TARGET_XY, PLATFORM_TOP + cfg.target_radius)
        # Visual only: the end-effector must be able to enter it.
        self.target = sim.sphere(cfg.target_radius, self.target_position, RED, collision=False)
        self.obstacle_motion = MovingObstacle(
            cfg.obstacle_low, cfg.obstacle_high, cfg.obstacle_speed, cfg.obstacle_noise
        )
        self.obstacle: int | None = None
        if cfg.obstacle_enabled:
            self.obstacle = sim.sphere(
                cfg.obstacle_radius, self.obstacle_motion.position, PURPLE, collision=True
            )

    def reset(self, rng: np.random.Generator, arm_body: int, arm_links: frozenset[int]) -> None:
        """Place the target (drawn if randomised) and the obstacle clear of the arm."""
        if self.cfg.randomize_target:
            x, y = rng.uniform(TARGET_XY_LOW, TARGET_XY_HIGH).tolist()
            self.target_position = (x, y, PLATFORM_TOP + self.cfg.target_radius)
            self.sim.move(self.target, self.target_position)
        if self.obstacle is None:
            return
        for _ in range(SPAWN_TRIES):
            self.obstacle_motion.reset(rng)
            self.sim.move(self.obstacle, self.obstacle_motion.position)
            if self.sim.min_distance(arm_body, arm_links, self.obstacle) >= SPAWN_CLEARANCE:
                break

    def step(self, dt: float) -> None:
        """Advance the obstacle by one environment step."""
        if self.obstacle is not None:
            self.sim.move(self.obstacle, self.obstacle_motion.step(dt))
