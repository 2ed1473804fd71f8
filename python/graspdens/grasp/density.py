"""Grasp densities (thesis Chapter 4, SPEC §5): SE(3) densities over hand poses in the object
frame, initial densities from surface geometry or demonstrations, and empirical densities
learned from trial outcomes by importance sampling.

* :func:`approach_poses` — the initial-density construction of Section 5.4.2: for each oriented
  surface point, a hand whose approach axis (+z) points along the inward normal, palm centre at
  ``standoff`` metres from the surface, rotated about its approach axis uniformly in [0, 2π).
* :func:`initial_density` — those poses as particles of an :class:`~graspdens.SE3Density`.
* :func:`demonstration_density` — a kernel density over teacher poses.
* :func:`empirical_density` — from trials drawn from ``q``: successful poses ``xᵢ`` weighted
  ``wᵢ ∝ 1/q(xᵢ)`` (normalised ``q``), so the result is ∝ success likelihood over the explored
  region.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import quat_from_matrix
from ..density import SE3Density, as_rows

__all__ = ["approach_poses", "demonstration_density", "empirical_density", "initial_density",
           "surface_samples"]

#: Default palm stand-off from the surface (m): the simulated approach then closes the last
#: 5 mm of it, or stops at contact (Section 5.4.2, step 3).
DEFAULT_STANDOFF = 0.004
#: Default bandwidths of grasp densities: 1 cm, 0.3 rad.
DEFAULT_POSITION_BANDWIDTH = 0.01
DEFAULT_ORIENTATION_BANDWIDTH = 0.3


def surface_samples(obj, n: int, *, seed: int = 0) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``n`` area-weighted points of an object's surface with *outward* unit normals (object
    frame, metres). ``obj``: a built-in name, a mesh path, a :class:`GraspObject` or a trimesh."""
    import trimesh

    from .objects import GraspObject, load_object

    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
        raise ValueError(f"n must be an int >= 1, got {n!r}")
    if isinstance(obj, trimesh.Trimesh):
        mesh = obj
    else:
        mesh = (obj if isinstance(obj, GraspObject) else load_object(obj)).trimesh()
    pts, faces = trimesh.sample.sample_surface(mesh, int(n), seed=seed)
    return np.asarray(pts, dtype=np.float64), np.asarray(mesh.face_normals[faces], dtype=np.float64)


def approach_poses(points: ArrayLike, normals: ArrayLike, *, standoff: float = DEFAULT_STANDOFF,
                   seed: int | None = 0) -> NDArray[np.float64]:
    """Hand poses ``(n, 7)`` approaching each oriented point along its inward normal.

    ``normals`` point *out of* the object; the hand's +z (approach) is ``−n``, its palm centre at
    ``p + standoff · n``, and its spin about the approach axis uniform in [0, 2π).
    """
    p = as_rows(points, 3, "points")
    nrm = as_rows(normals, 3, "normals")
    if len(p) != len(nrm):
        raise ValueError(f"points and normals differ in length ({len(p)} vs {len(nrm)})")
    if not np.all(np.isfinite(p)) or not np.all(np.isfinite(nrm)):
        raise ValueError("points and normals must be finite")
    length = np.linalg.norm(nrm, axis=1)
    if np.any(np.abs(length - 1) > 1e-6):
        raise ValueError("normals must be unit vectors")
    if not np.isfinite(standoff) or standoff < 0:
        raise ValueError(f"standoff must be a finite distance >= 0 (m), got {standoff}")
    rng = np.random.default_rng(seed)
    z = -nrm
    # Any x perpendicular to z, then the uniform spin.
    helper = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    x0 = np.cross(helper, z)
    x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
    y0 = np.cross(z, x0)
    spin = rng.uniform(0.0, 2 * np.pi, len(p))[:, None]
    x = np.cos(spin) * x0 + np.sin(spin) * y0
    y = np.cross(z, x)
    rot = np.stack([x, y, z], axis=2)  # columns: hand axes in the object frame
    return np.concatenate([p + standoff * nrm, quat_from_matrix(rot)], axis=1)


def initial_density(obj, *, n: int = 500, standoff: float = DEFAULT_STANDOFF, seed: int = 0,
                    position_bandwidth: float = DEFAULT_POSITION_BANDWIDTH,
                    orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH) -> SE3Density:
    """Initial grasp density of an object from its surface (Section 5.4.2): ``n`` approach poses
    on area-weighted surface samples, as an SE(3) density."""
    pts, nrm = surface_samples(obj, n, seed=seed)
    return SE3Density(approach_poses(pts, nrm, standoff=standoff, seed=seed),
                      position_bandwidth=position_bandwidth, orientation_bandwidth=orientation_bandwidth)


def demonstration_density(poses: ArrayLike, *, position_bandwidth: float = DEFAULT_POSITION_BANDWIDTH,
                          orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH) -> SE3Density:
    """A grasp density from teacher demonstrations: a kernel density over the poses ``(n, 7)``."""
    return SE3Density(poses, position_bandwidth=position_bandwidth, orientation_bandwidth=orientation_bandwidth)


def empirical_density(proposal: SE3Density, poses: ArrayLike, success: ArrayLike, *,
                      position_bandwidth: float | None = None,
                      orientation_bandwidth: float | None = None) -> SE3Density:
    """Empirical grasp density by importance sampling (Chapter 4).

    ``poses`` ``(n, 7)`` were drawn from ``proposal`` and ``success`` ``(n,)`` says which trials
    succeeded. Successful poses become particles weighted ``1/q(xᵢ)`` with ``q`` the normalised
    proposal, so the density is proportional to the success likelihood where ``q`` explored.
    Bandwidths default to the proposal's.
    """
    x = as_rows(poses, 7, "poses")
    ok = np.asarray(success, dtype=bool)
    if ok.shape != (len(x),):
        raise ValueError(f"success must have shape ({len(x)},), got {ok.shape}")
    if not ok.any():
        raise ValueError("no successful trial: an empirical density needs at least one success")
    q = proposal.evaluate(x[ok], normalized=True, method="linear")
    if np.any(q <= 0):
        raise ValueError("some successful poses have zero proposal density: were they drawn from it?")
    # 1/q in the log domain, rescaled before exponentiating: q spans many orders of magnitude.
    logw = -np.log(q)
    w = np.exp(logw - logw.max())
    return SE3Density(x[ok], w,
                      position_bandwidth=proposal.position_bandwidth if position_bandwidth is None else position_bandwidth,
                      orientation_bandwidth=proposal.orientation_bandwidth if orientation_bandwidth is None else orientation_bandwidth)
