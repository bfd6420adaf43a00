"""The UR5 arm: URDF from ``example-robot-data``, joint velocity control, FK and Jacobian.

Two ways to move it (the env's ``arm`` option): velocity motors that PyBullet's dynamics
sub-steps drive (:meth:`UR5.apply_action`), or kinematic integration of the commanded
velocity, set as the joint state with no dynamics at all (:meth:`UR5.drive_kinematic`).
"""

from __future__ import annotations

import functools
import hashlib
import importlib.metadata
import math
import os
import re
import tempfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pybullet as pb

from envs.sim import Sim

URDF_IN_PACKAGE = "robots/ur_description/urdf/ur5_robot.urdf"
PACKAGE_PREFIX = "package://example-robot-data/"
JOINT_NAMES = (
    "shoulder_pan_joint",
    "shoulder_lift_joint",
    "elbow_joint",
    "wrist_1_joint",
    "wrist_2_joint",
    "wrist_3_joint",
)
EE_LINK_NAME = "ee_link"
# The UR "home" pose: upper arm up, forearm forward (+x), tool pointing down. Far from
# singularities, so the damped-least-squares guide is well conditioned from the start.
START_POSE = (0.0, -math.pi / 2, math.pi / 2, -math.pi / 2, -math.pi / 2, 0.0)


def example_robot_data_share() -> Path:
    """Return the ``share`` folder that ``package://example-robot-data/`` refers to.

    example-robot-data >= 5 ships no importable Python module (only a cmeel prefix), so the
    folder is found from the installed distribution's file list rather than by import.
    """
    try:
        files = importlib.metadata.files("example-robot-data") or []
    except importlib.metadata.PackageNotFoundError as exc:
        raise RuntimeError("the PyPI package 'example-robot-data' is not installed") from exc
    for f in files:
        if str(f).replace("\\", "/").endswith(URDF_IN_PACKAGE):
            urdf = Path(str(f.locate())).resolve()
            # .../share/example-robot-data/robots/ur_description/urdf/ur5_robot.urdf
            return urdf.parents[4]
    raise RuntimeError(f"example-robot-data is installed but has no {URDF_IN_PACKAGE}")


@functools.cache
def ur5_urdf_path(visual: bool = True) -> Path:
    """Path of a copy of ``ur5_robot.urdf`` whose ``package://`` mesh paths are absolute.

    ``visual=False`` drops the ``<visual>`` elements: parsing the visual meshes is 97 % of
    loading the arm (0.27 s vs 0.007 s), and only an env that renders needs them; the
    collision shapes and inertias, hence the physics, are the same.
    Written once per process (atomically, so parallel workers can share the cache file)
    into the temp folder, keyed by the install location.
    """
    share = example_robot_data_share()
    pkg_root = share / "example-robot-data"
    text = (pkg_root / URDF_IN_PACKAGE).read_text()
    text = text.replace(PACKAGE_PREFIX, pkg_root.as_posix() + "/")
    if not visual:
        text = re.sub(r"<visual>.*?</visual>", "", text, flags=re.S)
    key = hashlib.sha1(text.encode()).hexdigest()[:12]
    out_dir = Path(tempfile.gettempdir()) / "ur5_drl_harness"
    out_dir.mkdir(parents=True, exist_ok=True)
    out = out_dir / f"ur5_robot_{key}.urdf"
    if not out.exists():
        tmp = out.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(text)
        os.replace(tmp, out)
    return out


class UR5:
    """A fixed-base UR5 in one PyBullet client, driven by normalised joint velocities.

    Link indices: -1 ``world`` and 0 ``base_link`` are fixed to the base (never counted as
    touching anything); 1..6 are the moving links shoulder..wrist_3, 7 is ``ee_link``
    (a 1 cm box at the flange, also moving); 8 ``tool0`` and 9 ``base`` have no geometry.
    """

    def __init__(
        self,
        sim: Sim,
        base_position: Sequence[float],
        start_pose: Sequence[float] = START_POSE,
        velocity_scale: Sequence[float] | None = None,
        visual: bool = True,
    ) -> None:
        """Load the arm at ``base_position``.

        ``velocity_scale`` (rad/s, 6 values) is the joint velocity that an action of 1
        commands; None uses the URDF's velocity limits. ``visual=False`` loads no visual
        meshes (nothing to render, same physics, 36× faster to build).
        """
        client = sim.p
        self._p = client
        self.body = client.loadURDF(
            str(ur5_urdf_path(visual)),
            basePosition=list(base_position),
            useFixedBase=True,
            flags=pb.URDF_USE_INERTIA_FROM_FILE,
        )
        names = {}
        link_names = {}
        for j in range(client.getNumJoints(self.body)):
            info = client.getJointInfo(self.body, j)
            names[info[1].decode()] = info
            link_names[info[12].decode()] = j
        joints = [names[n] for n in JOINT_NAMES]
        self.joint_indices = [int(info[0]) for info in joints]
        self.lower = np.array([info[8] for info in joints])
        self.upper = np.array([info[9] for info in joints])
        self.effort_limits = [float(info[10]) for info in joints]
        self.velocity_limits = np.array([info[11] for info in joints])
        self.ee_link = link_names[EE_LINK_NAME]
        # Moving links with collision geometry; the fixed ones (-1 world, 0 base_link) are
        # left out of every distance so the arm never "touches" its own mount.
        fixed = {-1, link_names["base_link"]}
        self.moving_links = frozenset(
            j
            for j in range(client.getNumJoints(self.body))
            if j not in fixed and client.getCollisionShapeData(self.body, j)
        )
        self.base_link = link_names["base_link"]
        self.start_pose = np.asarray(start_pose, dtype=float)
        if self.start_pose.shape != (6,):
            raise ValueError(f"start_pose must have 6 values, got {self.start_pose.shape}")
        self._zeros = [0.0] * 6
        scale = self.velocity_limits if velocity_scale is None else velocity_scale
        self.velocity_scale = np.asarray(scale, dtype=float)
        if self.velocity_scale.shape != (6,) or not np.all(self.velocity_scale > 0):
            raise ValueError(f"velocity_scale must be 6 values > 0, got {velocity_scale}")
        self._vscale = self.velocity_scale.tolist()
        self._motors = sim.fast("setJointMotorControlArray")
        self._joint_states = sim.fast("getJointStates")
        self._link_state = sim.fast("getLinkState")
        self._jacobian = sim.fast("calculateJacobian")
        self._reset_states = sim.fast("resetJointStatesMultiDof")
        # Kinematic mode's bounds. A joint with lower > upper (a URDF continuous joint)
        # has no position limit; none of the UR5's six is one.
        limited = self.lower <= self.upper
        self._q_low = np.where(limited, self.lower, -np.inf).tolist()
        self._q_high = np.where(limited, self.upper, np.inf).tolist()
        self._v_max = self.velocity_limits.tolist()

    def reset(self) -> None:
        """Put the arm at its start pose, at rest, with the motors holding zero velocity."""
        for j, q in zip(self.joint_indices, self.start_pose, strict=True):
            self._p.resetJointState(self.body, j, float(q), 0.0)
        self.apply_action(np.zeros(6))

    def apply_action(self, action: Sequence[float]) -> None:
        """Command joint i to turn at ``action[i]`` times ``velocity_scale[i]`` (rad/s).

        PyBullet does not clamp a velocity command to the URDF's limit: the scale alone
        sets the commanded speed, the effort limit how fast the motor gets there.
        """
        self._motors(
            self.body,
            self.joint_indices,
            pb.VELOCITY_CONTROL,
            targetVelocities=[a * v for a, v in zip(action, self._vscale, strict=True)],
            forces=self.effort_limits,
        )

    def drive_kinematic(self, action: Sequence[float], dt: float) -> None:
        """Move every joint by its commanded velocity for ``dt`` seconds, kinematically.

        The velocity ``action[i] · velocity_scale[i]`` is clipped to the URDF velocity
        limit, the position ``q + v·dt`` to the URDF position limits; both are set as the
        joint state (a joint stopped at a limit reads velocity 0). No force, inertia or
        contact acts: the arm goes where it is told, through anything in its way.
        """
        q = [s[0] for s in self._joint_states(self.body, self.joint_indices)]
        positions: list[list[float]] = []
        velocities: list[list[float]] = []
        for qi, a, scale, vmax, lo, hi in zip(
            q, action, self._vscale, self._v_max, self._q_low, self._q_high, strict=True
        ):
            v = min(max(a * scale, -vmax), vmax)
            target = qi + v * dt
            if target < lo or target > hi:
                target, v = (lo if target < lo else hi), 0.0
            positions.append([target])
            velocities.append([v])
        self._reset_states(self.body, self.joint_indices, positions, velocities)

    def read(self) -> tuple[list[float], tuple[float, float, float]]:
        """Joint angles (6) and end-effector position (3), from one query each."""
        q = [s[0] for s in self._joint_states(self.body, self.joint_indices)]
        ee = self._link_state(self.body, self.ee_link, computeForwardKinematics=1)[4]
        return q, ee

    def jacobian(self, q: Sequence[float]) -> tuple[tuple[float, ...], ...]:
        """Positional Jacobian (3 rows of 6) of the end-effector at joint angles ``q``.

        ``ee_link`` has its centre of mass at its frame origin, so local position 0 is the
        frame origin that :meth:`read` reports.
        """
        lin, _ = self._jacobian(
            self.body, self.ee_link, [0.0, 0.0, 0.0], list(q), self._zeros, self._zeros
        )
        return lin
