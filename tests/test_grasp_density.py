"""Grasp densities: the initial-density construction and importance-sampled empirical densities."""
from __future__ import annotations

import numpy as np
import pytest

import graspdens as gd
from graspdens.conventions import matrix_from_quat
from graspdens.grasp.density import approach_poses, empirical_density, initial_density


def test_approach_poses_point_the_hand_along_the_inward_normal():
    rng = np.random.default_rng(0)
    n = rng.standard_normal((2000, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    p = rng.uniform(-0.1, 0.1, (2000, 3))
    poses = approach_poses(p, n, standoff=0.02, seed=1)
    r = matrix_from_quat(poses[:, 3:])
    np.testing.assert_allclose(r[:, :, 2], -n, atol=1e-12)          # approach +z = inward normal
    np.testing.assert_allclose(poses[:, :3], p + 0.02 * n, atol=1e-15)
    np.testing.assert_allclose(np.linalg.det(r), 1.0, atol=1e-12)   # proper rotations
    # The spin about the approach axis is uniform: the hand's x axis has no preferred direction
    # in the tangent plane (mean resultant ≈ 0 within 5/√n).
    ref = np.cross(np.where(np.abs(n[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]]), -n)
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    cos = np.sum(r[:, :, 0] * ref, axis=1)
    sin = np.sum(r[:, :, 0] * np.cross(-n, ref), axis=1)
    assert np.hypot(cos.mean(), sin.mean()) < 5 / np.sqrt(len(n))


def test_initial_density_of_a_builtin_object_stands_off_its_surface():
    import trimesh
    from scipy.spatial import cKDTree

    from graspdens.grasp import load_object

    d = initial_density("mug", n=300, standoff=0.01)
    dense, _ = trimesh.sample.sample_surface_even(load_object("mug").trimesh(), 60_000, seed=0)
    dist, _ = cKDTree(dense).query(d.positions)  # ≈ distance to the surface (sample spacing < 1 mm)
    # Each palm centre is 1 cm from the point it was built on, so at most 1 cm from the surface
    # (closer where the surface curves back towards it), and never on it.
    assert np.all(dist <= 0.01 + 1e-3) and np.median(dist) > 0.008


def test_empirical_density_weights_are_inverse_proposal():
    rng = np.random.default_rng(2)
    q = gd.SE3Density(np.c_[rng.uniform(-0.05, 0.05, (50, 3)), [[1, 0, 0, 0]] * 50],
                      position_bandwidth=0.01, orientation_bandwidth=0.3)
    x = q.sample(500, seed=3)
    ok = x[:, 0] > 0
    e = empirical_density(q, x, ok)
    qx = q.evaluate(x[ok], normalized=True, method="linear")
    np.testing.assert_allclose(e.weights * qx, (e.weights * qx)[0], rtol=1e-9)
    np.testing.assert_array_equal(e.particles, x[ok])


def test_importance_sampling_recovers_the_success_region_law():
    """Trials from q = N(0, σ²) succeed in the box |x|,|y|,|z| < h. The empirical density is
    ∝ success likelihood, i.e. uniform on the box: its weighted E[x²] is h²/3, not the
    truncated-normal value σ²(1 − 2φ(1)/(2Φ(1) − 1)) ≈ 0.291 σ² an unweighted average gives.
    A wide orientation kernel keeps the weights' spread (and the estimator's variance) small."""
    h = sigma = 0.02
    q = gd.SE3Density([[0, 0, 0, 1, 0, 0, 0]], position_bandwidth=sigma, orientation_bandwidth=3.0)
    x = q.sample(40_000, seed=4)
    ok = np.all(np.abs(x[:, :3]) < h, axis=1)
    e = empirical_density(q, x, ok)
    w = e.weights
    est = np.sum(w * e.positions[:, 0] ** 2)
    # Self-normalised IS standard error: from the weighted residuals.
    f = e.positions[:, 0] ** 2
    se = np.sqrt(np.sum(w**2 * (f - est) ** 2))
    assert abs(est - h**2 / 3) < 5 * se
    assert abs(np.mean(f) - h**2 / 3) > 5 * se  # the unweighted estimate is measurably wrong


def test_bad_input():
    q = gd.SE3Density([[0, 0, 0, 1, 0, 0, 0]], position_bandwidth=0.01, orientation_bandwidth=0.3)
    x = q.sample(10, seed=0)
    with pytest.raises(ValueError, match="no successful trial"):
        empirical_density(q, x, np.zeros(10, bool))
    with pytest.raises(ValueError, match=r"success must have shape \(10,\)"):
        empirical_density(q, x, np.ones(3, bool))
    with pytest.raises(ValueError, match="unit vectors"):
        approach_poses([[0, 0, 0]], [[0, 0, 2.0]])
    with pytest.raises(ValueError, match="differ in length"):
        approach_poses([[0, 0, 0]], [[0, 0, 1.0], [1, 0, 0]])
    with pytest.raises(ValueError, match="standoff"):
        approach_poses([[0, 0, 0]], [[0, 0, 1.0]], standoff=-1)
