"""Local refinement of a part's alignment on a novel object (an extension of Eq. 5.4; SPEC §7).

Why: :func:`~.transfer.align_part` samples ``d_v^c`` (Eq. 5.2, 5.4) with the visual models'
own kernels (≈ 3 mm, 0.3 rad). Those kernels let ``d_v^c`` be wide — ≈ 0.3/√5 rad per axis at a
peak — and on the built-in objects (surfaces of revolution) it holds ridges at 0.9 of the peak:
the transferred grasps come out 13–42° off the novel surface, while a Barrett grasp succeeds
only within ≈ 0.01 rad of flush (docs/generalization.md). Measured on the four parts the
experiment selected: grasps moved by ``h`` succeed 0.3–1.3 %, the same grasps moved by the *best*
pose refined by ICP 0.3–33 % (goblet: 1 % → 33 %); with ``upright=True`` and the grasps settled
(:mod:`.settle`), the experiment's generalisation-based densities succeed 0.4–54 %.

Method (:func:`refine_alignment`), for one :class:`~.transfer.PartAlignment`:

1. the ``top`` distinct poses of largest importance weight (they hold most of ``h``'s mass: the
   effective sample size is 1–100);
2. each is refined by point-to-plane ICP (:func:`graspdens.multiview.icp.icp_point_to_plane`) of
   the part's visual points onto the object's visual model, pairs within ``max_distance`` whose
   normals agree within 45°: a local maximiser of the surfaces' overlap. With ``upright=True``
   the pose's tilt is removed first and the ICP moves only along translations and rotations
   about +z (:func:`upright_icp`): both objects stand upright on a table (+z up), so a part of
   one sits on the other by a yaw and a translation — 6-DoF ICP from a tilted pose converges
   to a tilted local fit on these surfaces of revolution;
3. the refined poses are weighted by ``d̃_v^c``, the cross-correlation of Eq. 5.2 with both visual
   models at the *fine* kernels ``fine_bandwidths`` (default 1.5 mm, 0.1 rad): the same target,
   but with kernels as narrow as the surface sampling allows, so a pose that fits the surface to
   a millimetre outweighs one that fits it to a centimetre.

The result is a discrete (mode) approximation of Eq. 5.4's ``h`` with the fine kernels — not an
importance sample any more (the refined poses' density is unknown). The weights are scaled so
that their mean is the part's ``Z_p = ∫ d_v^c`` from the importance sample: a part's share in
Eq. 5.7 stays its visual resemblance with the object, as the thesis writes it.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from ..conventions import matrix_from_quat, quat_from_matrix
from ..correlation import cross_correlation
from ..density import R3S2Density
from .initial import check_bandwidth_pair, check_count, check_positive, check_seed, check_visual_model
from .transfer import PartAlignment

__all__ = ["DEFAULT_FINE_BANDWIDTHS", "REFINE_VERSION", "refine_alignment", "upright_icp"]

#: Version of the refinement's method and defaults: the experiment's configuration records it, so
#: a run directory of another version is refused (1: upright ICP of the 256 heaviest poses).
REFINE_VERSION = 1

#: Kernels (σ_t m, σ_r rad) of the visual models when refined poses are weighted: ≈ half the
#: default visual models' point spacing (diameter / 40 ≈ 3 mm) and a third of their 0.3 rad.
DEFAULT_FINE_BANDWIDTHS = (0.0015, 0.1)
#: Pairs of the ICP whose normals differ more than this are not used (two sides of a thin wall).
_ICP_MAX_ANGLE = math.radians(45.0)


def _matrix(pose: np.ndarray) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = matrix_from_quat(pose[3:])
    m[:3, 3] = pose[:3]
    return m


def _pose(m: np.ndarray) -> np.ndarray:
    out = np.empty(7)
    out[:3] = m[:3, 3]
    out[3:] = quat_from_matrix(m[:3, :3])
    return out


def _yaw_only(m: np.ndarray) -> np.ndarray:
    """The rotation about +z closest to ``m``'s (its tilt removed), translation kept."""
    out = m.copy()
    yaw = math.atan2(m[1, 0] - m[0, 1], m[0, 0] + m[1, 1])
    c, s = math.cos(yaw), math.sin(yaw)
    out[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    return out


def upright_icp(src: np.ndarray, src_n: np.ndarray, tgt: np.ndarray, tgt_n: np.ndarray, initial: np.ndarray, *,
                tree: cKDTree, max_distance: float, iterations: int = 30, tolerance: float = 1e-6) -> np.ndarray:
    """Point-to-plane ICP over translations and rotations about +z only (4 DoF), from
    ``initial`` (4 × 4, its tilt removed first): the pose of a part of an upright object on
    another upright object. Each step solves ``min Σ ((pᵢ − qᵢ)·nᵢ + ω (ẑ × pᵢ)·nᵢ + nᵢ·t)²``
    (``ω`` the yaw increment), pairs as in :func:`graspdens.multiview.icp.icp_point_to_plane`.
    Fewer than 4 pairs leave the pose as it is."""
    m = _yaw_only(np.asarray(initial, dtype=np.float64))
    min_cos = math.cos(_ICP_MAX_ANGLE)
    for _ in range(iterations):
        p = src @ m[:3, :3].T + m[:3, 3]
        n = src_n @ m[:3, :3].T
        dist, idx = tree.query(p, distance_upper_bound=max_distance)
        ok = np.isfinite(dist)
        ok[ok] &= np.einsum("ij,ij->i", n[ok], tgt_n[idx[ok]]) >= min_cos
        if ok.sum() < 4:
            break
        p, q, nq = p[ok], tgt[idx[ok]], tgt_n[idx[ok]]
        # (ẑ × p)·n = p_x n_y − p_y n_x
        a = np.column_stack([p[:, 0] * nq[:, 1] - p[:, 1] * nq[:, 0], nq])
        b = -np.einsum("ij,ij->i", p - q, nq)
        x = np.linalg.solve(a.T @ a + 1e-9 * len(a) * np.eye(4), a.T @ b)
        c, s = math.cos(x[0]), math.sin(x[0])
        step = np.eye(4)
        step[:3, :3] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
        step[:3, 3] = x[1:]
        m = step @ m
        if np.linalg.norm(x[1:]) + abs(x[0]) * np.abs(p).max() < tolerance:
            break
    return m


def refine_alignment(alignment: PartAlignment, visual_model: R3S2Density, *, top: int = 256,
                     max_distance: float = 0.01, iterations: int = 30, upright: bool = False,
                     fine_bandwidths: tuple[float, float] = DEFAULT_FINE_BANDWIDTHS,
                     n_correlation: int = 400, seed: int = 0) -> PartAlignment:
    """``alignment``'s ``top`` heaviest distinct poses refined by ICP onto ``visual_model`` and
    weighted ``∝ d̃_v^c`` at the fine kernels (module docstring); a :class:`PartAlignment` with
    ``refined=True`` whose mean weight is ``alignment``'s ``Z``. ``max_distance`` (m): ICP pairs
    farther apart are not used; ``n_correlation`` draws of ``p_v`` (one set, seeded) estimate
    ``d̃_v`` at every refined pose. Poses whose ``d̃_v`` reads 0 keep weight 0.
    """
    from ..multiview.icp import icp_point_to_plane

    if not isinstance(alignment, PartAlignment):
        raise TypeError(f"alignment must be a PartAlignment (from align_part), got {type(alignment).__name__}")
    model = check_visual_model(visual_model)
    top = check_count(top, "top", hi=100_000)
    max_distance = check_positive(max_distance, "max_distance (m)", hi=1.0)
    iterations = check_count(iterations, "iterations", hi=1000)
    n_corr = check_count(n_correlation, "n_correlation", hi=1_000_000)
    if not isinstance(upright, (bool, np.bool_)):
        raise TypeError(f"upright must be a bool, got {type(upright).__name__}")
    fine_t, fine_r = check_bandwidth_pair(fine_bandwidths, "fine_bandwidths")
    seed = check_seed(seed)

    lw = alignment.log_weights
    finite = np.flatnonzero(np.isfinite(lw))
    if len(finite) == 0:
        raise ValueError("alignment has no pose of positive weight to refine")
    heaviest = finite[np.argsort(-lw[finite], kind="stable")][:top]
    part = alignment.part
    src, src_n = part.visual.positions, part.visual.particles[:, 3:]
    tgt, tgt_n = model.positions, model.particles[:, 3:]
    tree = cKDTree(tgt)
    if upright:
        refined = [upright_icp(src, src_n, tgt, tgt_n, _matrix(alignment.poses[i]), tree=tree,
                               max_distance=max_distance, iterations=iterations) for i in heaviest]
    else:
        refined = [icp_point_to_plane(src, src_n, tgt, tgt_n, _matrix(alignment.poses[i]), max_distance=max_distance,
                                      max_angle=_ICP_MAX_ANGLE, iterations=iterations, tree=tree).matrix
                   for i in heaviest]
    poses = np.array([_pose(m) for m in refined])
    d = cross_correlation(part.visual.with_bandwidths(position_bandwidth=fine_t, orientation_bandwidth=fine_r),
                          model.with_bandwidths(position_bandwidth=fine_t, orientation_bandwidth=fine_r),
                          poses, n_samples=n_corr, seed=seed, normalized=True)
    c = alignment.c
    with np.errstate(divide="ignore"):
        log_target = np.where(d > 0, c * np.log(np.maximum(d, 1e-300)), -np.inf)
    if not np.isfinite(log_target).any():
        # No refined pose overlaps at the fine kernels: keep the heaviest poses, equal weights.
        log_target = np.zeros(len(poses))
    # log_weights = c ln d̃ − log_proposal must average Z: log_proposal = c ln d̃ − ln(N Z w̃ᵢ).
    m = log_target[np.isfinite(log_target)].max()
    w = np.exp(log_target - m)
    w_norm = w / w.sum()
    with np.errstate(divide="ignore"):
        log_q = np.where(w_norm > 0, log_target - (alignment.log_mass + np.log(len(poses) * np.maximum(w_norm, 1e-300))),
                         0.0)
    likelihood = np.where(np.isfinite(log_target), np.exp(log_target / c), 0.0)
    return PartAlignment(part, poses, likelihood, log_q, c, refined=True)
