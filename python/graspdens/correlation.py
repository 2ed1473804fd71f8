"""Monte Carlo cross-correlation of densities (thesis Section 2.3.2, Eq. 2.24–2.25).

``c(x) = ∫ f(y) g(t_x(y)) dy ≈ (1/n) Σ_ℓ g(t_x(y_ℓ))``, ``y_ℓ ~ f``: how well ``f`` moved by the
rigid motion ``x`` overlaps ``g``. The same ``n`` draws serve every pose of one call.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .density import R3S2Density, SE3Density, _count, _seed, as_rows

__all__ = ["cross_correlation", "sample_cross_correlation"]


def _pair(f: object, g: object) -> None:
    if not isinstance(f, (SE3Density, R3S2Density)):
        raise TypeError(f"f must be an SE3Density or R3S2Density, got {type(f).__name__}")
    if type(g) is not type(f):
        raise TypeError(f"f and g must be densities of the same space, got {type(f).__name__} and {type(g).__name__}")


def cross_correlation(f: SE3Density | R3S2Density, g: SE3Density | R3S2Density, poses: ArrayLike, *,
                      n_samples: int = 1000, seed: int | None = None, normalized: bool = False) -> NDArray[np.float64]:
    """``c(x)`` at each of ``poses`` ``(m, 7)`` (Eq. 2.25) from ``n_samples`` draws of ``f``.

    ``normalized=True`` evaluates ``g`` normalised, so that ``c`` integrates to one over SE(3).
    """
    _pair(f, g)
    n = _count(n_samples, "n_samples")
    if n == 0:
        raise ValueError("n_samples must be >= 1")
    rows = as_rows(poses, 7, "poses")
    return f._impl.cross_correlation(g._impl, rows, n, _seed(seed), "auto", bool(normalized))


def sample_cross_correlation(f: SE3Density | R3S2Density, g: SE3Density | R3S2Density, n: int, *,
                             seed: int | None = None) -> NDArray[np.float64]:
    """``n`` poses ``(n, 7)`` drawn from the cross-correlation of ``f`` and ``g``: the motion taking
    ``y_f ~ f`` onto ``y_g ~ g`` (with a uniform spin about the normal on R³×S²)."""
    _pair(f, g)
    return f._impl.sample_cross_correlation(g._impl, _count(n), _seed(seed))
