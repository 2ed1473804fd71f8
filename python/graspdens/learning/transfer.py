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
     a few millimetres, and ``d_v^c`` is sharp;
  3. every pose ``y_i`` is weighted by the proposal it was drawn from,
     ``w_i = d̂_v(y_i)^c / q_k(y_i)`` (``q₀ = (2/π) d̂_v``): each round is then an unbiased
     importance sample, and so is their union; ``(1/N) Σ w_i`` estimates ``Z = ∫ d_v^c``
     (:attr:`PartAlignment.log_mass`). (Weighting every pose by the mixture of all rounds'
     proposals — the balance heuristic — would be biased here: ``q_k`` is a kernel density
     centred on the earlier poses, so it is inflated at them by its own kernels.)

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
from .initial import check_count, check_positive, check_seed, check_visual_model
from .parts import Part

__all__ = ["DEFAULT_C", "NoAlignmentError", "PartAlignment", "align_part", "alignment_mixture",
           "part_pose_likelihood", "transfer_density"]

#: The thesis' trade-off between robust prediction and generalisation (Section 5.3.2).
DEFAULT_C = 5.0
#: ``∫_{SE(3)} d_v`` for normalised densities: the density of the proposals is ``d_v / (π/2)``.
_CORRELATION_MASS = math.pi / 2
_MAX_SAMPLES = 1_000_000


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
    """

    part: Part
    poses: NDArray[np.float64]
    likelihood: NDArray[np.float64]
    log_proposal: NDArray[np.float64]
    c: float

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


def _refinement_kernel(poses, log_w, position_bandwidth: float, orientation_bandwidth: float) -> SE3Density:
    keep = np.isfinite(log_w)
    w = np.exp(log_w[keep] - log_w[keep].max())
    return SE3Density(poses[keep], w, position_bandwidth=position_bandwidth,
                      orientation_bandwidth=orientation_bandwidth)


def align_part(part: Part, visual_model: R3S2Density, *, c: float = DEFAULT_C, n_proposals: int = 1000,
               refine_rounds: int = 2, n_refine: int = 500, n_correlation: int = 200,
               refine_bandwidth: tuple[float, float] | None = None, seed: int = 0) -> PartAlignment:
    """Importance sample of the poses of ``part`` in ``visual_model`` with target ``d_v^c``
    (module docstring, steps 1–3); seeded.

    ``refine_bandwidth`` ``(σ_t m, σ_r rad)`` of round 1 (default: twice the visual model's σ_t
    and 0.2 rad), halved each later round. ``NoAlignmentError`` if every ``d̂_v`` is zero.
    """
    _check_part(part)
    check_visual_model(visual_model)
    c = _check_c(c)
    n0 = check_count(n_proposals, "n_proposals", hi=_MAX_SAMPLES)
    rounds = check_count(refine_rounds, "refine_rounds", lo=0, hi=20)
    n1 = check_count(n_refine, "n_refine", hi=_MAX_SAMPLES)
    n_corr = check_count(n_correlation, "n_correlation", hi=_MAX_SAMPLES)
    if refine_bandwidth is None:
        sigma_t, sigma_r = 2 * visual_model.position_bandwidth, 0.2
    else:
        try:
            sigma_t, sigma_r = refine_bandwidth
        except (TypeError, ValueError):
            raise TypeError(f"refine_bandwidth must be a pair (σ_t m, σ_r rad), got {refine_bandwidth!r}") from None
        sigma_t = check_positive(sigma_t, "refine_bandwidth[0] (σ_t, m)", hi=1e3)
        sigma_r = check_positive(sigma_r, "refine_bandwidth[1] (σ_r, rad)", hi=math.pi)
    seeds = _seeds(seed, 0, 2 + rounds)
    corr_seed = seeds[0] % 2**63  # one set of p_v draws for every pose: comparable d̂_v

    def likelihood(p):
        return part_pose_likelihood(part, visual_model, p, n_correlation=n_corr, seed=corr_seed)

    poses = sample_cross_correlation(part.visual, visual_model, n0, seed=seeds[1])
    d = likelihood(poses)
    log_q = _log_correlation_proposal(d)
    for k in range(rounds):
        log_w = _log_weights(d, log_q, c)
        if not np.isfinite(log_w).any():
            break
        q = _refinement_kernel(poses, log_w, sigma_t / 2**k, max(sigma_r / 2**k, 1e-3))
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
