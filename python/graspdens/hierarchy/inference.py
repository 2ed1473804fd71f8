"""Pose inference in a hierarchical model by max-product belief propagation on its tree.

Notation: ``x_k`` is the pose of part ``k`` in the scene (part frame → scene, ``(7,)``), ``ψ_{p→c}``
the relation density of child ``c``'s pose in parent ``p``'s frame (:mod:`.model`).

1. **Leaf evidence** ``φ_l(x)``: point-pair votes of the leaf's density alone
   (:func:`graspdens.pose.point_pair_hypotheses`, the flat search's hypothesis machinery) from
   ``anchors`` scene particles, each hypothesis weighted by its segment-coverage score
   (:func:`graspdens.pose.pose_verification`, the fraction of the leaf the scene explains); the
   ``per_part`` best after non-maximum suppression form a weighted particle set ``{(x_i, s_i)}``.
2. **Message** child → parent: the cross-correlation of the child's belief with the relation
   density (Section 2.3) — each particle moved into the parent's pose space,
   ``y_i = x_i ∘ r_i⁻¹`` with ``r_i ~ ψ_{p→c}`` — read as a max-product message
   ``m_{c→p}(y) = max_i s_i K(y, y_i)`` with the unnormalised kernel
   ``K = exp(−|Δt|²/2σ_t² − d(q, q')²/2σ_r²)`` (``d`` of Eq. 2.1), ``σ_t = 0.05`` diameter,
   ``σ_r = 0.15 rad``: a child's pose error tilts the parent by its lever arm, so messages are
   broader than the relations.
3. **Belief** of a parent, on the union of its incoming message particles (importance sampling
   from the messages' mixture): ``b_p(y) = Π_c (ε + m_{c→p}(y)) / (1 + ε)`` with a floor
   ``ε = 0.05`` — an occluded child (no evidence) scales every hypothesis alike instead of
   vetoing the object, which is what makes parts robust to occlusion. ``b_p`` lies in (0, 1].
4. **Top**: the root's belief is the object pose likelihood. Its ``per_part`` best particles —
   plus, with ``flat_evidence=True`` (default), the flat search's candidates (the one-part
   model's own evidence at the root: on the pose benchmark BP alone found 83 / 17 / 17 % of the
   moderate / hard / extreme scenes against the flat search's 100 / 100 / 50 %, with it
   100 / 100 / 50 %) — are polished by point-to-plane ICP of the full model (pairs within
   2.5 σ_t, then σ_t) and ranked by the full model's segment-coverage score ``V``
   (:func:`graspdens.pose.pose_verification`, the flat search's criterion, so that both are
   judged on one scale); the best one is the estimate (the likelihood's largest mode).
5. **Per-part beliefs**: the estimate is pushed down the tree (``x_k = X ∘ F_k``) and each part's
   *visibility* is the fraction of its primitives that a scene primitive explains at that pose
   (position within 1.5 σ_t, normal within 1.5 σ_r) — the flat verification's explanation test.
   A part is *visible* when that fraction is at least ``visible_threshold = 0.3``.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..conventions import compose_poses, invert_pose, matrix_from_quat, quat_multiply
from ..density import R3S2Density, _seed
from ..pose import PoseEstimate, estimate_pose, point_pair_hypotheses, pose_verification
from .model import HierarchicalModel

__all__ = ["HierarchicalPoseEstimate", "PartBelief", "estimate_pose_hierarchical"]

#: Floor ε of the belief product (weight of a child without evidence).
DEFAULT_FLOOR = 0.05
#: Message kernel widths: position (fraction of the model's diameter) and orientation (radians).
MESSAGE_POSITION_FRACTION = 0.05
MESSAGE_ORIENTATION_BANDWIDTH = 0.15
#: Fraction of a part's primitives explained above which the part is called visible.
VISIBLE_THRESHOLD = 0.3


@dataclass(frozen=True)
class PartBelief:
    """A part's pose in the scene (part frame → scene, ``(7,)``), its visibility (fraction of its
    primitives explained by the scene at that pose, in [0, 1]), ``visible`` (``visibility ≥
    0.3``), and its belief particles before the top-down pass: ``hypotheses`` ``(m, 7)`` with
    weights ``belief`` ``(m,)`` (leaves: evidence; inner parts: ``b_p``)."""

    index: int
    pose: NDArray[np.float64]
    visibility: float
    visible: bool
    hypotheses: NDArray[np.float64]
    belief: NDArray[np.float64]


@dataclass(frozen=True)
class HierarchicalPoseEstimate(PoseEstimate):
    """:class:`graspdens.pose.PoseEstimate` of a hierarchical model, with ``parts`` — one
    :class:`PartBelief` per part, indexed like ``model.parts``."""

    parts: tuple = field(default_factory=tuple)

    @property
    def visibility(self) -> NDArray[np.float64]:
        return np.array([p.visibility for p in self.parts])


# ----------------------------------------------------------------------------- pose algebra

def _kernel(y: NDArray[np.float64], x: NDArray[np.float64], st: float, sr: float) -> NDArray[np.float64]:
    """Unnormalised SE(3) kernel matrix ``(len(y), len(x))``."""
    dt2 = ((y[:, None, :3] - x[None, :, :3]) ** 2).sum(axis=2)
    c = np.clip(np.abs(y[:, 3:] @ x[:, 3:].T), 0.0, 1.0)
    dr = 2.0 * np.arccos(c)
    return np.exp(-dt2 / (2 * st * st) - dr * dr / (2 * sr * sr))


def _max_message(y, particles, weights, st, sr) -> NDArray[np.float64]:
    if len(particles) == 0:
        return np.zeros(len(y))
    return (_kernel(y, particles, st, sr) * weights[None]).max(axis=1)


def _suppress(poses, scores, k, st, sr):
    """The ``k`` best poses, greedily dropping those within one kernel width of a kept one."""
    order = np.argsort(-scores, kind="stable")
    kept = []
    for i in order:
        if len(kept) >= k:
            break
        if kept:
            kk = _kernel(poses[i:i + 1], poses[kept], st, sr)[0]
            if kk.max() > np.exp(-1.0):
                continue
        kept.append(i)
    kept = np.asarray(kept, dtype=np.int64)
    return poses[kept], scores[kept]


def _normalised(poses):
    q = poses[:, 3:]
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    q = np.where(q[:, :1] < 0, -q, q)
    return np.hstack([poses[:, :3], q])


# ----------------------------------------------------------------------------- ICP, explanation

class _SceneIndex:
    """Scene positions in a k-d tree with their normals (for ICP and explanation tests)."""

    def __init__(self, scene: R3S2Density):
        p = scene.particles
        self.points, self.normals = p[:, :3], p[:, 3:]
        self.tree = cKDTree(self.points)
        self.st, self.sr = scene.position_bandwidth, scene.orientation_bandwidth

    def explained(self, particles: NDArray[np.float64], pose: NDArray[np.float64]) -> NDArray[np.bool_]:
        """Which model particles ``(n, 6)``, moved by ``pose``, have a scene particle within
        1.5 σ_t whose (axial) normal is within 1.5 σ_r."""
        r = matrix_from_quat(pose[3:])
        p = particles[:, :3] @ r.T + pose[:3]
        n = particles[:, 3:] @ r.T
        d, j = self.tree.query(p, distance_upper_bound=1.5 * self.st)
        ok = np.isfinite(d)
        cos = np.zeros(len(p))
        cos[ok] = np.abs(np.einsum("ij,ij->i", n[ok], self.normals[j[ok]]))
        return ok & (cos >= np.cos(1.5 * self.sr))

    def icp(self, points: NDArray[np.float64], pose: NDArray[np.float64], radius: float, iterations: int):
        """Point-to-plane ICP (Gauss–Newton on ``Σ ((R p + t − s)·n_s)²``, pairs within ``radius``)."""
        x = pose.copy()
        for _ in range(iterations):
            r = matrix_from_quat(x[3:])
            p = points @ r.T + x[:3]
            d, j = self.tree.query(p, distance_upper_bound=radius)
            ok = np.isfinite(d)
            if ok.sum() < 6:
                break
            p, s, n = p[ok], self.points[j[ok]], self.normals[j[ok]]
            a = np.hstack([np.cross(p, n), n])
            b = -np.einsum("ij,ij->i", p - s, n)
            try:
                step = np.linalg.solve(a.T @ a + 1e-12 * np.eye(6), a.T @ b)
            except np.linalg.LinAlgError:
                break
            w, v = step[:3], step[3:]
            ang = np.linalg.norm(w)
            dq = np.array([1.0, 0, 0, 0]) if ang < 1e-15 else np.concatenate(
                [[np.cos(ang / 2)], np.sin(ang / 2) * w / ang])
            rd = matrix_from_quat(dq)
            x = np.concatenate([rd @ x[:3] + v, quat_multiply(dq, x[3:])])
            x[3:] /= np.linalg.norm(x[3:])
            if np.linalg.norm(v) < 1e-7 and ang < 1e-7:
                break
        return x


# ----------------------------------------------------------------------------- inference

def _leaf_evidence(model, k, scene, anchors, seed, per_part, st, sr):
    leaf = model.parts[k].density
    _, poses, _ = point_pair_hypotheses(leaf, scene, anchors, seed=seed)
    if len(poses) == 0:
        return np.zeros((0, 7)), np.zeros(0)
    poses = _normalised(poses)
    v = np.asarray(pose_verification(leaf, scene, poses), dtype=np.float64)
    return _suppress(poses, v, per_part, st, sr)


def _belief(y, messages, floor, st, sr):
    """``b(y) = Π_c (ε + m_c(y)) / (1 + ε)`` over a part's incoming messages."""
    b = np.ones(len(y))
    for m, w in messages:
        b *= (floor + _max_message(y, m, w, st, sr)) / (1.0 + floor)
    return b


def _message(particles, relation, seed):
    """Child particles moved into the parent's pose space through draws of the relation."""
    if len(particles) == 0:
        return particles
    r = relation.sample(len(particles), seed=seed)
    return _normalised(compose_poses(particles, invert_pose(r)))


def estimate_pose_hierarchical(model: HierarchicalModel, scene: R3S2Density, *, seed: int | None = None,
                               anchors: int = 150, per_part: int = 24, floor: float = DEFAULT_FLOOR,
                               flat_evidence: bool = True, icp_iterations: int = 10,
                               visible_threshold: float = VISIBLE_THRESHOLD,
                               **flat_settings) -> HierarchicalPoseEstimate:
    """Object pose of a :class:`HierarchicalModel` in ``scene`` by belief propagation (module
    docstring). ``anchors``: scene particles the leaf votes start from; ``per_part``: belief
    particles kept per part; ``floor``: ε; ``flat_evidence``: also give the root the flat search's
    candidates (``graspdens.estimate_pose(model.flat, scene, **flat_settings)``);
    ``visible_threshold``: visibility above which a part is visible; ``flat_settings`` (``chains``,
    ``method``, ``refine``, ``viewpoint``, …) are those of :func:`graspdens.estimate_pose` for the
    flat search, which runs only with ``flat_evidence`` or when no leaf found any hypothesis.
    Deterministic for a seed."""
    if not isinstance(model, HierarchicalModel):
        raise TypeError(f"model must be a HierarchicalModel, got {type(model).__name__}")
    if not isinstance(scene, R3S2Density):
        raise TypeError(f"scene must be an R3S2Density (a visual model), got {type(scene).__name__}")
    for name, v, lo, hi in (("anchors", anchors, 1, 100_000), ("per_part", per_part, 1, 10_000),
                            ("icp_iterations", icp_iterations, 0, 1000)):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an int, got {type(v).__name__}")
        if not lo <= v <= hi:
            raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v}")
    if not (isinstance(floor, (int, float, np.floating)) and 0.0 < floor <= 1.0):
        raise ValueError(f"floor must be a number in (0, 1], got {floor!r}")
    if not (isinstance(visible_threshold, (int, float, np.floating)) and 0.0 < visible_threshold < 1.0):
        raise ValueError(f"visible_threshold must be a number in (0, 1), got {visible_threshold!r}")
    t0 = time.perf_counter()
    s = _seed(seed)
    pts = model.flat.particles[:, :3]
    diameter = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    st, sr = MESSAGE_POSITION_FRACTION * diameter, MESSAGE_ORIENTATION_BANDWIDTH
    rng = np.random.default_rng(s)
    anchor_idx = np.sort(rng.choice(len(scene), size=min(int(anchors), len(scene)), replace=False))

    beliefs: dict[int, tuple[NDArray, NDArray]] = {}
    incoming: dict[int, list] = {}
    for part in model.parts:  # children before parents: an upward pass in index order
        k = part.index
        if part.is_leaf:
            beliefs[k] = _leaf_evidence(model, k, scene, anchor_idx, (s + 7919 * k) % 2**64, per_part, st, sr)
            continue
        messages = []
        for c in part.children:
            xs, ws = beliefs[c]
            messages.append((_message(xs, model.parts[c].relation, (s + 104729 * c) % 2**64), ws))
        cand = np.vstack([m for m, _ in messages])
        if len(cand) == 0:
            beliefs[k] = (np.zeros((0, 7)), np.zeros(0))
            continue
        incoming[k] = messages
        beliefs[k] = _suppress(cand, _belief(cand, messages, floor, st, sr), per_part, st, sr)

    root = model.root
    candidates, cand_belief = beliefs[root]
    flat_est = None
    if flat_evidence or len(candidates) == 0:
        flat_est = estimate_pose(model.flat, scene, seed=s, **flat_settings)
        extra = _normalised(np.asarray(flat_est.chains))
        candidates = np.vstack([candidates, extra]) if len(candidates) else extra
    index = _SceneIndex(scene)
    icp_pts = pts[:: max(1, len(pts) // 500)]
    polished = []
    for x in candidates:
        y = x
        if icp_iterations:
            y = index.icp(icp_pts, index.icp(icp_pts, x, 2.5 * index.st, icp_iterations), index.st, 2 * icp_iterations)
        polished.append(y)
    polished = _normalised(np.array(polished))
    both = np.vstack([candidates, polished])
    v = np.asarray(pose_verification(model.flat, scene, both), dtype=np.float64)
    # Ranked by V alone: on the extreme benchmark scenes re-weighting V by the root belief
    # b_root(y) changed no choice (the wrong modes are supported by a leaf as well).
    best = int(np.argmax(v))
    pose = both[best]

    # Top-down pass: the estimate's pose of every part, and what the scene says about it.
    flat_particles = model.flat.particles
    parts = []
    for part in model.parts:
        x_k = _normalised(compose_poses(pose, part.frame)[None])[0]
        seen = index.explained(flat_particles[part.particles], pose)
        vis = float(seen.mean())
        hx, hb = beliefs.get(part.index, (np.zeros((0, 7)), np.zeros(0)))
        parts.append(PartBelief(index=part.index, pose=x_k, visibility=vis, visible=vis >= visible_threshold,
                                hypotheses=hx, belief=hb))
    order = np.argsort(-v, kind="stable")
    settings = {"anchors": int(anchors), "per_part": int(per_part), "floor": float(floor),
                "flat_evidence": bool(flat_evidence), "icp_iterations": int(icp_iterations),
                "message_bandwidths": (st, sr), "saturation": 0.5, "verify": True, **flat_settings}
    return HierarchicalPoseEstimate(
        pose=pose, score=float(v[best]), chains=both[order], chain_scores=v[order],
        seconds=time.perf_counter() - t0, method="hierarchical", settings=settings,
        chain_verification=v[order], parts=tuple(parts))
