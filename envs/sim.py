"""One PyBullet client per environment: physics sub-steps, primitive bodies, distances."""

from __future__ import annotations

import functools
from collections.abc import Collection, Sequence

import numpy as np
import pybullet as pb

# Distances are queried up to this far (m); anything farther reads as this value. The
# whole scene fits well inside it, so in practice every query returns a real distance.
MAX_DISTANCE = 5.0


class DirectClient:
    """One DIRECT PyBullet server; ``client.f(...)`` is ``pybullet.f(..., physicsClientId=id)``.

    Our own small stand-in for ``pybullet_utils.BulletClient``: that one builds a new
    partial (running ``inspect``) on every attribute access and always passes
    ``options=''`` to ``connect`` (a printed ``argv[0]=`` line per env); this one binds
    each function once and uses nothing private of PyBullet's.
    """

    def __init__(self) -> None:
        self.client_id: int = pb.connect(pb.DIRECT)
        self._bound: dict[str, functools.partial] = {}

    def __getattr__(self, name: str) -> functools.partial:
        if name.startswith("__"):
            raise AttributeError(name)
        fn = self.__dict__["_bound"].get(name)
        if fn is None:
            fn = functools.partial(getattr(pb, name), physicsClientId=self.client_id)
            self.__dict__["_bound"][name] = fn
        return fn


class Sim:
    """A DIRECT-mode PyBullet world stepped in fixed sub-steps.

    Args:
        physics_hz: physics rate; one sub-step is ``1 / physics_hz`` seconds.
        n_substeps: sub-steps per environment step.
        gravity: z component of gravity (m/s²).
    """

    def __init__(self, physics_hz: float, n_substeps: int, gravity: float = -9.81) -> None:
        self.p = DirectClient()
        self.client_id: int = self.p.client_id
        self.p.setGravity(0.0, 0.0, gravity)
        self.p.setTimeStep(1.0 / physics_hz)
        self.n_substeps = int(n_substeps)
        self._closed = False
        self._step = self.fast("stepSimulation")
        self._closest = self.fast("getClosestPoints")
        self._reset_pose = self.fast("resetBasePositionAndOrientation")

    def fast(self, name: str) -> functools.partial:
        """``pybullet.<name>`` bound to this client once.

        ``BulletClient.__getattr__`` builds a new partial (and runs ``inspect``) on every
        attribute access; the per-step calls use pre-bound ones instead.
        """
        return functools.partial(getattr(pb, name), physicsClientId=self.client_id)

    def step(self) -> None:
        """Advance the physics by one environment step (all sub-steps)."""
        step = self._step
        for _ in range(self.n_substeps):
            step()

    def box(
        self,
        half_extents: Sequence[float],
        position: Sequence[float],
        rgba: Sequence[float],
    ) -> int:
        """A static (mass 0) box with collision and visual shape."""
        col = self.p.createCollisionShape(pb.GEOM_BOX, halfExtents=list(half_extents))
        vis = self.p.createVisualShape(pb.GEOM_BOX, halfExtents=list(half_extents), rgbaColor=rgba)
        return self.p.createMultiBody(0.0, col, vis, list(position))

    def plane(self, rgba: Sequence[float] = (0.85, 0.85, 0.85, 1.0)) -> int:
        """The ground: an infinite static plane at z = 0 (with a large visual slab)."""
        col = self.p.createCollisionShape(pb.GEOM_PLANE)
        vis = self.p.createVisualShape(
            pb.GEOM_BOX,
            halfExtents=[3.0, 3.0, 0.001],
            rgbaColor=rgba,
            visualFramePosition=[0, 0, -0.001],
        )
        return self.p.createMultiBody(0.0, col, vis, [0.0, 0.0, 0.0])

    def sphere(
        self,
        radius: float,
        position: Sequence[float],
        rgba: Sequence[float],
        collision: bool,
    ) -> int:
        """A static sphere moved by pose; with ``collision`` it has geometry for distance
        queries but takes part in no contact (group/mask 0), so it never pushes anything."""
        col = self.p.createCollisionShape(pb.GEOM_SPHERE, radius=radius) if collision else -1
        vis = self.p.createVisualShape(pb.GEOM_SPHERE, radius=radius, rgbaColor=rgba)
        body = self.p.createMultiBody(0.0, col, vis, list(position))
        self.p.setCollisionFilterGroupMask(body, -1, 0, 0)
        return body

    def move(self, body: int, position: Sequence[float]) -> None:
        """Teleport a body (kinematic motion)."""
        self._reset_pose(body, position, (0.0, 0.0, 0.0, 1.0))

    def disable_contact(self, body_a: int, body_b: int, link_a: int, link_b: int) -> None:
        """No contact between ``link_a`` of ``body_a`` and ``link_b`` of ``body_b`` (distance
        queries still see both)."""
        self.p.setCollisionFilterPair(body_a, body_b, link_a, link_b, 0)

    def camera_image(
        self,
        size: tuple[int, int],
        eye: Sequence[float],
        target: Sequence[float],
        fov: float,
        near: float,
        far: float,
    ) -> np.ndarray:
        """An RGB image (height, width, 3) uint8 from a camera at ``eye`` looking at
        ``target`` (z up), drawn by the headless tiny renderer; ``size`` is (width, height)."""
        w, h = size
        view = self.p.computeViewMatrix(list(eye), list(target), [0.0, 0.0, 1.0])
        proj = self.p.computeProjectionMatrixFOV(fov, w / h, near, far)
        img = self.p.getCameraImage(w, h, view, proj, renderer=pb.ER_TINY_RENDERER)[2]
        return np.asarray(img, dtype=np.uint8).reshape(h, w, 4)[:, :, :3].copy()

    def min_distance(self, body_a: int, links_a: Collection[int], body_b: int) -> float:
        """Signed minimum distance (m) between the ``links_a`` of ``body_a`` and ``body_b``.

        One ``getClosestPoints`` call for the whole body (it returns the closest pair per
        link); negative means penetration; ``MAX_DISTANCE`` when nothing is that close.
        ``getClosestPoints`` ignores collision filters, so contact-free bodies still count.
        """
        pts = self._closest(body_a, body_b, MAX_DISTANCE)
        return min([pt[8] for pt in pts if pt[3] in links_a], default=MAX_DISTANCE)

    def close(self) -> None:
        """Disconnect the client (idempotent)."""
        if not self._closed:
            self._closed = True
            try:
                self.p.disconnect()
            except pb.error:
                pass
