"""Initial grasp densities from edge models (thesis Chapter 4's edge-based bootstrap, SPEC §5).

An edge visual model is an :class:`~graspdens.R3S2Density` of points along 3-D edges, each
carrying the edge's tangent ``t`` (axial). An edge grasp puts the hand *across* the edge:

* approach (+z) perpendicular to the edge, pointing at it: ``z = −u`` with ``u ⊥ t`` the
  direction from the edge to the palm;
* the edge along the hand's x axis, ``x = ±t`` (sign uniform): for the Barrett at spread 0,
  fingers 1–2 (knuckles at x = ±25 mm) and finger 3 (y = −50 mm) close along ±y, so
  ``y = z × x ⊥ t`` — the fingers close across the edge, one side each;
* palm centre at ``p + s·u``, ``s ~ U[standoff]`` (m), as for surface grasps.

Where ``u`` comes from:

* ``sides`` given — the outward normals ``n₁, n₂`` of the two faces beside each edge point
  (a mesh's feature edges, :func:`object_edge_density`): ``u`` is uniform in angle along the
  arc from ``n₁`` to ``n₂`` (the directions from which both faces are seen, the edge's dihedral),
  projected perpendicular to ``t``; the arc's midpoint is the bisector ``(n₁ + n₂)/|n₁ + n₂|``;
* ``sides=None, outward="centroid"`` — ``u`` uniform on the half circle ⊥ ``t`` facing away
  from the model's centroid;
* ``sides=None, outward=None`` — ``u`` uniform on the full circle ⊥ ``t`` (a stereo edge
  carries no surface side, so every direction around it is a hypothesis).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import quat_from_matrix
from ..density import SE3Density
from .initial import (DEFAULT_ORIENTATION_BANDWIDTH, DEFAULT_POSITION_BANDWIDTH, DEFAULT_STANDOFF,
                      MAX_PARTICLES, _object_mesh, check_count, check_positive, check_seed, check_standoff,
                      check_visual_model)

__all__ = ["DEFAULT_EDGE_N", "edge_density", "edge_grasp_poses", "mesh_edge_sides", "object_edge_density"]

#: Default number of edge-grasp particles.
DEFAULT_EDGE_N = 2000
#: Feature angle (rad) above which a mesh edge counts as an edge (as in graspdens.visual).
FEATURE_ANGLE = math.radians(30.0)


def _unit_perpendicular(v: NDArray[np.float64], t: NDArray[np.float64]) -> NDArray[np.float64]:
    """``v`` with its component along ``t`` removed, normalised (rows); zero rows stay zero."""
    w = v - np.einsum("ij,ij->i", v, t)[:, None] * t
    length = np.linalg.norm(w, axis=1, keepdims=True)
    return np.divide(w, length, out=np.zeros_like(w), where=length > 1e-12)


def _any_perpendicular(t: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Two unit vectors ``(e₁, e₂)`` completing each tangent ``t`` to a right-handed frame."""
    helper = np.where(np.abs(t[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(helper, t)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return e1, np.cross(t, e1)


def edge_grasp_poses(points: ArrayLike, tangents: ArrayLike, palm_directions: ArrayLike, *,
                     standoff: NDArray[np.float64] | float = 0.0, seed: int = 0) -> NDArray[np.float64]:
    """Hand poses ``(n, 7)`` across edges: ``z = −u``, ``x = ±t`` (random sign), ``y = z × x``,
    palm centre ``p + standoff·u``. ``palm_directions`` ``u`` must be unit and ⊥ ``tangents``."""
    p = np.asarray(points, dtype=np.float64)
    t = np.asarray(tangents, dtype=np.float64)
    u = np.asarray(palm_directions, dtype=np.float64)
    sign = np.where(np.random.default_rng(check_seed(seed)).random(len(p)) < 0.5, -1.0, 1.0)
    z = -u
    x = sign[:, None] * t
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=2)  # columns: hand axes in the object frame
    s = np.broadcast_to(np.asarray(standoff, dtype=np.float64), (len(p),))
    return np.concatenate([p + s[:, None] * u, quat_from_matrix(rot)], axis=1)


def _check_sides(sides, m: int) -> NDArray[np.float64]:
    try:
        a = np.asarray(sides, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError("sides must be an array of numbers (m, 2, 3)") from None
    if a.shape != (m, 2, 3):
        raise ValueError(f"sides must have shape ({m}, 2, 3) [two outward face normals per edge particle], "
                         f"got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError("sides contain NaN or infinite values")
    if np.any(np.abs(np.linalg.norm(a, axis=2) - 1) > 1e-6):
        raise ValueError("sides must be unit vectors")
    return a


def edge_density(edge_model, *, n: int = DEFAULT_EDGE_N, sides: ArrayLike | None = None, outward=None,
                 standoff: tuple[float, float] | float = DEFAULT_STANDOFF,
                 position_bandwidth: float = DEFAULT_POSITION_BANDWIDTH,
                 orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH, seed: int = 0) -> SE3Density:
    """Initial grasp density of ``n`` edge grasps (module doc) from an edge visual model.

    Each particle comes from an edge particle chosen ∝ its weight (systematic resampling, so ∝
    edge length for :func:`graspdens.visual.edge_model`). ``sides`` ``(m, 2, 3)``: the two
    outward face normals beside each of the model's ``m`` particles, which restrict the
    approach to the edge's dihedral; else ``outward`` (``None``: any direction around the edge,
    ``"centroid"``: the half facing away from the centroid). Kernels: σ_t ``position_bandwidth``
    (m), σ_r ``orientation_bandwidth`` (rad).
    """
    model = check_visual_model(edge_model, "edge_model")
    n = check_count(n, hi=MAX_PARTICLES)
    lo, hi = check_standoff(standoff)
    st = check_positive(position_bandwidth, "position_bandwidth")
    sr = check_positive(orientation_bandwidth, "orientation_bandwidth", hi=math.pi)
    seed = check_seed(seed)
    side = None if sides is None else _check_sides(sides, len(model))
    if outward is not None and not (isinstance(outward, str) and outward == "centroid"):
        raise ValueError(f"outward must be None or 'centroid', got {outward!r}")
    if outward is not None and side is not None:
        raise ValueError("give either sides or outward, not both")
    pick, arc, sign, dist = (int(s) for s in np.random.SeedSequence(seed).generate_state(4, dtype=np.uint64))
    # Indices of the chosen particles (systematic resampling ∝ weight, on the particle index).
    w = model.weights / model.weights.sum()
    grid = (np.random.default_rng(pick).random() + np.arange(n)) / n
    idx = np.minimum(np.searchsorted(np.cumsum(w), grid, side="right"), len(w) - 1)
    chosen = model.particles[idx]
    p, t = chosen[:, :3], chosen[:, 3:] / np.linalg.norm(chosen[:, 3:], axis=1, keepdims=True)
    rng = np.random.default_rng(arc)
    e1, e2 = _any_perpendicular(t)
    if side is not None:
        n1 = _unit_perpendicular(side[idx, 0], t)
        n2 = _unit_perpendicular(side[idx, 1], t)
        # Angle from n1 to n2 about t, in (−π, π]; u sweeps that arc uniformly.
        a1 = np.arctan2(np.einsum("ij,ij->i", n1, e2), np.einsum("ij,ij->i", n1, e1))
        a2 = np.arctan2(np.einsum("ij,ij->i", n2, e2), np.einsum("ij,ij->i", n2, e1))
        span = np.angle(np.exp(1j * (a2 - a1)))
        angle = a1 + rng.random(n) * span
    else:
        angle = rng.uniform(0.0, 2 * np.pi, n)
    u = np.cos(angle)[:, None] * e1 + np.sin(angle)[:, None] * e2
    if outward == "centroid":
        # Fold the circle onto the half facing away from the centroid (still uniform there).
        away = _unit_perpendicular(p - model.particles[:, :3].mean(axis=0), t)
        u = np.where((np.einsum("ij,ij->i", u, away) < 0)[:, None], -u, u)
    s = np.random.default_rng(dist).uniform(lo, hi, n)
    poses = edge_grasp_poses(p, t, u, standoff=s, seed=sign)
    return SE3Density(poses, position_bandwidth=st, orientation_bandwidth=sr)


def mesh_edge_sides(mesh, *, feature_angle: float = FEATURE_ANGLE, spacing: float | None = None,
                    convex_only: bool = True):
    """A mesh's feature-edge model and the two outward face normals beside each of its particles.

    Edges are mesh edges whose two faces' normals differ by more than ``feature_angle`` rad
    (the rule of :func:`graspdens.visual.edge_model`), restricted to convex ones when
    ``convex_only`` (fingers cannot close across a concave crease). Returns ``(model, sides)``:
    the :func:`graspdens.visual.segment_model` of those edges (``spacing`` defaults to
    diameter / 40) and ``(m, 2, 3)`` normals, particle by particle.
    """
    from .. import visual

    angle = check_positive(feature_angle, "feature_angle", hi=math.pi)
    m = _object_mesh(mesh)
    import trimesh

    m = trimesh.Trimesh(m.vertices.copy(), m.faces.copy(), process=True)  # merged vertices: shared edges
    sharp = m.face_adjacency_angles > angle
    if convex_only:
        sharp &= m.face_adjacency_convex
    if not sharp.any():
        raise ValueError(f"the mesh has no {'convex ' if convex_only else ''}edges sharper than "
                         f"{math.degrees(angle):.1f} degrees")
    seg = m.vertices[m.face_adjacency_edges[sharp]]
    normals = np.asarray(m.face_normals)[m.face_adjacency[sharp]]
    spacing = visual.default_voxel(visual.cloud_diameter(m.vertices)) if spacing is None else \
        check_positive(spacing, "spacing")
    model = visual.segment_model(seg, spacing=spacing, appearance=False)
    # segment_model's particle order: segment by segment, max(1, round(L / spacing)) each.
    length = np.linalg.norm(seg[:, 1] - seg[:, 0], axis=1)
    keep = length > 0
    count = np.maximum(1, np.rint(length[keep] / spacing)).astype(np.intp)
    sides = np.repeat(normals[keep], count, axis=0)
    if len(sides) != len(model):  # segment_model changed its placement rule
        raise RuntimeError("edge particles and their face normals no longer correspond")
    return model, sides


def object_edge_density(obj, *, n: int = DEFAULT_EDGE_N, standoff: tuple[float, float] | float = DEFAULT_STANDOFF,
                        position_bandwidth: float = DEFAULT_POSITION_BANDWIDTH,
                        orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH,
                        feature_angle: float = FEATURE_ANGLE, seed: int = 0) -> SE3Density:
    """Edge-based initial density of an object (built-in name, mesh path, GraspObject or
    trimesh): its convex feature edges (:func:`mesh_edge_sides`) → :func:`edge_density` with
    the approach inside each edge's dihedral."""
    model, sides = mesh_edge_sides(obj, feature_angle=feature_angle)
    return edge_density(model, n=n, sides=sides, standoff=standoff, position_bandwidth=position_bandwidth,
                        orientation_bandwidth=orientation_bandwidth, seed=seed)
