"""Per-view data and the fit measures shared by the registration stages of :func:`learn_model`.

* :class:`View` — one partial view: its points and outward normals in its own sensor frame, a
  half-voxel grid of them (ICP input), a voxel surface model (pose-search input) and, once
  registered, its pose (4 × 4, view → model frame).
* :func:`overlap_rms` — fraction of a moved view's points within 1.5 voxels of a target cloud
  with normals within 45°, and the point-to-plane RMS of those pairs.
* :func:`free_space` — the fraction of points that a view's sensor would have had to see
  *through*: points lying more than 2 voxels in front of the surface the view measured along
  all four nearest rays.
"""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..conventions import real_array
from ..density import R3S2Density

#: Most views one call accepts (each costs pose searches).
MAX_VIEWS = 256


@dataclass(eq=False)
class View:
    """One partial view (arrays in its own sensor frame, metres)."""

    index: int
    points: NDArray[np.float64]
    normals: NDArray[np.float64]        # outward (towards the sensor)
    colours: NDArray[np.float64] | None
    sensor: NDArray[np.float64]
    fine: NDArray[np.float64] = None    # half-voxel grid, ICP source
    fine_normals: NDArray[np.float64] = None
    density: R3S2Density = None         # voxel model, pose-search input
    pose: NDArray[np.float64] | None = None  # 4 x 4 view -> model
    coarse: NDArray[np.float64] = None  # one-voxel grid, coarse ICP source
    coarse_normals: NDArray[np.float64] = None
    rays: tuple | None = None           # cache of ray_tree
    tree: cKDTree | None = None         # cache of fine_tree

    def fine_tree(self) -> cKDTree:
        """kd-tree of the half-voxel grid (own frame), built once."""
        if self.tree is None:
            self.tree = cKDTree(self.fine)
        return self.tree


def _view_arrays(view, i: int):
    from ..io import PointCloud

    if isinstance(view, PointCloud):
        pts = view.points
        colours = None if view.colors is None else view.colors.astype(np.float64) / 255.0
    elif isinstance(view, (str, bytes, os.PathLike)):
        raise TypeError(f"views[{i}] is a path; read it with graspdens.io.read_point_cloud first")
    else:
        pts, colours = real_array(view, f"views[{i}]"), None
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"views[{i}] must have shape (n, 3), got {pts.shape}")
    finite = np.isfinite(pts).all(axis=1)
    if not finite.all():
        raise ValueError(f"views[{i}] has {int((~finite).sum())} rows with NaN or infinite coordinates; drop them first")
    return np.ascontiguousarray(pts, dtype=np.float64), colours


def prepare_views(views, viewpoints, voxel, k) -> tuple[list[View], float]:
    """Checked :class:`View`\\ s of ``views`` (normals by PCA over ``k`` neighbours, oriented
    towards each sensor) and the voxel (default: ``default_voxel`` of the first view)."""
    from .. import visual

    if isinstance(views, (str, bytes)) or not isinstance(views, Sequence):
        raise TypeError(f"views must be a sequence of point clouds, got {type(views).__name__}")
    if not 1 <= len(views) <= MAX_VIEWS:
        raise ValueError(f"learn_model needs between 1 and {MAX_VIEWS} views, got {len(views)}")
    if viewpoints is not None:
        vp = real_array(viewpoints, "viewpoints")
        if vp.shape != (len(views), 3) or not np.isfinite(vp).all():
            raise ValueError(f"viewpoints must be a finite ({len(views)}, 3) array (one sensor position per view), got {vp.shape}")
    out = []
    for i, v in enumerate(views):
        pts, colours = _view_arrays(v, i)
        if len(pts) < max(k, 20):
            raise ValueError(f"views[{i}] has {len(pts)} points; a view needs at least {max(k, 20)}")
        sensor = np.zeros(3) if viewpoints is None else vp[i]
        normals = visual.estimate_normals(pts, k=k, viewpoint=sensor)
        out.append(View(i, pts, normals, colours, sensor))
    if voxel is None:
        voxel = visual.default_voxel(visual.cloud_diameter(out[0].points))
    voxel = float(voxel)
    if not (math.isfinite(voxel) and voxel > 0):
        raise ValueError(f"voxel must be a finite number of metres > 0, got {voxel}")
    for v in out:
        v.fine, v.fine_normals = visual.voxel_downsample(v.points, voxel / 2, v.normals)
        v.coarse, v.coarse_normals = visual.voxel_downsample(v.points, voxel, v.normals)
        v.density = visual.surface_model(v.points, v.normals, voxel=voxel, appearance=False)
    return out, voxel


def moved(m, pts, nrm):
    """Points and normals moved by the 4 × 4 rigid transform ``m``."""
    return pts @ m[:3, :3].T + m[:3, 3], nrm @ m[:3, :3].T


def ray_tree(view: View):
    """The view's measured surface as rays: a kd-tree of unit directions from its sensor, the
    ranges, the median range, and the cone holding every ray (unit mean direction, cosine of
    the half-angle), cached on the view."""
    if view.rays is None:
        rel = view.points - view.sensor
        rng_v = np.linalg.norm(rel, axis=1)
        dirs = rel / rng_v[:, None]
        axis = dirs.mean(axis=0)
        axis /= np.linalg.norm(axis)
        view.rays = (cKDTree(dirs), rng_v, float(np.median(rng_v)), axis, float((dirs @ axis).min()))
    return view.rays


def free_space(view: View, m, model_pts, voxel, *, background: bool = True) -> float:
    """Fraction of ``model_pts`` (model frame; ``m``: view → model) that ``view``'s sensor saw
    through, among those in its field of rays:

    * in front of the surface: > 2 voxels nearer than what the view measured along all four
      nearest rays (within one voxel at the median range);
    * ``background``: inside the cone of the view's rays but with no ray within 2 voxels (at
      their range) — the view saw past the object there (a view is taken to return every ray
      that meets the object: depth cameras drop some returns on dark or glancing surfaces,
      which this counts as background only where a gap is over 2 voxels wide).

    A point beside a depth discontinuity (a silhouette, a rim) has a near ray on the near
    surface and is not counted."""
    tree, rng_v, median, cone_axis, cone_cos = ray_tree(view)
    inv = np.linalg.inv(m)
    local = model_pts @ inv[:3, :3].T + inv[:3, 3] - view.sensor
    rng_m = np.linalg.norm(local, axis=1)
    ok = rng_m > 0
    local, rng_m = local[ok], rng_m[ok]
    dirs = local / rng_m[:, None]
    dist, idx = tree.query(dirs, k=4, distance_upper_bound=voxel / median)
    inside = np.isfinite(dist).all(axis=1)
    through = 0
    considered = int(inside.sum())
    if inside.any():
        # In front of all four neighbouring rays' measurements.
        nearest_surface = rng_v[idx[inside]].min(axis=1)
        through = int((rng_m[inside] < nearest_surface - 2.0 * voxel).sum())
    if background:
        rest = ~inside & (dirs @ cone_axis >= cone_cos)
        if rest.any():
            gap, _ = tree.query(dirs[rest], distance_upper_bound=2.0 * voxel / rng_m[rest].max())
            wide = ~np.isfinite(gap)
            # Only points with no ray within 2 voxels at their own range count.
            if wide.any():
                g2, _ = tree.query(dirs[rest][wide])
                wide_idx = np.flatnonzero(wide)
                wide = np.zeros_like(wide)
                wide[wide_idx] = g2 * rng_m[rest][wide_idx] > 2.0 * voxel
            through += int(wide.sum())
            considered += int(rest.sum())
    return through / considered if considered else 0.0


def pair_free_space(a: View, b: View, m_ab, voxel) -> float:
    """Free-space conflict of ``a`` placed in ``b``'s frame by ``m_ab`` (a → b), both ways: the
    larger of the fraction of ``b``'s points ``a``'s sensor saw through and vice versa (on the
    one-voxel grids: a fraction, so the finer grid would only cost time)."""
    placed = a.coarse @ m_ab[:3, :3].T + m_ab[:3, 3]
    return max(free_space(a, m_ab, b.coarse, voxel), free_space(b, np.eye(4), placed, voxel))


def overlap_rms(view: View, m, tree, target_pts, target_nrm, voxel):
    """(overlap, rms) of ``view``'s half-voxel points moved by ``m`` against a target cloud."""
    p, n = moved(m, view.fine, view.fine_normals)
    dist, idx = tree.query(p, distance_upper_bound=1.5 * voxel)
    ok = np.isfinite(dist)
    ok[ok] &= np.einsum("ij,ij->i", n[ok], target_nrm[idx[ok]]) >= math.cos(math.radians(45))
    overlap = float(ok.mean())
    if ok.any():
        res = np.einsum("ij,ij->i", p[ok] - target_pts[idx[ok]], target_nrm[idx[ok]])
        rms = float(np.sqrt(np.mean(res ** 2)))
    else:
        rms = float("inf")
    return overlap, rms
