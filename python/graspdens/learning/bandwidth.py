"""Bandwidths of a learned grasp density chosen from the data: weighted held-out likelihood.

The learned density is a kernel density of the successful grasps ``x_i`` with importance weights
``w_i`` (balance heuristic, :mod:`.weights`); it estimates ``p(x) ∝ P(success | x)``. For a
candidate pair of bandwidths ``h = (σ_t, σ_r)`` the successes are split into ``F`` folds (a seeded
permutation); the density built from the other folds, ``p̂_h^{(−f)}``, scores the held-out ones:

    L(h) = Σ_f Σ_{i ∈ f} w̃_i ln p̂_h^{(−f)}(x_i),     w̃ = w / Σ w

— an estimate of the cross-entropy ``∫ p ln p̂_h`` up to a constant, since the weighted successes
are a sample of ``p``. The chosen ``h`` maximises ``L`` over a log-spaced grid (both axes), so a
kernel is as narrow as the success region and the number of successes support, and no wider:
narrow kernels where successes are dense (the learned density then draws inside the success
set), wide ones while they are few.

``p̂`` is evaluated exactly (linear sum, no truncation: a truncated kernel's error bound grows
as the kernel narrows, and flooring at it would favour narrow kernels). To bound the cost, at most
:data:`MAX_SELECTION_POINTS` successes, drawn uniformly at random and keeping their weights (an
unbiased subsample of the weighted sum), take part; a held-out value that underflows counts as
``ln 1e-300``.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..density import SE3Density

__all__ = ["BandwidthChoice", "select_bandwidths", "select_bandwidths_by_success", "POSITION_GRID",
           "ORIENTATION_GRID"]

#: Candidate σ_t (m): 0.75 mm – 24 mm, log-spaced by √2. A Barrett grasp tolerates a millimetre
#: of error along its approach on a thin rim, centimetres along a handle; the grid spans both.
POSITION_GRID = tuple(float(x) for x in np.geomspace(0.00075, 0.024, 11))
#: Candidate σ_r (rad): 0.0075 – 0.6 rad (0.4°–34°), log-spaced by √2 (a flush palm tolerates
#: about 0.01 rad of tilt, a side grasp of a handle tenths of a radian).
ORIENTATION_GRID = tuple(float(x) for x in np.geomspace(0.0075, 0.6, 13))
#: Fewer successes than this: no selection, the fallback bandwidths are kept.
MIN_SUCCESSES = 10
FOLDS = 5
#: At most this many successes enter the selection (cost ∝ its square per candidate).
MAX_SELECTION_POINTS = 1500
_LOG_FLOOR = np.log(1e-300)


@dataclass(frozen=True)
class BandwidthChoice:
    """The selected ``(σ_t, σ_r)`` and the held-out log-likelihood of every candidate.

    ``scores[i, j]`` is ``L`` at ``(position_grid[i], orientation_grid[j])`` (nats per unit weight);
    ``selected`` is False when there were too few successes and ``fallback`` was used.
    """

    position_bandwidth: float
    orientation_bandwidth: float
    selected: bool
    position_grid: tuple = ()
    orientation_grid: tuple = ()
    scores: NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 0)))

    def to_dict(self) -> dict:
        return {"position_bandwidth": self.position_bandwidth,
                "orientation_bandwidth": self.orientation_bandwidth, "selected": self.selected,
                "position_grid": list(self.position_grid), "orientation_grid": list(self.orientation_grid),
                "heldout_loglik": np.where(np.isfinite(self.scores), self.scores, None).tolist()}


def _heldout_loglik(x: NDArray, w: NDArray, folds: NDArray, st: float, sr: float) -> float:
    total = 0.0
    for f in range(folds.max() + 1):
        test, train = folds == f, folds != f
        d = SE3Density(x[train], w[train], position_bandwidth=st, orientation_bandwidth=sr)
        v = d.evaluate(x[test], normalized=True, method="linear")
        with np.errstate(divide="ignore"):
            total += float(np.sum(w[test] * np.maximum(np.log(v), _LOG_FLOOR)))
    return total


def select_bandwidths(poses: ArrayLike, log_weights: ArrayLike, *,
                      fallback: tuple[float, float],
                      position_grid: tuple = POSITION_GRID, orientation_grid: tuple = ORIENTATION_GRID,
                      folds: int = FOLDS, seed: int = 0) -> BandwidthChoice:
    """Bandwidths maximising the weighted ``folds``-fold held-out log-likelihood (module doc).

    ``poses`` ``(m, 7)`` are the successes, ``log_weights`` ``(m,)`` their log importance weights.
    With fewer than :data:`MIN_SUCCESSES` successes the ``fallback`` ``(σ_t, σ_r)`` is returned.
    Deterministic for ``seed`` (the fold assignment).
    """
    x = np.asarray(poses, dtype=np.float64)
    lw = np.asarray(log_weights, dtype=np.float64)
    if x.ndim != 2 or x.shape[1] != 7 or lw.shape != (len(x),):
        raise ValueError(f"poses must be (m, 7) and log_weights (m,), got {x.shape} and {lw.shape}")
    if not np.all(np.isfinite(lw)):
        raise ValueError("log_weights must be finite")
    if isinstance(folds, bool) or not isinstance(folds, (int, np.integer)) or folds < 2:
        raise ValueError(f"folds must be an int >= 2, got {folds!r}")
    grids = [tuple(float(g) for g in grid) for grid in (position_grid, orientation_grid)]
    for name, grid in zip(("position_grid", "orientation_grid"), grids):
        if not grid or not all(np.isfinite(g) and g > 0 for g in grid):
            raise ValueError(f"{name} must be a non-empty sequence of positive bandwidths, got {grid}")
    if len(x) < max(MIN_SUCCESSES, folds):
        return BandwidthChoice(float(fallback[0]), float(fallback[1]), False)
    rng = np.random.default_rng([seed, 0xBA4D])
    if len(x) > MAX_SELECTION_POINTS:
        keep = np.sort(rng.choice(len(x), MAX_SELECTION_POINTS, replace=False))
        x, lw = x[keep], lw[keep]
    w = np.exp(lw - lw.max())
    w /= w.sum()
    assign = np.empty(len(x), dtype=np.int64)
    assign[rng.permutation(len(x))] = np.arange(len(x)) % folds
    scores = np.array([[_heldout_loglik(x, w, assign, st, sr) for sr in grids[1]] for st in grids[0]])
    i, j = np.unravel_index(int(np.argmax(scores)), scores.shape)
    return BandwidthChoice(grids[0][i], grids[1][j], True, grids[0], grids[1], scores)


#: Trials entering the success-based selection: every success up to this many, failures up to
#: twice as many (each subsampled uniformly, its weight divided by its inclusion probability).
MAX_SELECTION_SUCCESSES = 1500
MAX_SELECTION_FAILURES = 3000
#: The criterion is the predicted success rate minus this many standard errors.
CONFIDENCE_Z = 1.0
#: A learned density's bandwidths may grow by at most this factor per round (trust region).
MAX_GROWTH = 2.0


def _subsample(rng, ok: NDArray[np.bool_]) -> tuple[NDArray[np.int64], NDArray[np.float64]]:
    """Indices kept and their inverse inclusion probabilities (successes and failures apart)."""
    keep, inv = [], []
    for mask, cap in ((ok, MAX_SELECTION_SUCCESSES), (~ok, MAX_SELECTION_FAILURES)):
        idx = np.flatnonzero(mask)
        if len(idx) > cap:
            inv.append(np.full(cap, len(idx) / cap))
            idx = np.sort(rng.choice(idx, cap, replace=False))
        else:
            inv.append(np.ones(len(idx)))
        keep.append(idx)
    order = np.argsort(np.concatenate(keep), kind="stable")
    return np.concatenate(keep)[order], np.concatenate(inv)[order]


def select_bandwidths_by_success(poses: ArrayLike, success: ArrayLike, log_mixture: ArrayLike, *,
                                 log_weights: ArrayLike | None = None, fallback: tuple[float, float],
                                 position_grid: tuple = POSITION_GRID,
                                 orientation_grid: tuple = ORIENTATION_GRID,
                                 folds: int = FOLDS, seed: int = 0,
                                 max_growth: float = MAX_GROWTH) -> BandwidthChoice:
    """Bandwidths under which the learned density's own draws would succeed most often.

    All trials so far — failures too — are an importance sample of the explored region with
    weights ``ω_j = 1/q̄(x_j)``. For candidate ``h`` and each of ``folds`` folds, the learned
    density ``p̂_h`` built from the other folds' successes (balance weights) predicts the success
    rate of its own draws from the held-out trials:

        S(h) = Σ_j p̂_h(x_j) ω_j s_j / Σ_j p̂_h(x_j) ω_j      (a self-normalised IS estimate)

    with delta-method standard error ``SE(h)``; ``log_weights`` ``(n,)`` are the learned
    density's log weights of the successes (default ``−log_mixture``: raw balance weights; the
    entries of failures are ignored). ``ω`` is **not** truncated here: the trials with large
    ``ω`` are the lone ones in sparsely explored regions, mostly failures, and capping them made
    wide kernels look safe (measured: a goblet density chose σ_t = 12 mm and its draws
    succeeded 5 %, down from 82 %).

    Trust region: candidates are limited to at most ``max_growth`` times ``fallback`` (the
    current proposal's bandwidths) on each axis. Trials only inform ``S(h)`` where the
    proposals put them; a density much wider than every proposal so far puts mass where no
    trial has been, and its estimate there is extrapolation. Narrowing is never limited. The chosen ``h`` maximises ``S − z·SE``
    (:data:`CONFIDENCE_Z`), so a kernel narrow enough to keep its mass on the success set wins,
    but not one so narrow that only a handful of held-out trials support its estimate. Kernels
    too wide put mass inside the object or out of reach and lose; this is what the held-out
    likelihood of successes alone (:func:`select_bandwidths`) cannot see.
    ``scores[i, j]`` holds ``S − z·SE`` (−inf where not evaluated: the search is a coordinate
    ascent over the grid). Deterministic for ``seed``.
    """
    x = np.asarray(poses, dtype=np.float64)
    ok = np.asarray(success, dtype=bool)
    lm = np.asarray(log_mixture, dtype=np.float64)
    ldw = -lm if log_weights is None else np.asarray(log_weights, dtype=np.float64)
    if ldw.shape != lm.shape:
        raise ValueError(f"log_weights must have shape {lm.shape}, got {ldw.shape}")
    if x.ndim != 2 or x.shape[1] != 7 or ok.shape != (len(x),) or lm.shape != (len(x),):
        raise ValueError(f"poses (n, 7), success (n,) and log_mixture (n,) expected, got "
                         f"{x.shape}, {ok.shape}, {lm.shape}")
    if not np.all(np.isfinite(lm)):
        raise ValueError("log_mixture must be finite (every trial was drawn from a proposal)")
    if not (isinstance(max_growth, (int, float)) and max_growth >= 1):
        raise ValueError(f"max_growth must be a number >= 1, got {max_growth!r}")
    grids = [tuple(float(g) for g in grid if g <= max_growth * fb * (1 + 1e-9)) or (float(min(grid)),)
             for grid, fb in ((position_grid, fallback[0]), (orientation_grid, fallback[1]))]
    if int(ok.sum()) < max(MIN_SUCCESSES, folds):
        return BandwidthChoice(float(fallback[0]), float(fallback[1]), False)
    rng = np.random.default_rng([seed, 0x5CC5])
    keep, inv = _subsample(rng, ok)
    x, ok, lm, ldw = x[keep], ok[keep], lm[keep], ldw[keep]
    log_omega = -lm + np.log(inv)
    omega = np.exp(log_omega - log_omega.max())
    fold = np.empty(len(x), dtype=np.int64)
    fold[rng.permutation(len(x))] = np.arange(len(x)) % folds
    scores = np.full((len(grids[0]), len(grids[1])), np.nan)     # nan: not evaluated

    def score(i: int, j: int) -> float:
        if np.isnan(scores[i, j]):
            a = np.zeros(len(x))
            for f in range(folds):
                train = (fold != f) & ok
                test = fold == f
                if not train.any():
                    continue
                # The learned density's own weights on its successes (the subsampling factor
                # applies to the IS sum, not to them).
                w = np.exp(ldw[train] - np.max(ldw[train]))
                d = SE3Density(x[train], w, position_bandwidth=grids[0][i], orientation_bandwidth=grids[1][j])
                a[test] = d.evaluate(x[test], normalized=True, method="kdtree") * omega[test]
            total = a.sum()
            if total <= 0:
                scores[i, j] = -np.inf
            else:
                s_hat = float(np.sum(a * ok) / total)
                se = float(np.sqrt(np.sum(a ** 2 * (ok - s_hat) ** 2)) / total)
                scores[i, j] = s_hat - CONFIDENCE_Z * se
        return float(scores[i, j])

    # Coordinate ascent over the grid from the cell nearest the fallback (the current
    # proposal's bandwidths): about a quarter of the grid's cost. It may stop at a local
    # maximum of S − z·SE; the full grid is 143 density builds per fold.
    i = int(np.argmin(np.abs(np.log(np.array(grids[0]) / fallback[0]))))
    j = int(np.argmin(np.abs(np.log(np.array(grids[1]) / fallback[1]))))
    for _ in range(6):
        i_new = max(range(len(grids[0])), key=lambda a: score(a, j))
        j_new = max(range(len(grids[1])), key=lambda b: score(i_new, b))
        if (i_new, j_new) == (i, j):
            break
        i, j = i_new, j_new
    scores = np.where(np.isnan(scores), -np.inf, scores)
    if not np.any(np.isfinite(scores)):
        return BandwidthChoice(float(fallback[0]), float(fallback[1]), False)
    i, j = np.unravel_index(int(np.argmax(scores)), scores.shape)
    return BandwidthChoice(grids[0][i], grids[1][j], True, grids[0], grids[1], scores)
