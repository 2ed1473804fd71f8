"""Tree evaluation with the single-precision pre-test (issue 10): the same accuracy promise as
the all-double loop — relative error ≤ 1 % wherever the density is ≥ 1 % of its maximum at the
default cutoff — on both spaces, with the pre-test on (compact sets) and off (a box of 10⁵ m,
a sharp orientation kernel), and values bit-identical for any thread count. Seeded."""
from __future__ import annotations

import numpy as np
import pytest

import graspdens as gd


def _particles(n: int, dim: int, rng: np.random.Generator, far: float = 0.0) -> np.ndarray:
    o = rng.standard_normal((n, dim))
    o /= np.linalg.norm(o, axis=1, keepdims=True)
    p = rng.uniform(-0.05, 0.05, (n, 3))
    if far:
        p[0], p[1] = far, -far  # two outliers stretch the grid's box
    return np.concatenate([p, o], axis=1)


CASES = [
    # (space, orientation bandwidth, far outliers at ± metres)
    (gd.SE3Density, 0.3, 0.0),
    (gd.R3S2Density, 0.3, 0.0),
    (gd.SE3Density, 0.3, 1e5),  # pre-test off: single precision cannot resolve 5 mm at 10⁵ m
    (gd.SE3Density, 1e-3, 0.0),  # pre-test off: κ ≈ 8·10⁶
]


@pytest.mark.parametrize("cls,sigma_r,far", CASES)
def test_tree_matches_linear_where_the_density_matters(cls, sigma_r, far):
    rng = np.random.default_rng(21)
    dim = 4 if cls is gd.SE3Density else 3
    d = cls(_particles(3000, dim, rng, far), position_bandwidth=0.005, orientation_bandwidth=sigma_r)
    q = d.sample(1500, seed=4)
    exact = d.evaluate(q, method="linear")
    tree = d.evaluate(q, method="kdtree")
    big = exact >= 0.01 * exact.max()
    assert big.sum() > 300
    # Truncation only drops terms: the tree never over-estimates (beyond rounding).
    assert np.all(tree <= exact * (1 + 1e-12))
    assert np.max((exact[big] - tree[big]) / exact[big]) <= 0.01


def test_tree_values_do_not_depend_on_the_thread_count():
    rng = np.random.default_rng(22)
    d = gd.SE3Density(_particles(5000, 4, rng), position_bandwidth=0.005, orientation_bandwidth=0.3)
    q = d.sample(3000, seed=5)
    try:
        gd.set_num_threads(1)
        one = d.evaluate(q, method="kdtree")
        gd.set_num_threads(2)
        two = d.evaluate(q, method="kdtree")
    finally:
        gd.set_num_threads(0)
    assert one.tobytes() == two.tobytes()
