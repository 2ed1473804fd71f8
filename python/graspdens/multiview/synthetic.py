"""Partial depth views of a mesh from random viewpoints, for tests and benchmarks.

Each view is what a depth camera (:data:`graspdens.scenes.KINECT` intrinsics by default) at a
random position on a sphere around the object sees of it, ray-cast with MuJoCo
(:class:`graspdens._raycast.RayCaster`, as for :mod:`graspdens.scenes`), with Gaussian noise
along each ray, expressed in the camera's own frame (OpenCV axes, sensor at the origin) — the
input of :func:`graspdens.multiview.learn_model`, whose relative poses it does not know.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from .._raycast import RayCaster
from ..conventions import compose_poses, invert_pose, pose_from_matrix
from ..scenes import KINECT, CameraIntrinsics

__all__ = ["SyntheticView", "mesh_views", "relative_poses"]

# The ray caster always has a support box; put the object this far above it, out of every view.
_LIFT = 10.0


@dataclass(frozen=True)
class SyntheticView:
    """``points`` ``(n, 3)`` in the camera frame (metres); ``camera_pose`` ``(7,)`` camera →
    object frame (the ground truth a learner must recover up to the first view's frame);
    ``pixels`` ``(n, 2)`` their ``(u, v)``."""

    points: NDArray[np.float64]
    camera_pose: NDArray[np.float64]
    pixels: NDArray[np.int32]


def _look_at(eye, target, up):
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-6:  # looking along `up`: any perpendicular will do
        x = np.cross(z, [1.0, 0.0, 0.0])
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    m[:3, 3] = eye
    return m


def mesh_views(mesh, count: int, *, seed: int = 0, distance_range=(0.5, 0.8),
               intrinsics: CameraIntrinsics = KINECT, noise: float = 0.001,
               directions: NDArray[np.float64] | None = None) -> list[SyntheticView]:
    """``count`` views of ``mesh`` (a ``trimesh.Trimesh`` in metres) from random directions.

    Camera centres lie at a uniform random distance in ``distance_range`` from the bounding-box
    centre, in uniformly random directions on the sphere (or the given unit ``directions``
    ``(count, 3)``, object frame), looking at the centre with a random roll. ``noise``: standard
    deviation (metres) of the range noise.
    """
    if not isinstance(count, (int, np.integer)) or isinstance(count, bool) or not 1 <= count <= 1000:
        raise ValueError(f"count must be an int in [1, 1000], got {count!r}")
    if not noise >= 0:
        raise ValueError(f"noise must be >= 0 metres, got {noise}")
    rng = np.random.default_rng(seed)
    if directions is None:
        directions = rng.normal(size=(count, 3))
    directions = np.asarray(directions, dtype=np.float64)
    if directions.shape != (count, 3):
        raise ValueError(f"directions must have shape ({count}, 3), got {directions.shape}")
    directions = directions / np.linalg.norm(directions, axis=1, keepdims=True)
    centre = (np.asarray(mesh.bounds[0]) + np.asarray(mesh.bounds[1])) / 2
    lift = np.eye(4)
    lift[2, 3] = _LIFT
    caster = RayCaster([mesh], table_half=1e-3)
    caster.set_poses([lift])
    rays = intrinsics.ray_directions()
    views = []
    for d in directions:
        eye = centre + rng.uniform(*distance_range) * d
        cam = _look_at(eye, centre, rng.normal(size=3))  # random up vector: random roll
        world_cam = lift @ cam
        labels, dist, _ = caster.cast(world_cam[:3, 3], rays @ world_cam[:3, :3].T)
        hit = np.flatnonzero(labels == 0)
        r = dist[hit] + (rng.normal(0.0, noise, hit.size) if noise > 0 else 0.0)
        pts = rays[hit] * r[:, None]
        pixels = np.column_stack([hit % intrinsics.width, hit // intrinsics.width]).astype(np.int32)
        views.append(SyntheticView(points=pts, camera_pose=pose_from_matrix(cam), pixels=pixels))
    return views


def relative_poses(views: list[SyntheticView]) -> NDArray[np.float64]:
    """True poses ``(k, 7)`` view ``i`` → view 0 (what ``learn_model(...).poses`` estimates)."""
    first = invert_pose(views[0].camera_pose)
    return np.array([compose_poses(first, v.camera_pose) for v in views])
