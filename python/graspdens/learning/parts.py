"""Candidate visuomotor parts cut from learned objects (thesis Section 5.3.1, SPEC §7).

A learned object ``o = (o_v, o_g)`` is its visual model ``o_v`` (an :class:`~graspdens.R3S2Density`
of surface points, object frame, metres) and its learned grasp density ``o_g`` (an
:class:`~graspdens.SE3Density` of hand → object poses). A part is cut from it as the thesis says:

1. ``d`` = the largest distance between two particle positions of ``o_g`` (≈ the diameter of the
   object's bounding sphere);
2. ``r ~ U[0, d]``;
3. ``a`` = the position of a particle of ``o_g`` chosen uniformly (each particle equally likely,
   whatever its weight — the thesis' "randomly selected");
4. ``p_g`` = the particles of ``o_g`` whose position lies in the closed ball ``|x − a| ≤ r``, and
   ``p_v`` = the particles of ``o_v`` in the same ball, each keeping its parent's weight
   (renormalised) and bandwidths.

*Where a grasp is*: the position of a grasp particle is the hand frame's origin, the centre of
the palm face (SPEC §1), expressed in the object frame. Vision-based and learned grasps hold the
palm a few millimetres off the surface (the stand-off), so a ball around a grasp's position
reaches the surface under the palm as soon as ``r`` exceeds the stand-off.

The ball always holds ``a``'s own grasp particle; a ball that holds no visual particle (tiny
``r``) gives no part with a visual component, so ``r`` and ``a`` are drawn again (at most
:data:`MAX_DRAWS` times per part) until ``p_v`` has ``min_visual_particles`` particles. Visual
colours are dropped: the thesis' parts are shape only.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from ..density import R3S2Density, SE3Density
from .initial import check_count, check_seed

__all__ = ["MAX_DRAWS", "LearnedObject", "Part", "candidate_parts", "max_distance", "segment_part"]

#: Most (r, a) draws for one part before giving up (an object whose visual and grasp particles
#: never meet in a ball: e.g. models in different frames).
MAX_DRAWS = 1000


@dataclass(frozen=True)
class LearnedObject:
    """An object of the library: ``name``, visual model ``visual`` (o_v, R³×S², object frame) and
    learned grasp density ``grasp`` (o_g, SE(3), hand → object frame)."""

    name: str
    visual: R3S2Density
    grasp: SE3Density

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")
        if not isinstance(self.visual, R3S2Density):
            raise TypeError(f"visual must be an R3S2Density (o_v), got {type(self.visual).__name__}")
        if not isinstance(self.grasp, SE3Density):
            raise TypeError(f"grasp must be an SE3Density (o_g), got {type(self.grasp).__name__}")
        if len(self.visual) == 0 or len(self.grasp) == 0:
            raise ValueError(f"object {self.name!r}: visual and grasp models need at least one particle")

    @classmethod
    def builtin(cls, name: str, grasp: SE3Density, *, seed: int = 0) -> LearnedObject:
        """A built-in object (or mesh path) with its grasp density and a surface-point visual model
        sampled from its mesh (:func:`graspdens.visual.mesh_surface_model`, default voxel)."""
        from ..grasp.objects import load_object
        from ..visual import mesh_surface_model

        obj = load_object(name)
        return cls(obj.name, mesh_surface_model(obj.trimesh(), seed=seed, appearance=False), grasp)


@dataclass(frozen=True)
class Part:
    """A visuomotor part ``p = (p_v, p_g)`` cut from object ``source`` by the ball (``centre``,
    ``radius``) in that object's frame (metres). ``p_v`` and ``p_g`` are densities with the
    parent's bandwidths and renormalised weights, in the source object's frame: the part's pose
    in its own object is the identity."""

    visual: R3S2Density
    grasp: SE3Density
    centre: NDArray[np.float64]
    radius: float
    source: str

    @property
    def span(self) -> float:
        """Largest distance between two particle positions of ``p_v`` ∪ ``p_g`` (m) — the part
        size of Figure 5.3 up to Jung's factor (the smallest enclosing sphere's diameter lies in
        ``[span, 1.23 span]``)."""
        return max_distance(np.concatenate([self.visual.positions, self.grasp.positions]))

    def __repr__(self) -> str:
        c = ", ".join(f"{v:.4f}" for v in self.centre)
        return (f"Part(source={self.source!r}, centre=[{c}] m, radius={self.radius:.4f} m, "
                f"visual={len(self.visual)}, grasp={len(self.grasp)})")


def max_distance(points: NDArray[np.float64]) -> float:
    """Largest Euclidean distance between two of ``points`` ``(n, 3)`` (0 for one point).

    The farthest pair are vertices of the convex hull, so only those are compared (exact); a
    flat or tiny set falls back to all pairs, in blocks to bound memory."""
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"points must have shape (n >= 1, 3), got {p.shape}")
    if len(p) > 64:
        from scipy.spatial import ConvexHull, QhullError

        try:
            p = p[ConvexHull(p).vertices]
        except (QhullError, ValueError):
            pass  # degenerate (coplanar) set: compare all pairs
    best = 0.0
    for s in range(0, len(p), 1024):
        d2 = ((p[s:s + 1024, None, :] - p[None, :, :]) ** 2).sum(-1)
        best = max(best, float(d2.max()))
    return float(np.sqrt(best))


def _sub_density(d, mask: NDArray[np.bool_]):
    """The particles of ``d`` where ``mask``, their weights renormalised, same kernel; no colours."""
    return type(d)(d.particles[mask], d.weights[mask], position_bandwidth=d.position_bandwidth,
                   orientation_bandwidth=d.orientation_bandwidth, kernel=d.kernel, cutoff=d.cutoff)


def segment_part(obj: LearnedObject, rng: np.random.Generator, *, min_visual_particles: int = 1) -> Part:
    """One part of ``obj`` (steps 2–5 above) with the random generator ``rng``."""
    if not isinstance(obj, LearnedObject):
        raise TypeError(f"obj must be a LearnedObject, got {type(obj).__name__}")
    min_v = check_count(min_visual_particles, "min_visual_particles", lo=1, hi=len(obj.visual))
    grasp_pos, visual_pos = obj.grasp.positions, obj.visual.positions
    d = max_distance(grasp_pos)
    for _ in range(MAX_DRAWS):
        r = float(rng.uniform(0.0, d))
        a = grasp_pos[int(rng.integers(len(grasp_pos)))]
        in_v = np.linalg.norm(visual_pos - a, axis=1) <= r
        if in_v.sum() < min_v:
            continue
        in_g = np.linalg.norm(grasp_pos - a, axis=1) <= r  # holds a's own particle
        return Part(_sub_density(obj.visual, in_v), _sub_density(obj.grasp, in_g), a.copy(), r, obj.name)
    raise ValueError(f"object {obj.name!r}: no ball around a grasp particle held {min_v} visual particles "
                     f"in {MAX_DRAWS} draws; are o_v and o_g in the same (object) frame, in metres?")


def candidate_parts(objects: LearnedObject | Sequence[LearnedObject], n: int, *, seed: int = 0,
                    min_visual_particles: int = 1) -> list[Part]:
    """``n`` candidate parts (Section 5.3.1), each from an object chosen uniformly in ``objects``
    (step 1), seeded: the same arguments give the same parts."""
    objs = [objects] if isinstance(objects, LearnedObject) else list(objects)
    if not objs:
        raise ValueError("objects is empty: parts are cut from at least one learned object")
    for o in objs:
        if not isinstance(o, LearnedObject):
            raise TypeError(f"objects must be LearnedObject instances, got {type(o).__name__}")
    n = check_count(n, "n", lo=1, hi=1_000_000)
    rng = np.random.default_rng(check_seed(seed))
    return [segment_part(objs[int(rng.integers(len(objs)))], rng, min_visual_particles=min_visual_particles)
            for _ in range(n)]
