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
* :func:`turn_ambiguity` and :func:`relative_pose_error_up_to_turns` — the error of a view's
  registration up to what that view can determine: a view of a mug that sees none of its handle
  fits the mesh equally well turned about the mug's axis, so its turn is not an error of the
  registration but a freedom of the data (the visible-surface view of pose errors, as in the
  BOP benchmark's VSD). The raw error is always reported beside it.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from .._mesh_geometry import sample_surface
from .._raycast import RayCaster
from ..conventions import compose_poses, invert_pose, matrix_from_pose, rotation_distance, transform_points

__all__ = ["coverage", "displacement_at_turn", "relative_pose_error_up_to_turns", "surface_distances",
           "turn_ambiguity", "visible_samples"]


def _points(value, where: str) -> NDArray[np.float64]:
    """``value`` as a finite ``(n, 3)`` float array, or a ValueError naming ``where``."""
    pts = np.asarray(value, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"{where} must have shape (n, 3), got {pts.shape}")
    if not np.isfinite(pts).all():
        raise ValueError(f"{where} has NaN or infinite coordinates")
    return pts


def surface_distances(mesh, points, *, samples: int = 400_000, candidates: int = 8,
                      seed: int = 0) -> NDArray[np.float64]:
    """Distance (metres) from each point ``(n, 3)`` (mesh frame) to the mesh surface."""
    import trimesh

    pts = _points(points, "surface_distances: points")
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
    samples = _points(samples, "coverage: samples")
    if not len(samples):
        return float("nan")
    d, _ = cKDTree(_points(points, "coverage: points")).query(samples)
    return float((d <= radius).mean())


def _turn(angle: float) -> NDArray[np.float64]:
    """Pose ``(7,)`` of the rotation by ``angle`` radians about the mesh frame's +z through its origin."""
    return np.array([0.0, 0.0, 0.0, np.cos(angle / 2), 0.0, 0.0, np.sin(angle / 2)])


def turn_ambiguity(mesh, points, tolerance: float, *, clip: float | None = None, step_deg: float = 0.25,
                   samples: int = 1_000_000, seed: int = 0) -> NDArray[np.float64]:
    """Turns (radians, a ``step_deg`` grid on [0, 2π)) about the mesh frame's +z axis through its
    origin under which ``points`` ``(n, 3)`` (mesh frame, where the view truly lies) fit the
    surface as well as at their true placement, up to ``tolerance`` metres:

        rms(φ)² ≤ rms(0)² + tolerance²,   rms(φ)² = mean_i min(d(R_z(φ) pᵢ), clip)²,

    ``d`` the distance to a dense area-uniform surface sample (``samples`` points), clipped at
    ``clip`` (default 10 × tolerance) so that a few stray points weigh like any other miss.
    Always contains 0. A view that sees an asymmetric part gets the turns within about
    ``tolerance / extent`` radians of 0 (and of any symmetry of what it sees, e.g. a box's 180°);
    a view of a surface of revolution, the whole circle.

    The axis is the built-in objects' axis of revolution (they are modelled upright, revolved
    about +z, the mug's and teapot's bodies too)."""
    pts = _points(points, "turn_ambiguity: points")
    if not len(pts):
        raise ValueError("turn_ambiguity: points is empty")
    if not (np.isfinite(tolerance) and tolerance > 0):
        raise ValueError(f"turn_ambiguity: tolerance must be a positive finite distance in metres, got {tolerance!r}")
    clip = 10.0 * tolerance if clip is None else clip
    if not (np.isfinite(clip) and clip > 0):
        raise ValueError(f"turn_ambiguity: clip must be a positive finite distance in metres, got {clip!r}")
    if not (np.isfinite(step_deg) and 0 < step_deg <= 90):
        raise ValueError(f"turn_ambiguity: step_deg must be in (0, 90], got {step_deg!r}")
    dense, _ = sample_surface(mesh, samples, np.random.default_rng(seed))
    tree = cKDTree(dense)
    angles = np.radians(np.arange(0.0, 360.0, step_deg))
    c, s = np.cos(angles), np.sin(angles)
    ms = np.empty(len(angles))
    for k in range(len(angles)):
        x = c[k] * pts[:, 0] - s[k] * pts[:, 1]
        y = s[k] * pts[:, 0] + c[k] * pts[:, 1]
        d, _ = tree.query(np.column_stack([x, y, pts[:, 2]]), distance_upper_bound=clip)
        ms[k] = np.mean(np.minimum(d, clip) ** 2)
    return angles[ms <= ms[0] + tolerance ** 2]


def _truth_at_turn(view_pose, first_pose, turn: float) -> NDArray[np.float64]:
    """The true relative pose (view → first view, ``(7,)``) with the view turned by ``turn``
    radians about the mesh axis: ``inv(first) ∘ T_turn ∘ view``."""
    return compose_poses(invert_pose(first_pose), compose_poses(_turn(turn), view_pose))


def relative_pose_error_up_to_turns(estimate, view_pose, first_pose, view_turns, first_turns, *,
                                    step_deg: float | None = None):
    """Error of an estimated relative pose ``estimate`` (view → first view, ``(7,)``) up to the
    turns each view leaves free.

    ``view_pose``, ``first_pose``: the two views' true sensor → mesh poses; ``view_turns``,
    ``first_turns``: their :func:`turn_ambiguity` sets. Data that fit a view turned by β and the
    first view turned by α make ``inv(T_α ∘ first) ∘ (T_β ∘ view) = inv(first) ∘ T_{β−α} ∘ view``
    an equally valid truth; the error is the smallest rotation distance (radians) of ``estimate``
    to one of those, with the sensor origin's distance (metres) at that turn. Returns
    ``(rotation, translation, turn)`` with ``turn`` = β − α in radians (0 when the views fix it).

    ``step_deg``: the grid step of the turn sets. The sets sample intervals of free turns, so
    each grid turn stands for the ``step_deg`` wide interval around it; given the step, the best
    turn difference is refined continuously within half a step of the best grid difference
    (otherwise the grid alone leaves up to ``step_deg / 2`` of rotation error, which at a sensor
    0.6 m away is 1.3 mm for a 0.25° grid)."""
    if step_deg is not None and (isinstance(step_deg, bool) or not (np.isfinite(step_deg) and step_deg > 0)):
        raise ValueError(f"relative_pose_error_up_to_turns: step_deg must be a positive number of degrees, "
                         f"got {step_deg!r}")
    diffs = np.unique(np.round(np.subtract.outer(np.asarray(view_turns), np.asarray(first_turns)).ravel()
                               % (2 * np.pi), 12))
    est = np.asarray(estimate, dtype=np.float64)
    truths = np.array([_truth_at_turn(view_pose, first_pose, d) for d in diffs])
    rot = rotation_distance(np.broadcast_to(est[3:], truths[:, 3:].shape), truths[:, 3:])
    best = int(np.argmin(rot))
    turn, best_rot, best_truth = float(diffs[best]), float(rot[best]), truths[best]
    if step_deg is not None:
        from scipy.optimize import minimize_scalar

        half = np.radians(step_deg) / 2
        def rotation_error(d):
            return float(rotation_distance(est[3:], _truth_at_turn(view_pose, first_pose, d)[3:]))

        found = minimize_scalar(rotation_error, bounds=(turn - half, turn + half), method="bounded",
                                options={"xatol": 1e-9})
        if found.fun < best_rot:
            turn, best_rot = float(found.x), float(found.fun)
            best_truth = _truth_at_turn(view_pose, first_pose, turn)
    turn = float((turn + np.pi) % (2 * np.pi) - np.pi)
    return best_rot, float(np.linalg.norm(est[:3] - best_truth[:3])), turn


def displacement_at_turn(estimate, view_pose, first_pose, turn, points) -> float:
    """Largest distance (metres) between the view's ``points`` ``(n, 3)`` (its own frame) placed
    by ``estimate`` (view → first view) and by the truth at ``turn`` (radians, e.g. the third
    value of :func:`relative_pose_error_up_to_turns`): the pose error where the data are. A
    rotation error ε moves the sensor origin, 0.5–0.8 m away, by ε × that distance but the
    view's own points only by ε × their distance from the rotation's axis, a few centimetres."""
    pts = _points(points, "displacement_at_turn: points")
    if not len(pts):
        raise ValueError("displacement_at_turn: points is empty")
    placed = transform_points(np.asarray(estimate, dtype=np.float64), pts)
    true = transform_points(_truth_at_turn(view_pose, first_pose, turn), pts)
    return float(np.linalg.norm(placed - true, axis=1).max())
