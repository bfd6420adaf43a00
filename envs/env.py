"""``UR5DynamicObstacle-v0``: a UR5 reaching a fixed target past a moving sphere (SPEC §1-4).

``step`` only delegates: robot (velocity command) → sim (sub-steps) → scene (obstacle) →
distances → reward terms → guide for the new state. With ``arm="kinematic"`` the first two
are one: the robot integrates the command itself, and PyBullet is only queried.
"""

from __future__ import annotations

import functools
import inspect
import math
import numbers
from collections.abc import Mapping
from typing import Any

import gymnasium as gym
import numpy as np
import pybullet as pb

from envs import rewards
from envs.guide import guide_action
from envs.scene import OBSTACLE_HIGH, OBSTACLE_LOW, ROBOT_BASE, Scene, SceneConfig
from envs.sim import MAX_DISTANCE, Sim
from envs.ur5 import UR5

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
# What an action of 1 means (docs/readings.md): ``urdf`` = each joint's URDF velocity
# limit; ``table1`` = Table 1's "joints action bound [−2π, 2π]" read as ±2π rad/s.
ACTION_SCALES: tuple[str, ...] = ("urdf", "table1")
TABLE1_VELOCITY = 2.0 * math.pi  # rad/s, every joint, under action_scale="table1"
# How the arm moves (docs/environment.md "Arm physics"): ``dynamic`` = velocity motors
# under PyBullet's dynamics sub-steps; ``kinematic`` = the commanded velocity integrated
# within the URDF limits, no stepSimulation.
ARMS: tuple[str, ...] = ("dynamic", "kinematic")


class UR5DynamicObstacleEnv(gym.Env):
    """Gymnasium env of the paper's task on PyBullet.

    Observation (float32, 12): q1..q6 (rad), end-effector x, y, z (m), d_target (m),
    d_obstacle1 (m, arm ↔ moving sphere), d_obstacle2 (m, arm ↔ ground and platform);
    distances clipped at 0 (penetration) and at ``envs.sim.MAX_DISTANCE``.
    Action (float32, 6) in [-1, 1]: joint i turns at a_i × its velocity scale (the URDF
    velocity limit, or 2π rad/s with ``action_scale="table1"``).

    Args:
        reward_subset: ``all`` | ``target_obstacle`` | ``energy_time`` (paper Table 5).
        max_steps: steps before truncation (paper MAX_STEPS).
        max_return: episode return cap; the step reaching it is clipped and ends the
            episode, as ``return_cap`` says.
        dt: seconds per env step. physics_hz: physics sub-step rate (dt·physics_hz integer).
        obstacle_speed: m/s. obstacle_noise: σ in cm/s, per axis per step.
        obstacle_radius, target_radius: m.
        delta, d_ref1, p, d_ref2: reward constants (cm), Eq. 7-11.
        guide_gain: fraction of the DLS step Δq the guide takes in one env step.
        guide_damping: DLS damping λ (m).
        d_target_floor: R_target guard (cm), see :class:`envs.rewards.RewardParams`.
        randomize_target: draw the target's place on the platform per episode.
        obstacle_enabled: False builds no obstacle (d_obstacle1 reads MAX_DISTANCE).
        obstacle_region: ((x, y, z) low, (x, y, z) high) box of the obstacle's centre.
        r_time_far: ``equation`` | ``prose``, Eq. 11's far branch (docs/readings.md).
        return_cap: ``terminate`` | ``truncate``: how the step reaching ``max_return``
            ends the episode (terminated=True, or truncated=True so a learner bootstraps).
        action_scale: ``urdf`` | ``table1``: a = ±1 is the URDF velocity limit, or ±2π rad/s.
        render_mode: None or ``rgb_array``.
        arm: ``dynamic`` | ``kinematic``: velocity motors under ``dt·physics_hz`` dynamics
            sub-steps, or each joint set to q + v·dt (v and q clipped to the URDF limits)
            with no dynamics step; the obstacle moves the same either way.

    Every argument is checked (``ValueError`` naming it); :func:`check_options` runs the
    same checks without building a PyBullet world.
    """

    metadata = {"render_modes": ["rgb_array"], "render_fps": 20}

    def __init__(
        self,
        reward_subset: str = "all",
        max_steps: int = 300,
        max_return: float = 200.0,
        dt: float = 0.05,
        physics_hz: int = 240,
        obstacle_speed: float = 0.35,
        obstacle_noise: float = 2.0,
        obstacle_radius: float = 0.25,
        target_radius: float = 0.04,
        delta: float = 8.0,
        d_ref1: float = 15.0,
        p: float = 0.5,
        d_ref2: float = 5.0,
        guide_gain: float = 0.5,
        guide_damping: float = 0.05,
        d_target_floor: float = 1.0,
        randomize_target: bool = False,
        obstacle_enabled: bool = True,
        obstacle_region: tuple[tuple[float, float, float], tuple[float, float, float]]
        | None = None,
        r_time_far: str = "equation",
        return_cap: str = "terminate",
        action_scale: str = "urdf",
        render_mode: str | None = None,
        arm: str = "dynamic",
    ) -> None:
        # First statement: locals() holds exactly the arguments here.
        n_sub, self.reward_params, (low, high) = _validate(
            {k: v for k, v in locals().items() if k != "self"}
        )

        self.reward_subset = reward_subset
        self.max_steps = int(max_steps)
        self.max_return = float(max_return)
        self.dt = float(dt)
        self.guide_gain = float(guide_gain)
        self.guide_damping = float(guide_damping)
        self.target_radius = float(target_radius)
        self.render_mode = render_mode
        self.return_cap = return_cap
        self.action_scale = action_scale
        self._terminate_at_cap = return_cap == "terminate"
        self.arm = arm
        self._kinematic = arm == "kinematic"
        self._subset_terms = rewards.SUBSETS[reward_subset]

        self.sim = Sim(physics_hz, n_sub)
        try:
            scale = None if action_scale == "urdf" else [TABLE1_VELOCITY] * 6
            self.robot = UR5(self.sim, ROBOT_BASE, velocity_scale=scale,
                             visual=render_mode is not None)
            self.scene = Scene(
                self.sim,
                SceneConfig(
                    target_radius=target_radius,
                    obstacle_radius=obstacle_radius,
                    obstacle_speed=obstacle_speed,
                    obstacle_noise=obstacle_noise / 100.0,
                    obstacle_enabled=obstacle_enabled,
                    obstacle_low=tuple(low),
                    obstacle_high=tuple(high),
                    randomize_target=randomize_target,
                ),
            )
        except Exception:
            self.sim.close()  # a bad obstacle_region must not leak the client
            raise
        # Arm ↔ base box contact would only ever be base_link resting on its mount.
        self.sim.p.setCollisionFilterPair(
            self.robot.body, self.scene.base_box, self.robot.base_link, -1, 0
        )
        self._links = self.robot.moving_links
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
        self.scene.reset(rng, self.robot.body, self._links)
        self._reset_state()
        self._done = False
        obs = self._observe()
        zero = dict.fromkeys(rewards.TERMS, 0.0)
        return obs, self._info(zero)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        """Apply one normalised joint-velocity action for ``dt`` seconds.

        The episode ends truncated at ``max_steps``, and at the return cap terminated
        (``return_cap="terminate"``) or truncated (``"truncate"``).
        """
        arr = np.asarray(action, dtype=np.float64)
        if arr.shape != (6,):
            raise ValueError(f"action must have shape (6,), got {arr.shape}")
        act = arr.tolist()
        if not all(map(math.isfinite, act)):
            raise ValueError(f"action must be finite (no NaN/inf), got {act}")
        if self._done:
            raise RuntimeError("step() called on a finished episode; call reset() first")
        # Out-of-range actions are accepted and saturate at the velocity limits.
        act = [min(max(x, -1.0), 1.0) for x in act]

        if self._kinematic:
            self.robot.drive_kinematic(act, self.dt)
        else:
            self.robot.apply_action(act)
            self.sim.step()
        self.scene.step(self.dt)
        obs = self._observe()
        self._steps += 1

        terms = rewards.compute_terms(
            self._d_target * 100.0,
            self._d1 * 100.0,
            self._d2 * 100.0,
            math.hypot(*act),
            self.reward_params,
        )
        reward = sum(terms[n] for n in self._subset_terms)
        reward, capped = rewards.cap_reward(reward, self._return, self.max_return)
        # At the cap the return is set, not summed, so it reads exactly max_return.
        self._return = self.max_return if capped else self._return + reward
        terminated = capped and self._terminate_at_cap
        truncated = not terminated and (capped or self._steps >= self.max_steps)
        self._done = terminated or truncated
        return obs, float(reward), terminated, truncated, self._info(terms)

    # ------------------------------------------------------------------ observation
    def _observe(self) -> np.ndarray:
        """Read the state once; also refreshes the guide and the episode flags."""
        q, ee = self.robot.read()
        target = self.scene.target_position
        self._d_target = math.dist(target, ee)
        sim, body, links = self.sim, self.robot.body, self._links
        raw1 = MAX_DISTANCE
        if self.scene.obstacle is not None:
            raw1 = sim.min_distance(body, links, self.scene.obstacle)
        raw2 = min(
            sim.min_distance(body, links, self.scene.ground),
            sim.min_distance(body, links, self.scene.platform),
        )
        self._collided |= raw1 <= 0.0 or raw2 <= 0.0
        self._reached |= self._d_target < self.target_radius
        self._d1, self._d2 = max(raw1, 0.0), max(raw2, 0.0)
        self._guide = guide_action(
            self.robot.jacobian(q), ee, target, self.dt, self._vscale,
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
            "success": 1.0 if rewards.succeeded(self._return) else 0.0,
            "reached": 1.0 if self._reached else 0.0,
            "collided": 1.0 if self._collided else 0.0,
            "d_target": float(self._d_target),
        }

    # ------------------------------------------------------------------ render / close
    def render(self) -> np.ndarray | None:
        """An RGB image (240, 320, 3) uint8 from a fixed camera (headless tiny renderer)."""
        if self.render_mode != "rgb_array":
            return None
        w, h = RENDER_SIZE
        p = self.sim.p
        view = p.computeViewMatrix([0.9, -2.0, 1.5], [0.4, 0.0, 0.55], [0.0, 0.0, 1.0])
        proj = p.computeProjectionMatrixFOV(50.0, w / h, 0.05, 10.0)
        img = p.getCameraImage(w, h, view, proj, renderer=pb.ER_TINY_RENDERER)[2]
        return np.asarray(img, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()

    def close(self) -> None:
        """Release the PyBullet client."""
        self.sim.close()


@functools.cache
def _defaults() -> dict[str, Any]:
    params = inspect.signature(UR5DynamicObstacleEnv.__init__).parameters
    return {name: prm.default for name, prm in params.items() if name != "self"}


def option_defaults() -> dict[str, Any]:
    """Every constructor kwarg of the env and its default (from the signature)."""
    return dict(_defaults())


def check_options(**options: Any) -> None:
    """Check constructor kwargs as the constructor does, without building a PyBullet world.

    Raises ``ValueError`` naming the offending kwarg: an unknown name, a wrong type or a
    bad value (the same messages as ``UR5DynamicObstacleEnv(**options)``).
    """
    defaults = _defaults()
    for name in options:
        if name not in defaults:
            raise ValueError(f"unknown env option {name!r}; the env takes {', '.join(defaults)}")
    _validate({**defaults, **options})


def _validate(
    options: Mapping[str, Any],
) -> tuple[int, rewards.RewardParams, tuple[tuple[float, ...], tuple[float, ...]]]:
    """All the constructor's checks: the sub-step count, the reward constants, the region."""
    _check_types(options)
    o = options
    n_sub = _check_kwargs(
        o["reward_subset"], o["render_mode"], o["max_steps"], o["dt"], o["physics_hz"],
        positive={k: o[k] for k in ("max_return", "dt", "physics_hz", "obstacle_radius",
                                    "target_radius", "guide_gain")},
        non_negative={k: o[k] for k in ("obstacle_speed", "obstacle_noise", "guide_damping")},
    )  # fmt: skip
    for name, choices in (("return_cap", rewards.RETURN_CAP), ("action_scale", ACTION_SCALES),
                          ("arm", ARMS)):
        if o[name] not in choices:
            raise ValueError(f"{name} must be one of {', '.join(choices)}, got {o[name]!r}")
    params = rewards.RewardParams(
        o["delta"], o["d_ref1"], o["p"], o["d_ref2"], o["d_target_floor"], o["r_time_far"]
    )
    return n_sub, params, _check_region(o["obstacle_region"])


def _check_types(options: Mapping[str, Any]) -> None:
    """Each kwarg with a non-None default must have that default's kind (bool, number, str)."""
    for name, default in _defaults().items():
        value = options[name]
        if isinstance(default, bool):
            ok, kind = isinstance(value, bool | np.bool_), "a bool"
        elif isinstance(default, numbers.Real):
            ok = isinstance(value, numbers.Real) and not isinstance(value, bool | np.bool_)
            kind = "a number"
        elif isinstance(default, str):
            ok, kind = isinstance(value, str), "a string"
        else:
            continue
        if not ok:
            raise ValueError(f"{name} must be {kind}, got {value!r}")


def _check_kwargs(
    reward_subset: str,
    render_mode: str | None,
    max_steps: int,
    dt: float,
    physics_hz: float,
    positive: dict[str, float],
    non_negative: dict[str, float],
) -> int:
    """Validate the constructor's arguments; returns the number of physics sub-steps."""
    if reward_subset not in rewards.SUBSETS:
        raise ValueError(
            f"unknown reward_subset {reward_subset!r}; choose from {sorted(rewards.SUBSETS)}"
        )
    if render_mode not in (None, "rgb_array"):
        raise ValueError(f"unsupported render_mode {render_mode!r}; use None or 'rgb_array'")
    if int(max_steps) != max_steps or max_steps < 1:
        raise ValueError(f"max_steps must be a positive integer, got {max_steps}")
    for name, value in positive.items():
        if not (math.isfinite(value) and value > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {value}")
    for name, value in non_negative.items():
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be a finite number >= 0, got {value}")
    n_sub = round(dt * physics_hz)
    if n_sub < 1 or abs(n_sub - dt * physics_hz) > 1e-6:
        raise ValueError(
            f"dt * physics_hz must be a whole number of sub-steps, got {dt * physics_hz}"
        )
    return n_sub


def _check_region(region: Any) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """The obstacle's centre box as (low, high) 3-tuples; the default when None."""
    if region is None:
        return OBSTACLE_LOW, OBSTACLE_HIGH
    try:
        arr = np.asarray(region, dtype=float)
    except (TypeError, ValueError):
        arr = np.empty(0)
    if arr.shape != (2, 3) or not np.isfinite(arr).all():
        raise ValueError(f"obstacle_region must be ((x, y, z) low, (x, y, z) high), got {region}")
    if np.any(arr[1] < arr[0]):
        raise ValueError(f"obstacle_region high {arr[1].tolist()} is below low {arr[0].tolist()}")
    return tuple(arr[0].tolist()), tuple(arr[1].tolist())
