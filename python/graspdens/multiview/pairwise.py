"""Verified relative-pose hypotheses between two partial views (the edges of the view graph).

A pose search finds the placement of one view in another that maximises their overlap; for a
near-symmetric body (a mug's cylinder, a teapot's belly) that is often a wrong one — a view
without the handle fits a view with it at any turn about the body's axis, and a side view of a
cylinder fits itself flipped. So for each ordered pair ``(a, b)`` this module collects *several*
distinct placements of ``a`` in ``b``'s frame that each pass the fit test, and leaves the choice
to the global assembly (:mod:`.assembly`), which asks the other views:

1. seeds: the distinct candidates of ``estimate_pose(a's voxel model, b's voxel model)``;
2. probes: the best seed turned about the axis of revolution of the pair's surfaces
   (:func:`.revolution.fit_revolution_axis` on ``b`` and the placed ``a``) by every
   ``360° / turns`` step, with and without a half turn across the axis — the placements a
   body of revolution leaves open, among them the right one when the distinctive part (a
   handle, a spout) is in both views;
3. every seed and probe gets a coarse ICP pass (point-to-plane, pairs within 2 voxels) on a
   one-voxel grid of ``a``; the ``polish`` best distinct ones by inlier fraction whose
   free-space conflict is below twice the limit get narrow passes (1, then 0.5 voxel) on the
   half-voxel grid, and the fit test: overlap (the larger of the two
   directions' fractions) ≥ ``min_overlap``, rms ≤ ``max_rms``, and the two-way free-space
   conflict ≤ ``max_free_space`` (:func:`.measures.pair_free_space`).

Distinct: two placements of ``a`` differ when their rotation differs by more than
:data:`SAME_ANGLE` or they move ``a``'s centroid apart by more than :data:`SAME_SHIFT` voxels.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from ..conventions import matrix_from_pose
from .icp import icp_point_to_plane
from .measures import View, overlap_rms, pair_free_space
from .revolution import fit_revolution_axis, turn_probes

__all__ = ["PairHypothesis", "pair_hypotheses", "same_placement", "SAME_ANGLE", "SAME_SHIFT"]

#: Two placements are the same within this rotation (radians) ...
SAME_ANGLE = math.radians(4.0)
#: ... and this displacement of the moved view's centroid (voxels).
SAME_SHIFT = 2.0


@dataclass(frozen=True)
class PairHypothesis:
    """Placement ``matrix`` (4 × 4) of view ``a`` in view ``b``'s frame that passed the fit
    test; ``overlap`` the larger of the two directions' overlap fractions, ``mutual`` their
    mean, ``rms`` (metres) of ``a`` on ``b``, ``free_space`` the two-way conflict."""

    a: int
    b: int
    matrix: NDArray[np.float64]
    overlap: float
    mutual: float
    rms: float
    free_space: float

    def inverse(self) -> "PairHypothesis":
        """The same hypothesis seen from ``b`` (placement of ``b`` in ``a``'s frame)."""
        return PairHypothesis(self.b, self.a, np.linalg.inv(self.matrix), self.overlap, self.mutual,
                              self.rms, self.free_space)


def same_placement(m1, m2, centroid, voxel) -> bool:
    """Whether two placements of a view (4 × 4) agree within :data:`SAME_ANGLE` and
    :data:`SAME_SHIFT` voxels at the view's ``centroid`` (its own frame)."""
    rel = m1[:3, :3].T @ m2[:3, :3]
    angle = math.acos(max(-1.0, min(1.0, (np.trace(rel) - 1.0) / 2.0)))
    shift = np.linalg.norm((m1[:3, :3] - m2[:3, :3]) @ centroid + m1[:3, 3] - m2[:3, 3])
    return angle <= SAME_ANGLE and shift <= SAME_SHIFT * voxel


def _probes(a: View, b: View, best, turns: int):
    """``best`` turned about the pair's axis of revolution by every step, and flipped across it."""
    placed_p = a.fine @ best[:3, :3].T + best[:3, 3]
    placed_n = a.fine_normals @ best[:3, :3].T
    axis = fit_revolution_axis(np.vstack([b.fine, placed_p]), np.vstack([b.fine_normals, placed_n]))
    return turn_probes(placed_p, axis, best, turns)


def pair_hypotheses(a: View, b: View, voxel: float, *, seed: int, limits, turns: int = 24,
                    polish: int = 12, settings=None) -> list[PairHypothesis]:
    """Distinct verified placements of ``a`` in ``b``'s frame, best mutual overlap first.

    ``limits``: ``(min_overlap, max_rms, max_free_space)``; ``turns``: probe steps about the
    axis (0: seeds only); ``polish``: most candidates refined and tested; ``settings``: passed
    to :func:`graspdens.estimate_pose`."""
    from ..pose import estimate_pose

    tree_b = b.fine_tree()
    est = estimate_pose(a.density, b.density, seed=seed, **(settings or {}))
    centroid = a.fine.mean(axis=0)
    seeds = []
    for pose in est.chains:
        m = matrix_from_pose(pose)
        if not any(same_placement(m, s, centroid, voxel) for s in seeds):
            seeds.append(m)
    coarse = a.coarse if a.coarse is not None else a.fine
    coarse_n = a.coarse_normals if a.coarse is not None else a.fine_normals
    screened = []
    for start in seeds[:4] + (_probes(a, b, seeds[0], turns) if turns else []):
        r = icp_point_to_plane(coarse, coarse_n, b.fine, b.fine_normals, start,
                               max_distance=2.0 * voxel, iterations=10, tree=tree_b)
        if r.inlier_fraction >= 0.5 * limits[0]:
            screened.append((r.inlier_fraction, r.matrix))
    screened.sort(key=lambda c: -c[0])
    # Distinct coarse placements the free-space test does not already exclude: on a body of
    # revolution the right one often has less overlap than wrong turns, so rank alone is no
    # filter; the polish limit bounds the cost.
    candidates = []
    for _, m in screened:
        if len(candidates) >= polish:
            break
        if any(same_placement(m, c, centroid, voxel) for c in candidates):
            continue
        if pair_free_space(a, b, m, voxel) > 2.0 * limits[2]:
            continue
        candidates.append(m)
    kept: list[PairHypothesis] = []
    polished = []
    tree_a = a.fine_tree()
    for m in candidates:
        for dmax in (1.0, 0.5):
            m = icp_point_to_plane(a.fine, a.fine_normals, b.fine, b.fine_normals, m,
                                   max_distance=dmax * voxel, iterations=20, tree=tree_b).matrix
        if any(same_placement(m, p, centroid, voxel) for p in polished):
            continue
        polished.append(m)
        ov_ab, rms = overlap_rms(a, m, tree_b, b.fine, b.fine_normals, voxel)
        ov_ba, _ = overlap_rms(b, np.linalg.inv(m), tree_a, a.fine, a.fine_normals, voxel)
        if max(ov_ab, ov_ba) < limits[0] or rms > limits[1]:
            continue
        free = pair_free_space(a, b, m, voxel)
        if free > limits[2]:
            continue
        kept.append(PairHypothesis(a.index, b.index, m, max(ov_ab, ov_ba), (ov_ab + ov_ba) / 2, rms, free))
    kept.sort(key=lambda h: -h.mutual)
    return kept
