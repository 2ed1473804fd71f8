"""Object models learned from unregistered partial views (thesis Chapter 3, SPEC §11).

:func:`learn_model` grows a surface model from depth views of one object whose relative poses
are unknown. Every view is a point cloud in its own sensor frame (sensor at the origin unless
``viewpoints`` says otherwise). The first view fixes the model frame.

**Global registration** (``registration="global"``, the default):

1. every pair of views gets several verified placements (:mod:`.pairwise`: pose-search
   candidates and their turns about the pair's axis of revolution, refined by ICP, each
   passing overlap, rms and the two-way free-space test);
2. a consensus search (:mod:`.assembly`) grows sets of mutually consistent placements from
   many seeds and keeps the largest set whose sensors contradict each other least; each of its
   views is then reseated against the union of the others where that contradicts them less
   (:mod:`.reseat`: turns about the union's axis of revolution);
3. views outside that set are tried incrementally (below), and rejected if they never fit.

**Incremental registration** (``registration="incremental"``; also the fallback): each further
view is

1. **aligned** with the model grown so far: :func:`graspdens.estimate_pose` (fast preset)
   finds the pose of the view's surface model in the fused model; the best few candidates are
   refined by point-to-plane ICP (:mod:`.icp`) on finer point sets (half-voxel grid) and the
   best-fitting one is kept;
2. **checked** (:class:`ViewFit`): the fraction of its points that lie on the model
   (``overlap``), their point-to-plane RMS, and the free-space conflict (``free_space``,
   :func:`.measures.free_space`): the fraction of model points the view's sensor would have
   had to see *through*, or of the view's points a fused view's sensor saw through, whichever
   is larger. A view that does not reach ``min_overlap`` or exceeds ``max_rms`` or
   ``max_free_space`` is put back and retried after other views have grown the model; one
   that never fits is reported in ``rejected``, not fused.

**Fusion**: each fused view's points, with normals estimated by PCA and oriented towards its
sensor — which for a view from outside an object is outwards — are added to the model cloud;
the model is the voxel merge of all fused points (cell centroid, axial mean normal signed like
the sum of the outward normals, :func:`graspdens.visual.voxel_downsample`). After all views are
in, their poses are refined together (:mod:`.simultaneous`: one point-to-plane energy over every
pair of views, the first view fixed), and the model is rebuilt.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..conventions import matrix_from_pose, pose_from_matrix
from ..density import R3S2Density
from .assembly import assemble
from .icp import icp_point_to_plane
from .measures import View, free_space, moved, overlap_rms, prepare_views
from .pairwise import pair_hypotheses
from .reseat import reseat
from .simultaneous import register_simultaneously

__all__ = ["LearnedModel", "ViewFit", "learn_model", "REFINEMENTS", "REGISTRATIONS"]

#: Defaults of the fit test (see ``docs/views.md`` for the measurements behind them).
MIN_OVERLAP = 0.3
MAX_RMS_VOXELS = 0.35
MAX_FREE_SPACE = 0.05
#: How the views' poses are found: all pairs then a global choice, or one view at a time.
REGISTRATIONS = ("global", "incremental")
#: How the fused poses are refined together at the end.
REFINEMENTS = ("simultaneous", "leave-one-out", "none")


@dataclass(frozen=True)
class ViewFit:
    """How view ``index`` fits the model: ``accepted``; ``overlap`` (fraction of its points
    within 1.5 voxels of the model with normals within 45°), ``rms`` (metres, point-to-plane
    over those points), ``free_space`` (free-space conflict, the larger of: the fraction of the
    model's points inside the view's field of rays lying more than 2 voxels in front of the
    surface the view measured, and the fraction of the view's points lying so in front of what
    a fused view measured),
    ``attempts`` (alignments against the grown model tried; 0 for a view placed by the global
    assembly) and ``reason`` (why it was rejected; ``""`` if accepted).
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
    cloud at full resolution (model frame, outward normals); ``voxel``: the grid (metres);
    ``info``: the settings, and for global registration ``pair_hypotheses`` (verified
    placements per view pair) and ``seconds`` per stage.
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


def _conflict(view: View, m, fused: "_Fused", model_pts) -> float:
    """Free-space conflict both ways: model points the new view saw through, and the new view's
    points (placed by ``m``) that some fused view saw through; the worst of them."""
    worst = free_space(view, m, model_pts, fused.voxel)
    placed = view.fine @ m[:3, :3].T + m[:3, 3]
    for member in fused.members:
        if member is not view:
            worst = max(worst, free_space(member, member.pose, placed, fused.voxel))
    return worst


class _Fused:
    """The fused cloud so far and its fine-grid ICP target."""

    def __init__(self, voxel):
        self.voxel = voxel
        self.members: list[View] = []

    def cloud(self, exclude: View | None = None):
        pts, nrm = [], []
        for v in self.members:
            if v is exclude:
                continue
            p, n = moved(v.pose, v.points, v.normals)
            pts.append(p)
            nrm.append(n)
        return np.vstack(pts), np.vstack(nrm)

    def target(self, exclude: View | None = None):
        from .. import visual

        pts, nrm = self.cloud(exclude)
        fine, fine_n = visual.voxel_downsample(pts, self.voxel / 2, nrm)
        return fine, fine_n, cKDTree(fine)


def _align(view: View, fused: _Fused, target, seed, candidates, settings, limits):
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
        overlap, rms = overlap_rms(view, m, tree, fine, fine_n, fused.voxel)
        screened.append((overlap - rms / fused.voxel, m))  # more overlap, then tighter
    screened.sort(key=lambda c: -c[0])
    best = None
    for _, m in screened[:max(1, candidates // 2)]:
        for dmax in (1.0, 0.5):
            m = icp_point_to_plane(view.fine, view.fine_normals, fine, fine_n, m,
                                   max_distance=dmax * fused.voxel, tree=tree).matrix
        overlap, rms = overlap_rms(view, m, tree, fine, fine_n, fused.voxel)
        free = _conflict(view, m, fused, fine)
        fits = overlap >= limits[0] and rms <= limits[1] and free <= limits[2]
        if best is None or (fits and not best[-1]):
            best = (m, overlap, rms, free, fits)
        if fits:
            break
    return best[:4]


def _grow(fused: _Fused, pending: list[View], fits, attempts, seed, candidates, settings, limits):
    """Incremental registration: align each pending view with the model grown so far, fuse it
    if it fits; keep passing over the pending views while the model grows (a view from the far
    side may share no surface with the first view but fit once its neighbours are in).
    Returns the last fit of each view still pending."""
    last = {}
    grown = True
    while pending and grown:
        grown = False
        target = fused.target()
        for view in list(pending):
            attempts[view.index] += 1
            s = (seed * 1_000_003 + view.index * 7919 + attempts[view.index]) % 2**63
            m, overlap, rms, free = _align(view, fused, target, s, candidates, settings, limits)
            last[view.index] = (overlap, rms, free)
            if overlap >= limits[0] and rms <= limits[1] and free <= limits[2]:
                view.pose = m
                fused.members.append(view)
                pending.remove(view)
                fits[view.index] = ViewFit(view.index, True, overlap, rms, free, attempts[view.index])
                target = fused.target()
                grown = True
    return last


def _global(prepared: list[View], voxel, seed, limits, turns, settings):
    """All-pairs hypotheses, then the global assembly; the group of the first view, in the
    first view's frame (poses set on the views), and the hypotheses."""
    hyps = {}
    for i, a in enumerate(prepared):
        for b in prepared[i + 1:]:
            s = (seed * 1_000_003 + a.index * 7919 + b.index * 104_729) % 2**63
            hyps[(a.index, b.index)] = pair_hypotheses(a, b, voxel, seed=s, limits=limits, turns=turns,
                                                       settings=settings)
    trace = []
    poses, order = assemble(prepared, hyps, voxel, limits, turns=turns, trace=trace)
    by_index = {v.index: v for v in prepared}
    poses = reseat(by_index, poses, order, voxel, limits, turns=turns, trace=trace)
    first = prepared[0]
    if first.index not in poses:
        # The first view fixes the frame; a chosen set without it is re-joined incrementally.
        poses, order = {first.index: np.eye(4)}, [first.index]
    to_first = np.linalg.inv(poses[first.index])
    members = [first] + [by_index[i] for i in order if i != first.index]
    for v in members:
        v.pose = to_first @ poses[v.index]
    return members, hyps, trace


def _reason(overlap, rms, free, limits) -> str:
    why = []
    if overlap < limits[0]:
        why.append(f"overlap {overlap:.2f} < {limits[0]:.2f}")
    if rms > limits[1]:
        why.append(f"rms {rms * 1e3:.2f} mm > {limits[1] * 1e3:.2f} mm")
    if free > limits[2]:
        why.append(f"free-space conflict {free:.2f} > {limits[2]:.2f}")
    return "; ".join(why)


def learn_model(views, *, voxel: float | None = None, viewpoints=None, seed: int = 0,
                min_overlap: float = MIN_OVERLAP, max_rms: float | None = None,
                max_free_space: float = MAX_FREE_SPACE, refine_rounds: int = 2, candidates: int = 8,
                registration: str = "global", refinement: str = "simultaneous", turns: int = 24,
                k: int = 16, appearance=None,
                **pose_settings) -> LearnedModel:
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
        refine_rounds: rounds of the leave-one-out refinement (``refinement="leave-one-out"``);
            0 turns the final refinement off, whatever ``refinement`` says.
        candidates: pose-search candidates screened by ICP per alignment with the grown model
            (the better half is polished and tested, best first).
        registration: ``"global"`` (default) — verified hypotheses for every view pair, then a
            global choice confirmed across pairs (:mod:`.pairwise`, :mod:`.assembly`); views it
            cannot join are then tried incrementally; ``"incremental"`` — one view at a time
            against the model grown so far (faster: one pose search per attempt instead of one
            per pair, but wrong on near-symmetric bodies, ``docs/views.md``).
        refinement: the final refinement of all fused poses together: ``"simultaneous"``
            (default) — one point-to-plane energy over every pair of views, solved for all poses
            at once (:mod:`.simultaneous`); ``"leave-one-out"`` — each view in turn by ICP against
            the union of the others, ``refine_rounds`` times (the earlier method; it lets the
            views drift, ``docs/views.md``); ``"none"``.
        turns: steps of the turns about an axis of revolution probed per pair and per reseated
            view (global registration; 0: pose-search candidates only, no reseat).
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
    for name, val, lo, hi in (("refine_rounds", refine_rounds, 0, 20), ("candidates", candidates, 1, 64),
                              ("turns", turns, 0, 360)):
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not lo <= val <= hi:
            raise ValueError(f"{name} must be an int in [{lo}, {hi}], got {val!r}")
    if registration not in REGISTRATIONS:
        raise ValueError(f"registration must be one of {REGISTRATIONS}, got {registration!r}")
    if refinement not in REFINEMENTS:
        raise ValueError(f"refinement must be one of {REFINEMENTS}, got {refinement!r}")
    if appearance is not None and appearance is not False:
        raise ValueError("appearance must be None (use the views' colours) or False")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    from ..pose import _OVERRIDES

    unknown = set(pose_settings) - _OVERRIDES - {"chains", "method", "refine"}
    if unknown:
        raise TypeError(f"learn_model got unknown settings {sorted(unknown)} (passed to estimate_pose; "
                        f"known: {sorted(_OVERRIDES | {'chains', 'method', 'refine'})})")
    prepared, voxel = prepare_views(views, viewpoints, voxel, k)
    rms_limit = MAX_RMS_VOXELS * voxel if max_rms is None else float(max_rms)
    if not rms_limit > 0:
        raise ValueError(f"max_rms must be > 0 metres, got {max_rms}")
    limits = (min_overlap, rms_limit, max_free_space)

    seconds = {}
    t0 = time.perf_counter()
    fused = _Fused(voxel)
    fits: dict[int, ViewFit] = {}
    attempts = {v.index: 0 for v in prepared}
    hyps = None
    if registration == "global" and len(prepared) > 1:
        fused.members, hyps, trace = _global(prepared, voxel, seed, limits, turns, pose_settings)
        seconds["global"] = time.perf_counter() - t0
    else:
        prepared[0].pose = np.eye(4)
        fused.members = [prepared[0]]
    fits[prepared[0].index] = ViewFit(prepared[0].index, True, 1.0, 0.0, 0.0, 0)
    if len(fused.members) > 1:
        fine, fine_n, tree = fused.target()
        for v in fused.members[1:]:
            fine, fine_n, tree = fused.target(exclude=v)
            overlap, rms = overlap_rms(v, v.pose, tree, fine, fine_n, voxel)
            fits[v.index] = ViewFit(v.index, True, overlap, rms, _conflict(v, v.pose, fused, fine), 0)
    placed = {v.index for v in fused.members}
    pending = [v for v in prepared if v.index not in placed]
    t1 = time.perf_counter()
    last = _grow(fused, pending, fits, attempts, seed, candidates, pose_settings, limits)
    seconds["incremental"] = time.perf_counter() - t1
    for view in pending:
        overlap, rms, free = last[view.index]
        fits[view.index] = ViewFit(view.index, False, overlap, rms, free, attempts[view.index],
                                   _reason(overlap, rms, free, limits))

    t1 = time.perf_counter()
    refined = None
    if refine_rounds and refinement != "none" and len(fused.members) > 1:
        if refinement == "simultaneous":
            refined = register_simultaneously(fused.members, voxel)
        else:
            for _ in range(refine_rounds):
                for view in fused.members[1:]:
                    fine, fine_n, tree = fused.target(exclude=view)
                    view.pose = icp_point_to_plane(view.fine, view.fine_normals, fine, fine_n, view.pose,
                                                   max_distance=0.5 * voxel, tree=tree).matrix
        # The fits at the final poses (free space too: the refinement may have moved a view).
        for view in fused.members[1:]:
            fine, fine_n, tree = fused.target(exclude=view)
            overlap, rms = overlap_rms(view, view.pose, tree, fine, fine_n, voxel)
            old = fits[view.index]
            fits[view.index] = ViewFit(view.index, True, overlap, rms, _conflict(view, view.pose, fused, fine),
                                       old.attempts)
    seconds["refine"] = time.perf_counter() - t1

    pts, nrm = fused.cloud()
    colours = None
    if appearance is None and all(v.colours is not None for v in fused.members):
        colours = np.vstack([v.colours for v in fused.members])
    model = visual.surface_model(pts, nrm, voxel=voxel, appearance=False if colours is None else colours)
    poses = np.full((len(prepared), 7), np.nan)
    for v in fused.members:
        poses[v.index] = pose_from_matrix(v.pose)
    info = {"min_overlap": min_overlap, "max_rms": rms_limit, "max_free_space": max_free_space,
            "refine_rounds": refine_rounds, "refinement": refinement, "seed": seed,
            "registration": registration, "turns": turns, "seconds": seconds}
    if refined is not None:
        info["simultaneous"] = refined
    if hyps is not None:
        info["pair_hypotheses"] = hyps
        info["assembly"] = trace
    return LearnedModel(model=model, poses=poses, fits=[fits[i] for i in range(len(prepared))],
                        order=[v.index for v in fused.members], points=pts, normals=nrm, voxel=voxel, info=info)
