"""Initial grasp densities from teacher demonstrations (SPEC §5), bandwidths chosen from the data.

A demonstration density is the kernel density of the demonstrated hand poses ``xᵢ`` (hand →
object frame, ``(n, 7)``, metres, scalar-first quaternions). Its bandwidths ``(σ_t, σ_r)`` are,
unless given, the maximisers of the **leave-one-out log-likelihood** over a grid:

    L(σ_t, σ_r) = Σᵢ log Σ_{j≠i} w̃ⱼ K(xᵢ; xⱼ),   w̃ⱼ = wⱼ / Σ_{k≠i} wₖ,

with ``K`` the normalised SE(3) kernel of :class:`~graspdens.SE3Density`:
``log K = log Z(σ_t, κ) − |tᵢ − tⱼ|²/(2σ_t²) + κ(|qᵢ·qⱼ| − 1)``, ``κ = 1/(1 − cos(σ_r/2))``
and ``log Z`` the density's :attr:`log_normalizer`. Leaving each demonstration out of its own
estimate stops the likelihood from rewarding σ → 0; a data-driven choice that works on SE(3)
without a Euclidean covariance (Scott's rule would need one for the rotations, and ignores
multi-modality — demonstrations are typically a few clusters). Grid: σ_t geometric in
[0.5 mm, 10 cm] (25 values), σ_r geometric in [0.005, 1.5] rad (20 values); a maximiser on the
grid's edge is returned as is (the edge value is then a bound, not an optimum).
Demonstrations that repeat a pose exactly drive the choice to the grid's smallest values.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..density import SE3Density
from ..grasp.simulator import validate_poses
from .initial import check_positive

__all__ = ["POSITION_GRID", "ORIENTATION_GRID", "MAX_DEMONSTRATIONS", "demonstration_density",
           "loo_bandwidths"]

#: Candidate position bandwidths σ_t (m) and orientation bandwidths σ_r (rad).
POSITION_GRID = np.geomspace(0.0005, 0.1, 25)
ORIENTATION_GRID = np.geomspace(0.005, 1.5, 20)
#: Largest demonstration set whose bandwidths are selected (pairwise terms: n² per grid cell).
MAX_DEMONSTRATIONS = 2000


def _check_weights(weights, n: int) -> NDArray[np.float64]:
    if weights is None:
        return np.full(n, 1.0 / n)
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError("weights must be an array of numbers") from None
    if w.shape != (n,):
        raise ValueError(f"weights must have shape ({n},), got {w.shape}")
    if not np.all(np.isfinite(w)) or np.any(w < 0) or not w.sum() > 0:
        raise ValueError("weights must be finite, >= 0 and not all zero")
    return w / w.sum()


def _log_normalizer(st: float, sr: float) -> tuple[float, float]:
    """(log Z, κ) of the normalised SE(3) kernel at bandwidths (σ_t, σ_r), from the library."""
    d = SE3Density(np.array([[0.0, 0, 0, 1, 0, 0, 0]]), position_bandwidth=st, orientation_bandwidth=sr)
    return d.log_normalizer, d.kappa


def loo_bandwidths(poses: ArrayLike, weights: ArrayLike | None = None, *,
                   position_grid: ArrayLike = POSITION_GRID,
                   orientation_grid: ArrayLike = ORIENTATION_GRID) -> tuple[float, float, NDArray[np.float64]]:
    """Bandwidths ``(σ_t, σ_r)`` maximising the leave-one-out log-likelihood (module doc) of
    ``poses`` ``(n, 7)``, ``n ≥ 2``; also returns the table ``L`` ``(len(position_grid),
    len(orientation_grid))`` (nats, summed over demonstrations, weighted by ``n·wᵢ``)."""
    x = validate_poses(poses)
    n = len(x)
    if n < 2:
        raise ValueError(f"choosing bandwidths from demonstrations needs at least 2 poses, got {n}")
    if n > MAX_DEMONSTRATIONS:
        raise ValueError(f"at most {MAX_DEMONSTRATIONS} demonstrations for bandwidth selection, got {n}; "
                         "pass position_bandwidth and orientation_bandwidth explicitly")
    w = _check_weights(weights, n)
    grids = []
    for name, g, hi in (("position_grid", position_grid, math.inf), ("orientation_grid", orientation_grid, math.pi)):
        a = np.atleast_1d(np.asarray(g, dtype=np.float64))
        if a.ndim != 1 or a.size == 0:
            raise ValueError(f"{name} must be a non-empty 1-D array")
        for v in a:
            check_positive(v, name, hi=hi)
        grids.append(a)
    st_grid, sr_grid = grids
    d2 = np.sum((x[:, None, :3] - x[None, :, :3]) ** 2, axis=-1)
    cos_dist = np.minimum(np.abs(x[:, 3:] @ x[:, 3:].T), 1.0) - 1.0  # |qᵢ·qⱼ| − 1 ∈ [−1, 0]
    off = ~np.eye(n, dtype=bool)
    # log w̃ⱼ: the others' weights renormalised for each left-out i (row).
    log_w = np.where(off, np.log(np.maximum(w, 1e-300))[None, :] - np.log1p(-np.minimum(w, 1 - 1e-16))[:, None],
                     -np.inf)
    row_weight = n * w  # each demonstration's term counts with its weight
    table = np.empty((len(st_grid), len(sr_grid)))
    for b, sr in enumerate(sr_grid):
        for a, st in enumerate(st_grid):
            log_z, kappa = _log_normalizer(float(st), float(sr))
            log_k = log_z - d2 / (2 * st * st) + kappa * cos_dist + log_w
            top = log_k.max(axis=1)
            lse = top + np.log(np.exp(log_k - top[:, None]).sum(axis=1))
            table[a, b] = float(np.dot(row_weight, lse))
    a, b = np.unravel_index(int(np.argmax(table)), table.shape)
    return float(st_grid[a]), float(sr_grid[b]), table


def demonstration_density(poses: ArrayLike, weights: ArrayLike | None = None, *,
                          position_bandwidth: float | None = None,
                          orientation_bandwidth: float | None = None) -> SE3Density:
    """Grasp density from teacher demonstrations ``(n, 7)``: their kernel density, with each
    bandwidth left ``None`` chosen by leave-one-out likelihood (:func:`loo_bandwidths`; when
    one is given, only the other is searched)."""
    x = validate_poses(poses)
    w = _check_weights(weights, len(x))
    st = None if position_bandwidth is None else check_positive(position_bandwidth, "position_bandwidth")
    sr = None if orientation_bandwidth is None else check_positive(orientation_bandwidth, "orientation_bandwidth",
                                                                   hi=math.pi)
    if st is None or sr is None:
        st, sr, _ = loo_bandwidths(x, w, position_grid=POSITION_GRID if st is None else [st],
                                   orientation_grid=ORIENTATION_GRID if sr is None else [sr])
    return SE3Density(x, w, position_bandwidth=st, orientation_bandwidth=sr)
