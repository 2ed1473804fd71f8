"""A part's grasps moved onto an object by visual alignment (thesis Eq. 5.2, 5.4, 5.7; SPEC §7).

* Eq. 5.2 — the part's pose likelihood in an object, the cross-correlation
  ``d_v(x) = ∫ p_v(y − x) o_v(y) dy = E_{z~p_v}[o_v(x ∘ z)]`` (:func:`part_pose_likelihood`),
  estimated with ``n_correlation`` draws of ``p_v`` and ``o_v`` *normalised*, so that
  ``∫_{SE(3)} d_v = π/2`` for every part (SE(3) measured as R³ × S³, S³ of area 2π²; the
  ``π/2 = 2π²/4π`` is the ratio of the sphere areas) and parts are comparable in Eq. 5.7.
* Eq. 5.4 — ``h(x) = (1/Z) ∫ d_v(y)^c p_g(x − y) dy``: a mixture of ``p_g`` moved by poses ``y``
  weighted ``d_v(y)^c``. It is sampled by importance sampling (:func:`align_part`):

  1. *proposals* ``y ~ q₀`` from :func:`graspdens.sample_cross_correlation` ``(p_v, o_v)`` — the
     motion taking a draw of ``p_v`` onto a draw of ``o_v``, random spin about the normal. Its
     density is exactly ``q₀(y) = (2/π) d_v(y)``, so each proposal's weight
     ``d_v^c / q₀ ∝ d_v^{c−1}``;
  2. ``refine_rounds`` rounds of *refinement* (population Monte Carlo): ``n_refine`` poses from
     a kernel density ``q_k`` centred on the weighted poses so far (bandwidths ``refine_bandwidth``
     in round 1, halved each round) — random proposals rarely align a small part to better than
     a few millimetres, and ``d_v^c`` is sharp. Round 1's kernels also sit, with mass
     ``hypothesis_share`` (½), on point-pair-vote pose hypotheses (:func:`pose_hypotheses`, the
     fast pose search's votes, weighted ∝ ``d̂_v^c`` at them): random alignments of a small part
     almost never land in the basin of its best pose (a 46 mm blob part: best ``d̂_v`` 430–960
     against 9 500 at the identity), the votes do at once. The hypotheses only centre kernels:
     ``q₁`` is still one normalised kernel density, known at every pose it draws;
  3. every pose ``y_i`` is weighted by the proposal it was drawn from,
     ``w_i = d̂_v(y_i)^c / q_k(y_i)`` (``q₀ = (2/π) d̂_v``): each round is then an unbiased
     importance sample, and so is their union; ``(1/N) Σ w_i`` estimates ``Z = ∫ d_v^c``
     (:attr:`PartAlignment.log_mass`). (Weighting every pose by the mixture of all rounds'
     proposals — the balance heuristic — would be biased here: ``q_k`` is built on the earlier
     poses, so at each of them it holds that pose's own kernel, a term no independent draw
     would meet; each earlier pose's weight is divided by a density inflated at it — measured
     ``Z`` 90× too small. Per-round weights are unbiased because each round's draws are
     independent given everything ``q_k`` was built from — the hypotheses included.)

  Then the density ``h`` (:func:`transfer_density`): ``n_particles`` poses ``y`` chosen by
  systematic resampling of the weights, each composed with a particle ``g`` of ``p_g`` chosen ∝
  its weight; ``h``'s particles are ``y ∘ g`` with ``p_g``'s bandwidths. Kernels are invariant
  under left composition, so this is an unbiased particle version of the mixture without any
  extra smoothing.
* Eq. 5.7 — several parts: the same samples, each part's poses weighted ``w_i / N_p``, so a part's
  share of ``h`` is its ``Z_p = ∫ d_v^c``, its visual resemblance with the object
  (:func:`graspdens.learning.generalize.generalized_density`).

Limits of the estimator (docs/generalization.md): ``d̂_v`` is a Monte Carlo estimate, and its
power ``c`` is biased upwards by ≈ ``c(c−1)/2 · var/d²`` (relative) — the same for every pose
with the same relative error; ``c ≥ 1`` (``c < 1`` would give proposals of low ``d_v`` unbounded
weights: the thesis' ``c = 0``, "random grasps", is an improper uniform density on SE(3)).
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..conventions import compose_poses
from ..correlation import cross_correlation, sample_cross_correlation
from ..density import R3S2Density, SE3Density
from .initial import check_bandwidth_pair, check_count, check_positive, check_seed, check_visual_model
from .parts import Part

__all__ = ["ALIGNMENT_VERSION", "DEFAULT_C", "NoAlignmentError", "PartAlignment", "align_part", "alignment_mixture",
           "part_pose_likelihood", "pose_hypotheses", "transfer_density"]

#: The thesis' trade-off between robust prediction and generalisation (Section 5.3.2).
DEFAULT_C = 5.0
#: Version of the alignment sampler's draws: part scores cached by the experiment are keyed by
#: it (2: point-pair hypotheses centre the first refinement round).
ALIGNMENT_VERSION = 2
#: ``∫_{SE(3)} d_v`` for normalised densities: the density of the proposals is ``d_v / (π/2)``.
_CORRELATION_MASS = math.pi / 2
_MAX_SAMPLES = 1_000_000
#: Most part particles that vote pose hypotheses (a weighted random subset of larger parts).
_MAX_VOTING_PARTICLES = 500


class NoAlignmentError(ValueError):
    """No pose sampled put the part's visual model on the object's (every ``d̂_v`` is zero)."""


def _check_part(part: object) -> Part:
    if not isinstance(part, Part):
        raise TypeError(f"part must be a graspdens.learning.parts.Part, got {type(part).__name__}")
    return part


def _check_c(c: object) -> float:
    c = check_positive(c, "c", hi=1e3)
    if c < 1:
        raise ValueError(f"c must be >= 1 (c < 1 gives unbounded importance weights; c = 0 is an "
                         f"improper uniform density), got {c}")
    return c


def _seeds(seed: int, key: int, n: int) -> list[int]:
    """``n`` 64-bit seeds derived from ``(seed, key)``: independent streams, one per role."""
    state = np.random.SeedSequence([check_seed(seed), key]).generate_state(n, dtype=np.uint64)
    return [int(s) for s in state]


def part_pose_likelihood(part: Part, visual_model: R3S2Density, poses: ArrayLike, *,
                         n_correlation: int = 200, seed: int = 0) -> NDArray[np.float64]:
    """``d_v(x; p_v, o_v)`` (Eq. 5.2) at each of ``poses`` ``(m, 7)`` (part frame → object frame),
    from ``n_correlation`` draws of ``p_v`` shared by all poses, ``o_v`` normalised."""
    _check_part(part)
    check_visual_model(visual_model)
    n = check_count(n_correlation, "n_correlation", hi=_MAX_SAMPLES)
    return cross_correlation(part.visual, visual_model, poses, n_samples=n, seed=check_seed(seed),
                             normalized=True)


@dataclass(frozen=True)
class PartAlignment:
    """Weighted poses of a part in an object: the importance sample of Eq. 5.4.

    ``poses`` ``(N, 7)`` part → object, ``likelihood`` ``d̂_v`` at them (Eq. 5.2), ``log_proposal``
    ``ln q_k(yᵢ)`` (the density, normalised on R³ × S³, of the round's proposal that drew ``yᵢ``), ``c``.
    ``refined``: the poses are ICP-refined modes weighted at fine kernels
    (:func:`graspdens.learning.refine.refine_alignment`; ``likelihood`` is then ``d̃_v`` at those
    kernels and ``log_proposal`` scales the weights to average the importance sample's ``Z``).
    """

    part: Part
    poses: NDArray[np.float64]
    likelihood: NDArray[np.float64]
    log_proposal: NDArray[np.float64]
    c: float
    refined: bool = False

    @property
    def log_weights(self) -> NDArray[np.float64]:
        """``ln(d̂_v^c / q)`` (``−inf`` where ``d̂_v = 0``), unnormalised."""
        return _log_weights(self.likelihood, self.log_proposal, self.c)

    @property
    def weights(self) -> NDArray[np.float64]:
        """Normalised importance weights (sum 1)."""
        lw = self.log_weights
        w = np.exp(lw - lw.max())
        return w / w.sum()

    @property
    def ess(self) -> float:
        """Effective sample size ``(Σw)²/Σw²`` of the weights."""
        w = self.weights
        return float(1.0 / np.sum(w * w))

    @property
    def log_mass(self) -> float:
        """``ln Z``, ``Z = ∫ d_v^c`` over SE(3) (R³ × S³), estimated by ``(1/N) Σ wᵢ``."""
        lw = self.log_weights
        m = lw.max()
        return float(m + np.log(np.mean(np.exp(lw - m))))

    @property
    def best_pose(self) -> NDArray[np.float64]:
        """The sampled pose of largest ``d̂_v``: the part's maximum-likelihood pose in the object."""
        return self.poses[int(np.argmax(self.likelihood))].copy()


def _log_weights(d: NDArray[np.float64], log_q: NDArray[np.float64], c: float) -> NDArray[np.float64]:
    with np.errstate(divide="ignore", invalid="ignore"):
        # A proposal density that underflowed to 0 at its own draw cannot weight it: dropped.
        return np.where((d > 0) & np.isfinite(log_q), c * np.log(d) - log_q, -np.inf)


def _log_correlation_proposal(d: NDArray[np.float64]) -> NDArray[np.float64]:
    """``ln q₀(y) = ln(d_v(y) / (π/2))``: the density of :func:`sample_cross_correlation`."""
    with np.errstate(divide="ignore"):
        return np.log(d) - math.log(_CORRELATION_MASS)


def _refinement_kernel(poses, log_w, position_bandwidth: float, orientation_bandwidth: float,
                       hypotheses=None, hypothesis_log_w=None, hypothesis_share: float = 0.0) -> SE3Density | None:
    """The kernel density ``q_k`` of a refinement round: kernels (``σ_t``, ``σ_r``) at the weighted
    poses so far, of mass ``1 − s``, and at the pose hypotheses, of mass ``s = hypothesis_share``
    (each component ∝ its own weights; all the mass on the one that has any positive weight
    when the other has none). One normalised :class:`SE3Density`, so ``q_k`` is known at every
    pose it draws, whatever data its centres and their weights were computed from. ``None`` if
    no centre has a positive weight."""
    parts = [(poses, log_w, 1.0 - hypothesis_share)]
    if hypotheses is not None and hypothesis_share > 0:
        parts.append((hypotheses, hypothesis_log_w, hypothesis_share))
    parts = [(x[np.isfinite(lw)], lw[np.isfinite(lw)], m) for x, lw, m in parts if np.isfinite(lw).any()]
    if not parts:
        return None
    total = sum(m for _, _, m in parts)
    lm = np.concatenate([lw - _logsumexp(lw) + math.log(m / total) for _, lw, m in parts])
    return SE3Density(np.concatenate([x for x, _, _ in parts]), np.exp(lm - lm.max()),
                      position_bandwidth=position_bandwidth, orientation_bandwidth=orientation_bandwidth)


def _logsumexp(x: NDArray[np.float64]) -> float:
    m = x.max()
    return float(m + np.log(np.sum(np.exp(x - m))))


def pose_hypotheses(part: Part, visual_model: R3S2Density, *, n_anchors: int = 64,
                    seed: int = 0) -> NDArray[np.float64]:
    """Point-pair-vote poses ``(k, 7)`` (part → object) of ``part`` in ``visual_model``
    (:func:`graspdens.pose.point_pair_hypotheses`, the fast pose search's votes): up to three
    per anchor, ``n_anchors`` object particles drawn without replacement (seeded). Empty
    ``(0, 7)`` when ``n_anchors = 0`` or a model is too small to vote (fewer than
    :data:`graspdens.pose.MIN_MODEL_PARTICLES` particles at distinct positions)."""
    from ..pose import MIN_MODEL_PARTICLES, point_pair_hypotheses

    _check_part(part)
    check_visual_model(visual_model)
    n = check_count(n_anchors, "n_anchors", lo=0, hi=_MAX_SAMPLES)
    empty = np.empty((0, 7))
    if n == 0:
        return empty
    for d in (part.visual, visual_model):
        if len(d) < MIN_MODEL_PARTICLES or not np.ptp(d.positions, axis=0).any():
            return empty
    rng = np.random.default_rng(check_seed(seed))
    anchors = np.sort(rng.choice(len(visual_model), size=min(n, len(visual_model)), replace=False))
    model = part.visual
    if len(model) > _MAX_VOTING_PARTICLES:
        # The votes' cost grows with the part's size, their quality saturates long before
        # (hypotheses are only kernel centres): a weighted subset without replacement.
        keep = np.sort(rng.choice(len(model), size=_MAX_VOTING_PARTICLES, replace=False,
                                     p=model.weights / model.weights.sum()))
        model = R3S2Density(model.particles[keep], position_bandwidth=model.position_bandwidth,
                            orientation_bandwidth=model.orientation_bandwidth)
    _, poses, _ = point_pair_hypotheses(model, visual_model, anchors, seed=check_seed(seed))
    poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
    return poses[np.all(np.isfinite(poses), axis=1)]


def align_part(part: Part, visual_model: R3S2Density, *, c: float = DEFAULT_C, n_proposals: int = 1000,
               refine_rounds: int = 2, n_refine: int = 500, n_correlation: int = 200,
               refine_bandwidth: tuple[float, float] | None = None, n_anchors: int = 64,
               hypothesis_share: float = 0.5, seed: int = 0) -> PartAlignment:
    """Importance sample of the poses of ``part`` in ``visual_model`` with target ``d_v^c``
    (module docstring, steps 1–3); seeded.

    ``refine_bandwidth`` ``(σ_t m, σ_r rad)`` of round 1 (default: twice the visual model's σ_t
    and 0.2 rad), halved each later round. ``n_anchors`` object particles vote point-pair pose
    hypotheses (:func:`pose_hypotheses`; 0 = none) that take ``hypothesis_share`` of the first
    refinement round's kernel mass, weighted ∝ ``d̂_v^c`` at them; they only centre kernels
    and are never weighted poses themselves. ``NoAlignmentError`` if every ``d̂_v`` is zero.
    """
    _check_part(part)
    check_visual_model(visual_model)
    c = _check_c(c)
    n0 = check_count(n_proposals, "n_proposals", hi=_MAX_SAMPLES)
    rounds = check_count(refine_rounds, "refine_rounds", lo=0, hi=20)
    n1 = check_count(n_refine, "n_refine", hi=_MAX_SAMPLES)
    n_corr = check_count(n_correlation, "n_correlation", hi=_MAX_SAMPLES)
    n_anchors = check_count(n_anchors, "n_anchors", lo=0, hi=_MAX_SAMPLES)
    share = float(hypothesis_share) if isinstance(hypothesis_share, (int, float, np.floating, np.integer)) \
        and not isinstance(hypothesis_share, bool) else None
    if share is None or not 0.0 <= share < 1.0:
        raise ValueError(f"hypothesis_share must be a number in [0, 1) (the cross-correlation poses keep "
                         f"the rest of the kernel mass), got {hypothesis_share!r}")
    if refine_bandwidth is None:
        sigma_t, sigma_r = 2 * visual_model.position_bandwidth, 0.2
    else:
        sigma_t, sigma_r = check_bandwidth_pair(refine_bandwidth, "refine_bandwidth", hi_t=1e3)
    seeds = _seeds(seed, 0, 2 + rounds)
    corr_seed = seeds[0] % 2**63  # one set of p_v draws for every pose: comparable d̂_v

    def likelihood(p):
        return part_pose_likelihood(part, visual_model, p, n_correlation=n_corr, seed=corr_seed)

    poses = sample_cross_correlation(part.visual, visual_model, n0, seed=seeds[1])
    d = likelihood(poses)
    log_q = _log_correlation_proposal(d)
    hyp, hyp_log_w = None, None
    if rounds > 0 and share > 0 and n_anchors > 0:
        # A separate stream (key 2): adding hypotheses leaves the other draws' seeds unchanged.
        hyp = pose_hypotheses(part, visual_model, n_anchors=n_anchors, seed=_seeds(seed, 2, 1)[0] % 2**63)
        with np.errstate(divide="ignore"):
            hyp_log_w = c * np.log(likelihood(hyp)) if len(hyp) else np.empty(0)
    for k in range(rounds):
        # Hypotheses centre round 1 only; later rounds refine around its weighted draws.
        q = _refinement_kernel(poses, _log_weights(d, log_q, c), sigma_t / 2**k, max(sigma_r / 2**k, 1e-3),
                               hyp if k == 0 else None, hyp_log_w, share)
        if q is None:
            break
        new = q.sample(n1, seed=seeds[2 + k])
        with np.errstate(divide="ignore"):
            # Exact at its own draws (a truncated kd-tree sum could read 0 there).
            log_q_new = np.log(q.evaluate(new, normalized=True, method="linear"))
        poses = np.concatenate([poses, new])
        d = np.concatenate([d, likelihood(new)])
        log_q = np.concatenate([log_q, log_q_new])
    if not np.any(d > 0):
        raise NoAlignmentError(f"no sampled pose of the part (from {part.source!r}, {len(part.visual)} visual "
                               f"particles) overlaps the visual model: every d_v estimate is 0; raise "
                               f"n_proposals or n_correlation")
    return PartAlignment(part, poses, d, log_q, c)


def alignment_mixture(alignments: Sequence[PartAlignment], *, n_particles: int = 2000,
                      seed: int = 0) -> SE3Density:
    """The density ``h`` of Eq. 5.4 (one alignment) or Eq. 5.7 (several): ``n_particles``
    particles ``y ∘ g`` — ``y`` by systematic resampling of every alignment's poses weighted
    ``wᵢ / N_p`` (so part ``p`` gets the share ``Z_p / Σ Z``), ``g`` a particle of that part's
    ``p_g`` drawn ∝ its weight — with ``p_g``'s bandwidths, uniform weights, hand → object."""
    als = list(alignments)
    if not als:
        raise ValueError("alignments is empty: h needs at least one aligned part")
    for a in als:
        if not isinstance(a, PartAlignment):
            raise TypeError(f"alignments must be PartAlignment instances, got {type(a).__name__}")
    g0 = als[0].part.grasp
    for a in als[1:]:
        g = a.part.grasp
        if (g.position_bandwidth, g.orientation_bandwidth, g.kernel) != (g0.position_bandwidth,
                                                                        g0.orientation_bandwidth, g0.kernel):
            raise ValueError("the parts' grasp densities have different bandwidths or kernels: h of Eq. 5.7 is "
                             "one kernel density; give the parts common bandwidths (with_bandwidths)")
    m = check_count(n_particles, "n_particles", hi=_MAX_SAMPLES)
    log_w = np.concatenate([a.log_weights - np.log(len(a.poses)) for a in als])
    if not np.isfinite(log_w).any():
        raise NoAlignmentError("every importance weight is zero")
    w = np.exp(log_w - log_w.max())
    w /= w.sum()
    owner = np.concatenate([np.full(len(a.poses), i) for i, a in enumerate(als)])
    poses = np.concatenate([a.poses for a in als])
    rng = np.random.default_rng(_seeds(seed, 1, 1)[0])
    # Systematic resampling (Douc et al. 2005): one uniform offset, m evenly spaced points.
    cdf = np.cumsum(w)
    cdf[-1] = 1.0
    chosen = np.searchsorted(cdf, (rng.uniform() + np.arange(m)) / m, side="right")
    out = np.empty((m, 7))
    for i, a in enumerate(als):
        rows = np.flatnonzero(owner[chosen] == i)
        if len(rows) == 0:
            continue
        g = a.part.grasp
        j = rng.choice(len(g), size=len(rows), p=g.weights)
        out[rows] = compose_poses(poses[chosen[rows]], g.particles[j])
    out[:, 3:] /= np.linalg.norm(out[:, 3:], axis=1, keepdims=True)
    return SE3Density(out, position_bandwidth=g0.position_bandwidth, orientation_bandwidth=g0.orientation_bandwidth,
                      kernel=g0.kernel, cutoff=g0.cutoff)


def transfer_density(part: Part, visual_model: R3S2Density, *, c: float = DEFAULT_C, n_particles: int = 2000,
                     seed: int = 0, **alignment_options) -> SE3Density:
    """``h(x; p_v, p_g, o_v)`` of Eq. 5.4: ``part``'s grasps on the object of ``visual_model``, a
    normalised :class:`~graspdens.SE3Density` hand → object. ``alignment_options`` go to
    :func:`align_part`. Equal to ``generalized_density([part], visual_model, k=1, ...)``."""
    from .generalize import generalized_density

    return generalized_density([part], visual_model, k=1, c=c, n=n_particles, seed=seed, **alignment_options)
