"""Ground-truth measures of a learned model against the mesh it was seen from (tests, benches).

* :func:`surface_distances` — exact distance of each point to a triangle mesh: candidate
  triangles are those of the ``candidates`` nearest of a dense area-uniform sample of the
  surface, and the exact point–triangle distance (trimesh's ``closest_point`` on triangles) is
  minimised over them. A triangle not among the candidates can only be nearer if its samples
  are all farther than the nearest found, which with ≥ 50 samples per voxel² does not happen
  at the distances that matter (≤ a voxel).
* :func:`visible_samples` — area-uniform surface samples that at least one camera sees
  (first hit of the ray from the camera through the sample is the sample itself).
* :func:`coverage` — fraction of such samples within ``radius`` of a model point.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from .._mesh_geometry import sample_surface
from .._raycast import RayCaster
from ..conventions import matrix_from_pose

__all__ = ["coverage", "surface_distances", "visible_samples"]


def surface_distances(mesh, points, *, samples: int = 400_000, candidates: int = 8,
                      seed: int = 0) -> NDArray[np.float64]:
    """Distance (metres) from each point ``(n, 3)`` (mesh frame) to the mesh surface."""
    import trimesh

    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    dense, face = sample_surface(mesh, samples, np.random.default_rng(seed))
    _, idx = cKDTree(dense).query(pts, k=candidates)
    faces = face[idx]                                   # (n, candidates)
    tri = mesh.triangles[faces.ravel()]
    closest = trimesh.triangles.closest_point(tri, np.repeat(pts, candidates, axis=0))
    d = np.linalg.norm(closest - np.repeat(pts, candidates, axis=0), axis=1).reshape(-1, candidates)
    return d.min(axis=1)


def visible_samples(mesh, camera_poses, *, count: int = 20_000, seed: int = 0,
                    tolerance: float = 1e-4) -> NDArray[np.float64]:
    """Surface samples ``(m, 3)`` (mesh frame) seen by at least one camera (``(k, 7)`` camera →
    mesh poses): the ray from the camera centre through the sample first hits the mesh within
    ``tolerance`` metres of it. The field of view is not limited (the views frame the object)."""
    pts, _ = sample_surface(mesh, count, np.random.default_rng(seed))
    lift = np.eye(4)
    lift[2, 3] = 10.0  # away from the caster's support box
    caster = RayCaster([mesh], table_half=1e-3)
    caster.set_poses([lift])
    seen = np.zeros(len(pts), dtype=bool)
    for pose in np.asarray(camera_poses, dtype=np.float64).reshape(-1, 7):
        eye = matrix_from_pose(pose)[:3, 3]
        rel = pts - eye
        rng = np.linalg.norm(rel, axis=1)
        labels, dist, _ = caster.cast(eye + lift[:3, 3], rel / rng[:, None])
        seen |= (labels == 0) & (np.abs(dist - rng) < tolerance + 1e-3 * rng)
    return pts[seen]


def coverage(samples, points, radius: float) -> float:
    """Fraction of ``samples`` ``(m, 3)`` within ``radius`` metres of some of ``points``."""
    samples = np.asarray(samples, dtype=np.float64).reshape(-1, 3)
    if not len(samples):
        return float("nan")
    d, _ = cKDTree(np.asarray(points, dtype=np.float64).reshape(-1, 3)).query(samples)
    return float((d <= radius).mean())
