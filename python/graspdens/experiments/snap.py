"""Settle transferred grasps on the novel object's surface (an extension beyond the thesis).

Eq. 5.7 moves a part's grasps by poses found by visual alignment. Those poses are accurate to
millimetres in position but only to tens of degrees in orientation (the visual kernels are
0.3 rad and ``d_v^c`` is flat along a surface of revolution), while a Barrett grasp succeeds
only when the palm meets the surface within ≈ 0.01 rad of flush (docs/initial_densities.md).
``snap_to_surface`` keeps *where* a transferred grasp is and its spin, and takes the
*approach* from the novel object's visual model, as the vision-based density does:

1. ``q``, ``n`` = the nearest visual particle to the palm centre and its (outward) normal;
2. the hand is rotated by the smallest rotation taking its approach axis ``z`` onto ``−n``
   (axis ``z × (−n)``), which keeps its spin about the approach as close as possible;
3. the palm centre is put at ``q + s·n``, ``s`` = the grasp's own stand-off ``(c − q)·n``
   clipped to ``standoff`` (the vision-based densities' 1–4 mm).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from ..conventions import as_pose, matrix_from_quat, quat_from_matrix
from ..density import R3S2Density, SE3Density
from ..learning.initial import DEFAULT_STANDOFF, check_standoff, check_visual_model

__all__ = ["snap_to_surface", "snapped_density"]


def snap_to_surface(grasps: ArrayLike, visual_model: R3S2Density, *,
                    standoff: tuple[float, float] = DEFAULT_STANDOFF) -> NDArray[np.float64]:
    """Grasps ``(n, 7)`` (hand → object) settled on ``visual_model`` (steps above), ``(n, 7)``."""
    model = check_visual_model(visual_model)
    lo, hi = check_standoff(standoff)
    x = np.atleast_2d(np.asarray(grasps, dtype=np.float64))
    if x.ndim != 2 or x.shape[1] != 7 or len(x) == 0:
        raise ValueError(f"grasps must have shape (n >= 1, 7), got {np.shape(grasps)}")
    for row in x[:1]:
        as_pose(row, "grasps[0]")  # finite, unit quaternion
    if not np.all(np.isfinite(x)):
        raise ValueError("grasps must be finite")
    rot = matrix_from_quat(x[:, 3:])
    z = rot[:, :, 2]
    _, j = cKDTree(model.positions).query(x[:, :3])
    q = model.positions[j]
    n = model.particles[j, 3:]
    n = n / np.linalg.norm(n, axis=1, keepdims=True)
    target = -n
    axis = np.cross(z, target)
    sin, cos = np.linalg.norm(axis, axis=1), np.einsum("ij,ij->i", z, target)
    angle = np.arctan2(sin, cos)
    # Antiparallel axes (angle ≈ π): any axis ⟂ z is a smallest rotation; take the hand's x.
    unit = np.where(sin[:, None] > 1e-9, axis / np.maximum(sin, 1e-300)[:, None], rot[:, :, 0])
    turned = Rotation.from_rotvec(unit * angle[:, None]).as_matrix() @ rot
    s = np.clip(np.einsum("ij,ij->i", x[:, :3] - q, n), lo, hi)
    out = np.empty_like(x)
    out[:, :3] = q + s[:, None] * n
    out[:, 3:] = quat_from_matrix(turned)
    return out


def snapped_density(density: SE3Density, visual_model: R3S2Density, *,
                    standoff: tuple[float, float] = DEFAULT_STANDOFF) -> SE3Density:
    """``density``'s particles settled on ``visual_model`` (:func:`snap_to_surface`), same
    weights and kernels."""
    if not isinstance(density, SE3Density):
        raise TypeError(f"density must be an SE3Density, got {type(density).__name__}")
    return SE3Density(snap_to_surface(density.particles, visual_model, standoff=standoff), density.weights,
                      position_bandwidth=density.position_bandwidth,
                      orientation_bandwidth=density.orientation_bandwidth, kernel=density.kernel,
                      cutoff=density.cutoff)
