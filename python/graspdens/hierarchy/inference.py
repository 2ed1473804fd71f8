"""Pose inference in a hierarchical model by max-product belief propagation on its tree.

Notation: ``x_k`` is the pose of part ``k`` in the scene (part frame → scene, ``(7,)``), ``ψ_{p→c}``
the relation density of child ``c``'s pose in parent ``p``'s frame (:mod:`.model`), ``X`` the
object pose, ``F_k`` part ``k``'s frame in the object.

0. **Anchors**: ``anchors`` scene particles drawn among those of smooth scene segments no larger
   than the model (the verification's segments; a bigger smooth surface — table, wall — cannot
   be the object), which is where a leaf's votes can be right.
1. **Leaf evidence** ``φ_l(x)``: point-pair votes of the leaf's density alone
   (:func:`graspdens.pose.point_pair_hypotheses`, the flat search's hypothesis machinery) from
   the anchors, screened by the segment coverage of a thinned leaf (120 particles), then scored
   ``s = V_leaf(x) − 1.0 · F(x ∘ F_l⁻¹)``: the leaf's segment coverage
   (:func:`graspdens.pose.pose_verification`, the fraction of the leaf the scene explains) less
   the fraction ``F`` of the whole model (thinned to 200 particles) that the *object pose the
   hypothesis implies* puts in space the sensor saw empty (:class:`.visibility.RangeView`; only
   with a ``viewpoint``). A leaf fits many clutter surfaces; the object it implies there mostly
   floats in front of something the sensor saw. The ``per_part`` best after non-maximum
   suppression form a weighted particle set ``{(x_i, s_i)}``.
2. **Message** child → parent: the cross-correlation of the child's belief with the relation
   density (Section 2.3) — each particle moved into the parent's pose space,
   ``y_i = x_i ∘ r_i⁻¹`` with ``r_i ~ ψ_{p→c}`` — read as a max-product message
   ``m_{c→p}(y) = max_i w_i K(y, y_i)`` with the unnormalised kernel
   ``K = exp(−|Δt|²/2σ_t² − d(q, q')²/2σ_r²)`` (``d`` of Eq. 2.1), ``σ_t = 0.05`` diameter,
   ``σ_r = 0.15 rad``: a child's pose error tilts the parent by its lever arm, so messages are
   broader than the relations.
3. **Belief** of a parent, on the union of its incoming message particles (importance sampling
   from the messages' mixture), in the log domain:
   ``log b_p(y) = Σ_c max(log m_{c→p}(y), L_c log f)`` with leaf weights
   ``w = (ε + s)/(1 + ε)``, ``f = ε/(1 + ε)``, ``ε = 0.05`` and ``L_c`` the leaves below ``c``.
   The floor ``f^{L_c}`` is what a subtree contributes where none of its leaves has evidence:
   an occluded child scales every hypothesis alike instead of vetoing the object, and a
   hypothesis seen by one leaf weighs the same whatever that leaf's depth in the tree (a floor
   ``ε`` added at every level instead made deep leaves lose to shallow ones: on the extreme
   benchmark scenes the right pose, voted by a leaf three levels down, was dropped at the root).
4. **Top**: the root's belief is the object pose likelihood. Its ``polish`` best particles are
   polished by point-to-plane ICP of the full model (pairs within 2.5 σ_t, then σ_t); with
   ``flat_evidence=True`` (default) the flat search's candidates (already polished) join them —
   the one-part model's own evidence at the root. Every candidate gets the full model's segment
   coverage ``V`` (the flat search's criterion); with a ``viewpoint`` they are ranked by
   ``V − λ K`` (``λ = contradiction_weight = 0.25``, chosen on 32 extreme benchmark scenes:
   ``docs/hierarchy.md``), ``K`` the fraction of the model
   that the view predicts visible at the pose (facing the sensor unhidden by the model itself,
   not behind a scene return) but that the scene does not explain: a pose is judged on what
   the sensor should have seen of it, which is fair to a heavily occluded object and not to a
   pose laid over clutter. The best one is the estimate (the likelihood's largest mode).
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
from .visibility import RangeView

__all__ = ["HierarchicalPoseEstimate", "PartBelief", "estimate_pose_hierarchical"]

#: Floor ε of the belief product (weight of a child without evidence).
DEFAULT_FLOOR = 0.05
#: Message kernel widths: position (fraction of the model's diameter) and orientation (radians).
MESSAGE_POSITION_FRACTION = 0.05
MESSAGE_ORIENTATION_BANDWIDTH = 0.15
#: Fraction of a part's primitives explained above which the part is called visible.
VISIBLE_THRESHOLD = 0.3
#: Fewest scene particles in object-sized segments for the anchors to be restricted to them.
MIN_ELIGIBLE_ANCHORS = 200
#: Particles of the thinned leaf that screens the leaf's votes before the full verification.
SCREEN_POINTS = 120
#: Penalty per unit of free-space fraction of the object pose a leaf hypothesis implies.
FREE_SPACE_WEIGHT = 1.0
#: Particles of the thinned model whose free-space fraction judges the leaf hypotheses.
FREE_SPACE_POINTS = 200
#: Model particles (evenly spread) on which the final ranking's contradiction fraction K is counted.
VISIBILITY_POINTS = 1000
#: Model particles (evenly spread) of the ICP polishing BP's root candidates.
ICP_POINTS = 300


@dataclass(frozen=True)
class PartBelief:
    """A part's pose in the scene (part frame → scene, ``(7,)``), its visibility (fraction of its
    primitives explained by the scene at that pose, in [0, 1]), ``visible`` (``visibility ≥
    0.3``), and its belief particles before the top-down pass: ``hypotheses`` ``(m, 7)`` with
    weights ``belief`` ``(m,)`` (leaves: the evidence ``s``; inner parts: ``b_p`` relative to the
    part's best particle, in (0, 1])."""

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


# ----------------------------------------------------------------------------- ranking

def _view(scene: R3S2Density, viewpoint) -> RangeView | None:
    """The scene's range view from ``viewpoint`` (``None`` without one)."""
    if viewpoint is None:
        return None
    return RangeView(scene.particles[:, :3], viewpoint, scene.position_bandwidth)


def _visibility_scores(flat, view, index, poses, coverage, weight):
    """``V − λ K`` per pose: the segment coverage ``V`` less ``λ`` times the fraction ``K`` of
    the model (thinned to :data:`VISIBILITY_POINTS`) that the view predicts visible at the pose
    (self-visible, not behind a return) but that the scene does not explain.

    Since ``V − λK ≤ V``, poses are visited by decreasing ``V`` and the visit stops at the first
    whose ``V`` is below the best score found: the best pose is exact, and the poses not visited
    keep the lower bound ``V − λ`` (``K ≤ 1``)."""
    particles = _thinned(flat, VISIBILITY_POINTS).particles
    pts = particles[:, :3]
    out = np.asarray(coverage, dtype=np.float64) - weight
    best = -np.inf
    for i in np.argsort(-np.asarray(coverage), kind="stable"):
        if coverage[i] < best:
            break
        x = poses[i]
        moved = pts @ matrix_from_quat(x[3:]).T + x[:3]
        unexplained = view.predicted_visible(moved) & ~index.explained(particles, x)
        out[i] = coverage[i] - weight * float(unexplained.mean())
        best = max(best, out[i])
    return out


# ----------------------------------------------------------------------------- inference

def _leaf_evidence(leaf, screen, frame, scene, anchors, seed, per_part, st, sr, view=None, object_points=None):
    """A leaf's weighted pose particles: point-pair votes from ``anchors``, screened by the
    coverage of an evenly thinned copy of the leaf (``screen``), the best ``4 × per_part``
    verified with the whole leaf, then non-maximum suppression. With a ``view``, each score is
    lowered by :data:`FREE_SPACE_WEIGHT` times the fraction of ``object_points`` (the model,
    thinned, object frame) that the object pose the hypothesis implies (``x ∘ F_leaf⁻¹``) puts in
    space the sensor saw empty: a leaf fits many clutter surfaces, the whole object at the
    implied pose mostly does not."""
    _, poses, _ = point_pair_hypotheses(leaf, scene, anchors, seed=seed)
    if len(poses) == 0:
        return np.zeros((0, 7)), np.zeros(0)
    poses = _normalised(poses)
    if len(poses) > 4 * per_part:
        v0 = np.asarray(pose_verification(screen, scene, poses), dtype=np.float64)
        keep = np.argsort(-v0, kind="stable")[:8 * per_part]
        poses, v0 = poses[keep], v0[keep]
    free = np.zeros(len(poses))
    if view is not None:
        to_object = np.repeat(invert_pose(frame)[None], len(poses), axis=0)
        free = view.free_fraction(object_points, compose_poses(poses, to_object))
    if len(poses) > 4 * per_part:
        keep = np.argsort(-(v0 - FREE_SPACE_WEIGHT * free), kind="stable")[:4 * per_part]
        poses, free = poses[keep], free[keep]
    v = np.asarray(pose_verification(leaf, scene, poses), dtype=np.float64) - FREE_SPACE_WEIGHT * free
    return _suppress(poses, np.maximum(v, 0.0), per_part, st, sr)


def _thinned(d: R3S2Density, n: int) -> R3S2Density:
    """Every ``⌈|d| / n⌉``-th particle of ``d`` (the same density when it has at most ``n``)."""
    step = -(-len(d) // n)
    if step <= 1:
        return d
    p = d.particles[::step]
    return R3S2Density(p, position_bandwidth=d.position_bandwidth, orientation_bandwidth=d.orientation_bandwidth,
                       kernel=d.kernel, cutoff=d.cutoff)


def _anchors(model, scene, count, rng):
    """``count`` scene particles the leaf votes start from, drawn among those of smooth segments
    no larger than the model (a bigger smooth surface — the table, a wall — cannot be the
    object, the core's rule for its own anchors); all particles when fewer than
    :data:`MIN_ELIGIBLE_ANCHORS` qualify."""
    identity = np.array([[0.0, 0, 0, 1, 0, 0, 0]])
    _, labels = pose_verification(model.flat, scene, identity, return_segments=True)
    size = np.bincount(labels)[labels]
    eligible = np.flatnonzero(size <= len(model.flat))
    if len(eligible) < min(MIN_ELIGIBLE_ANCHORS, len(scene)):
        eligible = np.arange(len(scene))
    return np.sort(rng.choice(eligible, size=min(int(count), len(eligible)), replace=False))


def _log_belief(y, messages, log_floor, st, sr):
    """``log b(y) = Σ_c max(log m_c(y), L_c log f)`` over a part's incoming messages, each
    ``(particles, log weights, L_c)``: ``log m_c(y) = max_i (log w_i + log K(y, y_i))`` and the
    floor ``f^{L_c}``, ``f = ε / (1 + ε)``, is what a child's subtree of ``L_c`` leaves
    contributes where none of them has evidence — the same for every hypothesis, so an occluded
    child rescales the belief instead of vetoing it, and a hypothesis supported by one leaf
    weighs the same whatever the depth of that leaf."""
    out = np.zeros(len(y))
    for particles, log_w, n_leaves in messages:
        floor = n_leaves * log_floor
        if len(particles):
            k = _kernel(y, particles, st, sr)
            with np.errstate(divide="ignore"):
                term = (np.log(k) + log_w[None]).max(axis=1)
            out += np.maximum(term, floor)
        else:
            out += floor
    return out


def _message(particles, relation, seed):
    """Child particles moved into the parent's pose space through draws of the relation."""
    if len(particles) == 0:
        return particles
    r = relation.sample(len(particles), seed=seed)
    return _normalised(compose_poses(particles, invert_pose(r)))


def estimate_pose_hierarchical(model: HierarchicalModel, scene: R3S2Density, *, seed: int | None = None,
                               anchors: int = 250, per_part: int = 24, floor: float = DEFAULT_FLOOR,
                               flat_evidence: bool = True, icp_iterations: int = 10,
                               visible_threshold: float = VISIBLE_THRESHOLD, ranking: str = "visibility",
                               contradiction_weight: float = 0.25, polish: int = 8,
                               **flat_settings) -> HierarchicalPoseEstimate:
    """Object pose of a :class:`HierarchicalModel` in ``scene`` by belief propagation (module
    docstring). ``anchors``: scene particles the leaf votes start from; ``per_part``: belief
    particles kept per part; ``floor``: ε; ``polish``: root particles ICP-polished;
    ``flat_evidence``: also give the root the flat search's candidates
    (``graspdens.estimate_pose(model.flat, scene, **flat_settings)``); ``ranking``:
    ``"visibility"`` (``V − λK`` with ``λ = contradiction_weight``) or ``"coverage"`` (``V``
    alone); ``visible_threshold``: visibility above which a part is visible; ``flat_settings``
    (``chains``, ``method``, ``refine``, ``viewpoint``, …) are those of
    :func:`graspdens.estimate_pose` for the flat search, which runs only with ``flat_evidence`` or
    when no leaf found any hypothesis. The ``viewpoint`` (sensor position, scene frame) also
    enables the free-space and visibility terms of steps 1 and 4; without it leaf hypotheses are
    scored by ``V_leaf`` and candidates by ``V``. Deterministic for a seed."""
    if not isinstance(model, HierarchicalModel):
        raise TypeError(f"model must be a HierarchicalModel, got {type(model).__name__}")
    if not isinstance(scene, R3S2Density):
        raise TypeError(f"scene must be an R3S2Density (a visual model), got {type(scene).__name__}")
    for name, v, lo, hi in (("anchors", anchors, 1, 100_000), ("per_part", per_part, 1, 10_000),
                            ("polish", polish, 0, 10_000),
                            ("icp_iterations", icp_iterations, 0, 1000)):
        if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
            raise TypeError(f"{name} must be an int, got {type(v).__name__}")
        if not lo <= v <= hi:
            raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v}")
    if ranking not in ("visibility", "coverage"):
        raise ValueError(f"ranking must be 'visibility' or 'coverage', got {ranking!r}")
    if not (isinstance(contradiction_weight, (int, float, np.floating)) and np.isfinite(contradiction_weight)
            and contradiction_weight >= 0):
        raise ValueError(f"contradiction_weight must be a finite number >= 0, got {contradiction_weight!r}")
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
    anchor_idx = _anchors(model, scene, anchors, rng)

    stages: dict[str, float] = {}
    view = _view(scene, flat_settings.get("viewpoint"))
    free_pts = _thinned(model.flat, FREE_SPACE_POINTS).particles[:, :3]
    beliefs: dict[int, tuple[NDArray, NDArray]] = {}  # reported particles and weights
    log_weights: dict[int, NDArray] = {}  # the particles' log weights in the upward pass
    leaf_count: dict[int, int] = {}
    log_floor = float(np.log(floor / (1.0 + floor)))
    for part in model.parts:  # children before parents: an upward pass in index order
        k = part.index
        if part.is_leaf:
            leaf = part.density
            beliefs[k] = _leaf_evidence(leaf, _thinned(leaf, SCREEN_POINTS), part.frame, scene, anchor_idx,
                                        (s + 7919 * k) % 2**64, per_part, st, sr, view, free_pts)
            log_weights[k] = np.log((floor + beliefs[k][1]) / (1.0 + floor))
            leaf_count[k] = 1
            continue
        leaf_count[k] = sum(leaf_count[c] for c in part.children)
        messages = [(_message(beliefs[c][0], model.parts[c].relation, (s + 104729 * c) % 2**64),
                     log_weights[c], leaf_count[c]) for c in part.children]
        cand = np.vstack([m for m, _, _ in messages])
        if len(cand) == 0:
            beliefs[k], log_weights[k] = (np.zeros((0, 7)), np.zeros(0)), np.zeros(0)
            continue
        kept, log_b = _suppress(cand, _log_belief(cand, messages, log_floor, st, sr), per_part, st, sr)
        log_weights[k] = log_b
        beliefs[k] = (kept, np.exp(log_b - log_b.max()))

    stages["upward"] = time.perf_counter() - t0
    root = model.root
    candidates = beliefs[root][0][:polish]  # BP's best root particles, best first
    index = _SceneIndex(scene)
    icp_pts = pts[:: max(1, len(pts) // ICP_POINTS)]
    polished = []
    for x in candidates:  # polished here; the flat search polishes its own candidates
        y = x
        if icp_iterations:
            y = index.icp(icp_pts, index.icp(icp_pts, x, 2.5 * index.st, icp_iterations), index.st, 2 * icp_iterations)
        polished.append(y)
    both = np.vstack([candidates, _normalised(np.array(polished))]) if len(candidates) else np.zeros((0, 7))
    stages["polish"] = time.perf_counter() - t0 - stages["upward"]
    flat_est = None
    if flat_evidence or len(both) == 0:
        flat_est = estimate_pose(model.flat, scene, seed=s, **flat_settings)
        both = np.vstack([both, _normalised(np.asarray(flat_est.chains))])
        stages["flat"] = flat_est.seconds
    t1 = time.perf_counter()
    v = np.asarray(pose_verification(model.flat, scene, both), dtype=np.float64)
    score = v
    if view is not None and ranking == "visibility":
        score = _visibility_scores(model.flat, view, index, both, v, contradiction_weight)
    best = int(np.argmax(score))
    pose = both[best]
    stages["ranking"] = time.perf_counter() - t1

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
    order = np.argsort(-score, kind="stable")
    settings = {"anchors": int(anchors), "per_part": int(per_part), "floor": float(floor), "polish": int(polish),
                "ranking": ranking, "contradiction_weight": float(contradiction_weight),
                "flat_evidence": bool(flat_evidence), "icp_iterations": int(icp_iterations),
                "message_bandwidths": (st, sr), "saturation": 0.5, "verify": True, **flat_settings}
    return HierarchicalPoseEstimate(
        pose=pose, score=float(v[best]), chains=both[order], chain_scores=score[order],
        seconds=time.perf_counter() - t0, method="hierarchical", settings=settings,
        chain_verification=v[order], stage_seconds=stages, parts=tuple(parts))
