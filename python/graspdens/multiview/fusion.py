"""Object models learned from unregistered partial views (thesis Chapter 3, SPEC §11).

:func:`learn_model` grows a surface model from depth views of one object whose relative poses
are unknown. Every view is a point cloud in its own sensor frame (sensor at the origin unless
``viewpoints`` says otherwise). The first view fixes the model frame. Each further view is

1. **aligned** with the model grown so far: :func:`graspdens.estimate_pose` (fast preset:
   point-pair hypotheses, annealing, ICP, verification) finds the pose of the view's surface
   model in the fused model; the best few candidates are then refined by point-to-plane ICP
   (:mod:`.icp`) on finer point sets (half-voxel grid) and the best-fitting one is kept;
2. **checked** (:class:`ViewFit`): the fraction of its points that lie on the model
   (``overlap``), their point-to-plane RMS, and the free-space conflict (``free_space``): the
   fraction of model points the view's sensor would have had to see *through* (in front of its
   measured surface along the same rays), or of the view's points a fused view's sensor saw
   through, whichever is larger. A view that does not reach ``min_overlap`` or exceeds
   ``max_rms`` or ``max_free_space`` is put back and retried after other views have grown the
   model; one that never fits is reported in ``rejected``, not fused;
3. **fused**: its points, with normals estimated by PCA and oriented towards its sensor — which
   for a view from outside an object is outwards — are added to the model cloud; the model is
   the voxel merge of all fused points (cell centroid, axial mean normal signed like the sum of
   the outward normals, :func:`graspdens.visual.voxel_downsample`).

After all views are in, ``refine_rounds`` rounds re-align every fused view but the first by ICP
against the union of the others (removing the drift of the incremental order), and the model is
rebuilt.
"""
from __future__ import annotations

import math
import os
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..conventions import matrix_from_pose, pose_from_matrix, real_array
from ..density import R3S2Density
from .icp import icp_point_to_plane

__all__ = ["LearnedModel", "ViewFit", "learn_model"]

#: Defaults of the fit test (see ``docs/views.md`` for the measurements behind them).
MIN_OVERLAP = 0.3
MAX_RMS_VOXELS = 0.35
MAX_FREE_SPACE = 0.05
#: Most views one call accepts (each costs a pose search per attempt).
MAX_VIEWS = 256


@dataclass(frozen=True)
class ViewFit:
    """How view ``index`` fits the model: ``accepted``; ``overlap`` (fraction of its points
    within 1.5 voxels of the model with normals within 45°), ``rms`` (metres, point-to-plane
    over those points), ``free_space`` (free-space conflict, the larger of: the fraction of the
    model's points inside the view's field of rays lying more than 2 voxels in front of the
    surface the view measured, and the fraction of the view's points lying so in front of what
    a fused view measured),
    ``attempts`` (alignments tried) and ``reason`` (why it was rejected; ``""`` if accepted).
    All measured at the view's final pose (the last attempt's for a rejected view)."""

    index: int
    accepted: bool
    overlap: float
    rms: float
    free_space: float
    attempts: int
    reason: str = ""


@dataclass(frozen=True)
class LearnedModel:
    """Result of :func:`learn_model`.

    ``model``: the fused surface model (:class:`graspdens.R3S2Density`, first view's frame);
    ``poses``: ``(k, 7)`` pose of each view's sensor frame in the model frame (view ``i`` →
    first view), NaN rows for rejected views; ``fits``: one :class:`ViewFit` per view;
    ``order``: the views in the order they were fused; ``points`` / ``normals``: the fused
    cloud at full resolution (model frame, outward normals); ``voxel``: the grid (metres).
    """

    model: R3S2Density
    poses: NDArray[np.float64]
    fits: list[ViewFit]
    order: list[int]
    points: NDArray[np.float64]
    normals: NDArray[np.float64]
    voxel: float
    info: dict = field(default_factory=dict)

    @property
    def rejected(self) -> list[int]:
        """Indices of the views that were not fused."""
        return [f.index for f in self.fits if not f.accepted]


@dataclass
class _View:
    index: int
    points: NDArray[np.float64]        # sensor frame
    normals: NDArray[np.float64]       # outward (towards the sensor)
    colours: NDArray[np.float64] | None
    sensor: NDArray[np.float64]
    fine: NDArray[np.float64] = None   # half-voxel grid, ICP source
    fine_normals: NDArray[np.float64] = None
    density: R3S2Density = None        # voxel model, pose-search input
    pose: NDArray[np.float64] | None = None  # 4 x 4 view -> model
    rays: tuple | None = None          # cache of _ray_tree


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


def _prepare(views, viewpoints, voxel, k):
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
        out.append(_View(i, pts, normals, colours, sensor))
    if voxel is None:
        voxel = visual.default_voxel(visual.cloud_diameter(out[0].points))
    voxel = float(voxel)
    if not (math.isfinite(voxel) and voxel > 0):
        raise ValueError(f"voxel must be a finite number of metres > 0, got {voxel}")
    for v in out:
        v.fine, v.fine_normals = visual.voxel_downsample(v.points, voxel / 2, v.normals)
        v.density = visual.surface_model(v.points, v.normals, voxel=voxel, appearance=False)
    return out, voxel


def _moved(m, pts, nrm):
    return pts @ m[:3, :3].T + m[:3, 3], nrm @ m[:3, :3].T


def _ray_tree(view: _View):
    """The view's measured surface as rays: a kd-tree of unit directions from its sensor, the
    ranges, and the angular radius of half a voxel at the median range (cached on the view)."""
    if view.rays is None:
        rel = view.points - view.sensor
        rng_v = np.linalg.norm(rel, axis=1)
        view.rays = (cKDTree(rel / rng_v[:, None]), rng_v, float(np.median(rng_v)))
    return view.rays


def _free_space(view: _View, m, model_pts, voxel) -> float:
    """Fraction of ``model_pts`` (model frame) inside ``view``'s ray field (``m``: view → model)
    that lie > 2 voxels in front of the surface the view measured along the four nearest rays
    (within one voxel at the median range): the view's sensor saw through them."""
    tree, rng_v, median = _ray_tree(view)
    inv = np.linalg.inv(m)
    local = model_pts @ inv[:3, :3].T + inv[:3, 3] - view.sensor
    rng_m = np.linalg.norm(local, axis=1)
    ok = rng_m > 0
    local, rng_m = local[ok], rng_m[ok]
    dist, idx = tree.query(local / rng_m[:, None], k=4, distance_upper_bound=voxel / median)
    inside = np.isfinite(dist).all(axis=1)
    if not inside.any():
        return 0.0
    # In front of all four neighbouring rays' measurements: a point beside a depth
    # discontinuity (a silhouette, a rim) has a near neighbour and is not counted.
    nearest_surface = rng_v[idx[inside]].min(axis=1)
    return float((rng_m[inside] < nearest_surface - 2.0 * voxel).mean())


def _conflict(view: _View, m, fused: "_Fused", model_pts) -> float:
    """Free-space conflict both ways: model points the new view saw through, and the new view's
    points (placed by ``m``) that some fused view saw through; the worst of them."""
    worst = _free_space(view, m, model_pts, fused.voxel)
    placed = view.fine @ m[:3, :3].T + m[:3, 3]
    for member in fused.members:
        worst = max(worst, _free_space(member, member.pose, placed, fused.voxel))
    return worst


def _fit(view: _View, m, tree, model_pts, model_nrm, voxel):
    p, n = _moved(m, view.fine, view.fine_normals)
    dist, idx = tree.query(p, distance_upper_bound=1.5 * voxel)
    ok = np.isfinite(dist)
    ok[ok] &= np.einsum("ij,ij->i", n[ok], model_nrm[idx[ok]]) >= math.cos(math.radians(45))
    overlap = float(ok.mean())
    if ok.any():
        res = np.einsum("ij,ij->i", p[ok] - model_pts[idx[ok]], model_nrm[idx[ok]])
        rms = float(np.sqrt(np.mean(res ** 2)))
    else:
        rms = float("inf")
    return overlap, rms


class _Fused:
    """The fused cloud so far and its fine-grid ICP target."""

    def __init__(self, voxel):
        self.voxel = voxel
        self.members: list[_View] = []

    def cloud(self, exclude: _View | None = None):
        pts, nrm = [], []
        for v in self.members:
            if v is exclude:
                continue
            p, n = _moved(v.pose, v.points, v.normals)
            pts.append(p)
            nrm.append(n)
        return np.vstack(pts), np.vstack(nrm)

    def target(self, exclude: _View | None = None):
        from .. import visual

        pts, nrm = self.cloud(exclude)
        fine, fine_n = visual.voxel_downsample(pts, self.voxel / 2, nrm)
        return fine, fine_n, cKDTree(fine)


def _align(view: _View, fused: _Fused, target, seed, candidates, settings, limits):
    """Best pose (4 x 4 view -> model) among the pose search's candidates after ICP, and its fit."""
    from .. import visual
    from ..pose import estimate_pose

    fine, fine_n, tree = target
    model_pts, model_nrm = fused.cloud()
    scene = visual.surface_model(model_pts, model_nrm, voxel=fused.voxel, appearance=False)
    est = estimate_pose(view.density, scene, seed=seed, **settings)
    # Screen the candidates with one wide ICP pass (wide pairs converge from afar), then polish
    # them best first with narrow passes (precise) until one passes the whole fit test.
    screened = []
    for pose in est.chains[:candidates]:
        m = icp_point_to_plane(view.fine, view.fine_normals, fine, fine_n, matrix_from_pose(pose),
                               max_distance=2.0 * fused.voxel, iterations=15, tree=tree).matrix
        overlap, rms = _fit(view, m, tree, fine, fine_n, fused.voxel)
        screened.append((overlap - rms / fused.voxel, m))  # more overlap, then tighter
    screened.sort(key=lambda c: -c[0])
    best = None
    for _, m in screened[:max(1, candidates // 2)]:
        for dmax in (1.0, 0.5):
            m = icp_point_to_plane(view.fine, view.fine_normals, fine, fine_n, m,
                                   max_distance=dmax * fused.voxel, tree=tree).matrix
        overlap, rms = _fit(view, m, tree, fine, fine_n, fused.voxel)
        free = _conflict(view, m, fused, fine)
        fits = overlap >= limits[0] and rms <= limits[1] and free <= limits[2]
        if best is None or (fits and not best[-1]):
            best = (m, overlap, rms, free, fits)
        if fits:
            break
    return best[:4]


def learn_model(views, *, voxel: float | None = None, viewpoints=None, seed: int = 0,
                min_overlap: float = MIN_OVERLAP, max_rms: float | None = None,
                max_free_space: float = MAX_FREE_SPACE, refine_rounds: int = 2, candidates: int = 8,
                k: int = 16, appearance=None, **pose_settings) -> LearnedModel:
    """Fuse partial views of one object, relative poses unknown, into one surface model.

    Args:
        views: ``(n_i, 3)`` arrays or :class:`graspdens.io.PointCloud`\\ s (metres), each in its
            own sensor frame; the first fixes the model frame.
        voxel: model grid (metres); default ``diameter / 40`` of the first view (an object's
            view is nearly as wide as the object).
        viewpoints: ``(k, 3)`` sensor position of each view in its own frame (default: origins).
        seed: seeds the pose searches (results are deterministic for a seed).
        min_overlap, max_rms, max_free_space: the fit test (module docstring); ``max_rms``
            defaults to ``0.35 · voxel``.
        refine_rounds: final leave-one-out ICP rounds over all fused views.
        candidates: pose-search candidates screened by ICP per alignment (the better half is
            polished and tested, best first).
        appearance: ``None`` — the views' colours when every fused view has them; ``False`` —
            a colour-blind model.
        pose_settings: passed to :func:`graspdens.estimate_pose` (e.g. ``chains=``).

    Returns a :class:`LearnedModel`; views that never fit are in ``.rejected``, with NaN poses.
    """
    from .. import visual

    if not 0.0 < min_overlap <= 1.0:
        raise ValueError(f"min_overlap must lie in (0, 1], got {min_overlap}")
    if not 0.0 <= max_free_space <= 1.0:
        raise ValueError(f"max_free_space must lie in [0, 1], got {max_free_space}")
    for name, val, lo, hi in (("refine_rounds", refine_rounds, 0, 20), ("candidates", candidates, 1, 64)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not lo <= val <= hi:
            raise ValueError(f"{name} must be an int in [{lo}, {hi}], got {val!r}")
    if appearance is not None and appearance is not False:
        raise ValueError("appearance must be None (use the views' colours) or False")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    prepared, voxel = _prepare(views, viewpoints, voxel, k)
    rms_limit = MAX_RMS_VOXELS * voxel if max_rms is None else float(max_rms)
    if not rms_limit > 0:
        raise ValueError(f"max_rms must be > 0 metres, got {max_rms}")

    fused = _Fused(voxel)
    first = prepared[0]
    first.pose = np.eye(4)
    fused.members.append(first)
    fits: dict[int, ViewFit] = {0: ViewFit(0, True, 1.0, 0.0, 0.0, 0)}
    attempts = {v.index: 0 for v in prepared}
    last = {}
    pending = list(prepared[1:])
    # Keep passing over the pending views while the model grows: a view from the far side may
    # share no surface with the first view but fit once its neighbours are in.
    grown = True
    while pending and grown:
        grown = False
        target = fused.target()
        for view in list(pending):
            attempts[view.index] += 1
            s = (seed * 1_000_003 + view.index * 7919 + attempts[view.index]) % 2**63
            m, overlap, rms, free = _align(view, fused, target, s, candidates, pose_settings,
                                           (min_overlap, rms_limit, max_free_space))
            last[view.index] = (overlap, rms, free)
            if overlap >= min_overlap and rms <= rms_limit and free <= max_free_space:
                view.pose = m
                fused.members.append(view)
                pending.remove(view)
                fits[view.index] = ViewFit(view.index, True, overlap, rms, free, attempts[view.index])
                target = fused.target()
                grown = True
    for view in pending:
        overlap, rms, free = last[view.index]
        why = []
        if overlap < min_overlap:
            why.append(f"overlap {overlap:.2f} < {min_overlap:.2f}")
        if rms > rms_limit:
            why.append(f"rms {rms * 1e3:.2f} mm > {rms_limit * 1e3:.2f} mm")
        if free > max_free_space:
            why.append(f"free-space conflict {free:.2f} > {max_free_space:.2f}")
        fits[view.index] = ViewFit(view.index, False, overlap, rms, free, attempts[view.index],
                                   "; ".join(why))

    for _ in range(refine_rounds if len(fused.members) > 1 else 0):
        for view in fused.members[1:]:
            fine, fine_n, tree = fused.target(exclude=view)
            view.pose = icp_point_to_plane(view.fine, view.fine_normals, fine, fine_n, view.pose,
                                           max_distance=0.5 * voxel, tree=tree).matrix
    if refine_rounds and len(fused.members) > 1:
        for view in fused.members[1:]:
            fine, fine_n, tree = fused.target(exclude=view)
            overlap, rms = _fit(view, view.pose, tree, fine, fine_n, voxel)
            old = fits[view.index]
            fits[view.index] = ViewFit(view.index, True, overlap, rms, old.free_space, old.attempts)

    pts, nrm = fused.cloud()
    colours = None
    if appearance is None and all(v.colours is not None for v in fused.members):
        colours = np.vstack([v.colours for v in fused.members])
    model = visual.surface_model(pts, nrm, voxel=voxel, appearance=False if colours is None else colours)
    poses = np.full((len(prepared), 7), np.nan)
    for v in fused.members:
        poses[v.index] = pose_from_matrix(v.pose)
    return LearnedModel(model=model, poses=poses, fits=[fits[i] for i in range(len(prepared))],
                        order=[v.index for v in fused.members], points=pts, normals=nrm, voxel=voxel,
                        info={"min_overlap": min_overlap, "max_rms": rms_limit,
                              "max_free_space": max_free_space, "refine_rounds": refine_rounds,
                              "seed": seed})
