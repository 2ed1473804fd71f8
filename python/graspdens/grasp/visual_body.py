"""A rigid body for grasp trials rebuilt from a surface-point visual model (no mesh needed).

A robot that meets a novel object has its visual model — oriented surface points, an R³×S²
density — but no mesh to simulate grasps on. :func:`body_from_visual_model` makes one the
simulator can collide with: the surface is cut into ``patches`` patches, each patch becomes a
thin convex slab (the convex hull of its points and of the same points moved ``thickness``
inward along their normals), and the slabs together are the body's collision geometry (MuJoCo
collides each mesh geom as its convex hull, so small slabs follow a concave surface where one
hull could not).

Patches are Voronoi cells of ``patches`` centres chosen by farthest-point sampling, in the
feature space ``(p, w·n)`` — position and normal scaled by ``normal_weight`` ``w`` (m) — so two
sheets that face each other across a gap narrower than a patch (the inside of a handle, the two
sides of a thin wall) fall in different patches: opposite normals add ``2w`` to their distance.
Farthest-point sampling from the point nearest the centroid is deterministic, so the body is a
pure function of the model and the parameters.

The Ferrari–Canny torque reference of the body (SPEC §6: the centre of mass and the largest
distance from it) is the centroid of the surface points and their largest distance from it —
the centre of mass of a thin shell, which is what a surface model knows.

Measured (docs/generalization.md, "Rehearsal on the visual model"): the teapot's learned grasp
density succeeds on 85 % of 300 draws on the teapot and 73 % on the body rebuilt from its
visual model at the defaults.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import ConvexHull, QhullError, cKDTree

from ..density import R3S2Density
from .objects import GraspObject

__all__ = ["VISUAL_BODY_DEFAULTS", "VISUAL_BODY_VERSION", "body_from_visual_model"]

#: Defaults of :func:`body_from_visual_model`: 200 patches (a 133 mm teapot's patches are about
#: 15 mm across, less than a Barrett finger's width), 3 mm slabs, normals weighted 10 mm.
VISUAL_BODY_DEFAULTS = {"patches": 200, "thickness": 0.003, "normal_weight": 0.01}
#: Bumped when the construction changes (recorded where bodies are cached or hashed).
VISUAL_BODY_VERSION = 1
#: Fewest points of a patch: four points in general position bound a solid.
_MIN_PATCH_POINTS = 4


def body_from_visual_model(model: R3S2Density, *, patches: int = VISUAL_BODY_DEFAULTS["patches"],
                           thickness: float = VISUAL_BODY_DEFAULTS["thickness"],
                           normal_weight: float = VISUAL_BODY_DEFAULTS["normal_weight"],
                           name: str = "visual body") -> GraspObject:
    """A :class:`~graspdens.grasp.GraspObject` whose collision geometry is ``patches`` convex
    slabs ``thickness`` (m) thick under the surface points of ``model`` (module doc).

    ``model``: an R³×S² surface model with outward normals, in the object's frame (m), e.g.
    :func:`graspdens.visual.mesh_surface_model` or a model learned from views; at least
    ``4·patches`` points. Patches with fewer than 4 points, or whose points and offsets are
    coplanar, are left out; the body keeps the rest.
    """
    if not isinstance(model, R3S2Density):
        raise TypeError(f"model must be an R3S2Density (a surface-point visual model), got {type(model).__name__}")
    if isinstance(patches, bool) or not isinstance(patches, (int, np.integer)) or patches < 1:
        raise ValueError(f"patches must be a positive int, got {patches!r}")
    for what, val, hi in (("thickness", thickness, 0.05), ("normal_weight", normal_weight, 1.0)):
        if isinstance(val, bool) or not isinstance(val, (int, float, np.floating)) or not math.isfinite(val) \
                or not 0 < val <= hi:
            raise ValueError(f"{what} must be a number in (0, {hi:g}] m, got {val!r}")
    points = np.asarray(model.positions, dtype=np.float64)
    normals = np.asarray(model.particles[:, 3:], dtype=np.float64)
    if len(points) < _MIN_PATCH_POINTS * patches:
        raise ValueError(f"model has {len(points)} points, fewer than {_MIN_PATCH_POINTS}·patches = "
                         f"{_MIN_PATCH_POINTS * patches}: use fewer patches")
    features = np.hstack([points, normal_weight * normals])
    labels = _voronoi_labels(features, _farthest_points(features, int(patches)))
    slabs = []
    for j in range(int(patches)):
        inside = labels == j
        if inside.sum() < _MIN_PATCH_POINTS:
            continue
        slab = _slab(points[inside], normals[inside], float(thickness))
        if slab is not None:
            slabs.append(slab)
    if not slabs:
        raise ValueError("no patch of the model bounds a solid: the model's points are degenerate (collinear or coplanar)")
    offsets = np.cumsum([0] + [len(v) for v, _ in slabs])
    vertices = np.vstack([v for v, _ in slabs])
    faces = np.vstack([f + offsets[k] for k, (_, f) in enumerate(slabs)])
    center = points.mean(axis=0)
    radius = float(np.max(np.linalg.norm(points - center, axis=1)))
    return GraspObject(name, vertices, faces, tuple(slabs), center, radius)


def _farthest_points(features: NDArray[np.float64], k: int) -> NDArray[np.int64]:
    """Indices of ``k`` rows chosen greedily, each the farthest from those chosen before, starting
    from the row nearest the mean (deterministic: ties go to the lowest index)."""
    first = int(np.argmin(np.linalg.norm(features - features.mean(axis=0), axis=1)))
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = first
    dist = np.linalg.norm(features - features[first], axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(dist))
        np.minimum(dist, np.linalg.norm(features - features[chosen[i]], axis=1), out=dist)
    return chosen


def _voronoi_labels(features: NDArray[np.float64], centres: NDArray[np.int64]) -> NDArray[np.int64]:
    """Index (into ``centres``) of each row's nearest centre."""
    _, labels = cKDTree(features[centres]).query(features)
    return np.asarray(labels, dtype=np.int64)


def _slab(points: NDArray[np.float64], normals: NDArray[np.float64], thickness: float):
    """Vertices and triangles of the convex hull of ``points`` and ``points − thickness·normals``,
    or None if they span no volume."""
    cloud = np.vstack([points, points - thickness * normals])
    try:
        hull = ConvexHull(cloud)
        vertices = cloud[hull.vertices]
        return vertices, ConvexHull(vertices).simplices.astype(np.int64)
    except QhullError:
        return None
