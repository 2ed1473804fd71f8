"""Importance weights across rounds of exploration: the balance heuristic (SPEC §10).

Rounds ``k = 1..R`` draw ``n_k`` grasps from normalised proposals ``q_k``. The trials together are
a sample of the mixture ``q̄(x) = Σ_k (n_k/N) q_k(x)``, ``N = Σ_k n_k`` (Veach & Guibas' balance
heuristic), so for any function ``f``

    ∫ f(x) dx ≈ (1/N) Σ_i f(x_i) / q̄(x_i)                                   (unbiased)

wherever some proposal has support. With ``f`` the success indicator, the successes weighted
``w(x) = 1/q̄(x)`` form an importance sample of the (unnormalised) success likelihood
``P(success | x)`` over the region the proposals explored: the learned grasp density.

Everything is kept in the log domain: proposal densities span hundreds of orders of magnitude
between the centre of a 2 mm kernel and its tails.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..density import SE3Density

__all__ = ["log_mixture", "balance_log_weights", "log_proposal_density", "success_integral",
           "truncate_log_weights"]

#: Kd-tree cutoff (in position bandwidths) for proposal densities: kernels whose exponent is below
#: −cutoff²/2 = −18 are dropped, an absolute error below 2e^{-18} ≈ 3e-8 of a kernel's peak — far
#: below any density a drawn grasp has under its own proposal (see :func:`log_proposal_density`).
PROPOSAL_CUTOFF = 6.0


def log_proposal_density(proposal: SE3Density, poses: ArrayLike) -> NDArray[np.float64]:
    """``ln q(x)`` of the **normalised** proposal at ``poses`` ``(m, 7)`` (−inf where it vanishes).

    Evaluated with the kd-tree at cutoff :data:`PROPOSAL_CUTOFF`: exact to a relative 1e-6 at
    every pose whose density is above 3e-2 of a kernel's peak times its weight, which is where a
    pose drawn from that kernel lies with probability ≈ 1 − 1e-6.
    """
    q = proposal.with_bandwidths(cutoff=max(PROPOSAL_CUTOFF, proposal.cutoff))
    with np.errstate(divide="ignore"):
        return np.log(q.evaluate(poses, normalized=True, method="kdtree"))


def log_mixture(log_q: ArrayLike, counts: ArrayLike) -> NDArray[np.float64]:
    """``ln q̄(x) = ln Σ_k (n_k/N) q_k(x)`` from ``log_q`` ``(K, m)`` (row k: ``ln q_k`` at the m
    poses) and the round sizes ``counts`` ``(K,)``."""
    lq = np.asarray(log_q, dtype=np.float64)
    n = np.asarray(counts, dtype=np.float64)
    if lq.ndim != 2 or n.shape != (lq.shape[0],):
        raise ValueError(f"log_q must be (K, m) and counts (K,), got {lq.shape} and {n.shape}")
    if np.any(n < 0) or n.sum() <= 0:
        raise ValueError(f"round sizes must be >= 0 with a positive total, got {n.tolist()}")
    with np.errstate(divide="ignore"):
        terms = lq + np.log(n / n.sum())[:, None]
    top = np.max(terms, axis=0)
    finite = np.isfinite(top)
    out = np.full(lq.shape[1], -np.inf)
    out[finite] = top[finite] + np.log(np.sum(np.exp(terms[:, finite] - top[finite]), axis=0))
    return out


def balance_log_weights(log_q: ArrayLike, counts: ArrayLike) -> NDArray[np.float64]:
    """Balance-heuristic log weights ``ln w(x) = −ln q̄(x)`` of poses (one column of ``log_q``
    each); a pose that no proposal could have drawn is an error (it was not drawn from them)."""
    lm = log_mixture(log_q, counts)
    if not np.all(np.isfinite(lm)):
        bad = int(np.flatnonzero(~np.isfinite(lm))[0])
        raise ValueError(f"pose {bad} has zero density under every proposal: were the poses drawn from them?")
    return -lm


def success_integral(log_q: ArrayLike, counts: ArrayLike, success: ArrayLike) -> tuple[float, float]:
    """Unbiased estimate of ``∫ P(success | x) dx`` (measure: R³ × S³, sphere area 2π²) from all
    trials, with its standard error: ``(1/N) Σ_i s_i / q̄(x_i)``.

    ``log_q`` ``(K, N)`` holds every trial's log density under every proposal (failures too).
    """
    s = np.asarray(success, dtype=bool)
    lq = np.asarray(log_q, dtype=np.float64)
    if s.shape != (lq.shape[1],):
        raise ValueError(f"success must have shape ({lq.shape[1]},), got {s.shape}")
    n = s.size
    terms = np.zeros(n)
    if s.any():
        terms[s] = np.exp(balance_log_weights(lq[:, s], counts))
    return float(terms.mean()), float(terms.std(ddof=1) / np.sqrt(n)) if n > 1 else float("inf")


def truncate_log_weights(log_w: ArrayLike) -> NDArray[np.float64]:
    """Truncated importance weights (Ionides, 2008): ``w ← min(w, √m · mean(w))``, in logs.

    Balance weights of grasps drawn from kernels a few millimetres wide span many orders of
    magnitude: untruncated, the learned mug density after 10 000 trials had an effective sample
    size of 3 of its 4 907 particles. Capping at ``√m`` times the mean bounds each weight's share
    by ``1/√m`` (so the effective size is at least of order ``√m``) at a bias that vanishes as
    ``m`` grows. The learned density uses truncated weights; unbiased estimates (the success
    integral, the tests of the balance heuristic) use the raw ones.
    """
    lw = np.asarray(log_w, dtype=np.float64)
    if lw.size == 0:
        return lw.copy()
    top = lw.max()
    log_mean = top + np.log(np.mean(np.exp(lw - top)))
    return np.minimum(lw, log_mean + 0.5 * np.log(lw.size))
