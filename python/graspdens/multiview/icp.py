"""Point-to-plane ICP between two oriented point sets (the fine alignment of a new view).

The coarse pose comes from :func:`graspdens.estimate_pose`; this refinement works on finer
point sets than the pose search's voxel models, which is what makes a fused model sharp
(a registration error of ``e`` blurs every fused surface by about ``e``).

Each iteration pairs every moved source point with its nearest target point, keeps pairs
closer than ``max_distance`` whose normals agree within ``max_angle`` (so that the two sides
of a thin part are not paired), and solves the linearised point-to-plane problem

    min over (ω, t)  Σ_i ((p_i − q_i) · n_i + (p_i × n_i) · ω + n_i · t)²

(``p_i`` moved source point, ``q_i``, ``n_i`` target point and unit normal, ``ω`` a small
rotation vector): a 6 × 6 normal equation. The update is applied as an exact rotation
``exp(ω)``. Iteration stops when the update moves points by less than ``tolerance`` metres.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

__all__ = ["IcpResult", "icp_point_to_plane"]


@dataclass(frozen=True)
class IcpResult:
    """``matrix``: 4 × 4 source → target; ``rms``: point-to-plane RMS (metres) of the kept
    pairs; ``inlier_fraction``: kept pairs / source points at the final pose;
    ``iterations``: iterations run."""

    matrix: NDArray[np.float64]
    rms: float
    inlier_fraction: float
    iterations: int


def _pairs(tree, target_normals, points, normals, max_distance, min_cos):
    dist, idx = tree.query(points, distance_upper_bound=max_distance)
    ok = np.isfinite(dist)
    ok[ok] &= np.einsum("ij,ij->i", normals[ok], target_normals[idx[ok]]) >= min_cos
    return ok, idx


def icp_point_to_plane(source: NDArray[np.float64], source_normals: NDArray[np.float64],
                       target: NDArray[np.float64], target_normals: NDArray[np.float64],
                       initial: NDArray[np.float64], *, max_distance: float,
                       max_angle: float = np.radians(45.0), iterations: int = 30,
                       tolerance: float = 1e-6, tree: cKDTree | None = None) -> IcpResult:
    """Refine ``initial`` (4 × 4, source → target) by point-to-plane ICP.

    Normals must be consistently oriented on both sides (e.g. outwards): pairs whose normals
    differ by more than ``max_angle`` radians are not used. ``tree``: a ``cKDTree`` of
    ``target`` to reuse between calls. Fewer than 6 pairs leave the pose unchanged.
    """
    tree = cKDTree(target) if tree is None else tree
    m = np.array(initial, dtype=np.float64)
    min_cos = float(np.cos(max_angle))
    it = 0
    for it in range(1, iterations + 1):
        p = source @ m[:3, :3].T + m[:3, 3]
        n = source_normals @ m[:3, :3].T
        ok, idx = _pairs(tree, target_normals, p, n, max_distance, min_cos)
        if ok.sum() < 6:
            break
        p, q, nq = p[ok], target[idx[ok]], target_normals[idx[ok]]
        a = np.hstack([np.cross(p, nq), nq])
        b = -np.einsum("ij,ij->i", p - q, nq)
        # Tiny Tikhonov term: a flat overlap leaves in-plane motion undetermined.
        x = np.linalg.solve(a.T @ a + 1e-9 * len(a) * np.eye(6), a.T @ b)
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        step[:3, 3] = x[3:]
        m = step @ m
        if np.linalg.norm(x[3:]) + np.linalg.norm(x[:3]) * np.abs(p).max() < tolerance:
            break
    p = source @ m[:3, :3].T + m[:3, 3]
    n = source_normals @ m[:3, :3].T
    ok, idx = _pairs(tree, target_normals, p, n, max_distance, min_cos)
    if ok.any():
        res = np.einsum("ij,ij->i", p[ok] - target[idx[ok]], target_normals[idx[ok]])
        rms = float(np.sqrt(np.mean(res ** 2)))
    else:
        rms = float("inf")
    return IcpResult(matrix=m, rms=rms, inlier_fraction=float(ok.mean()), iterations=it)
