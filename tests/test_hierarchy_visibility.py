"""Range-view reasoning of the hierarchical inference (graspdens.hierarchy.visibility) and the
depth-fair belief product: known geometry, independent computations. Seeded; no timing."""
from __future__ import annotations

import numpy as np
import pytest

from graspdens.conventions import matrix_from_quat, quat_from_axis_angle
from graspdens.hierarchy import inference as inf
from graspdens.hierarchy.visibility import FREE, OCCLUDED, SURFACE, UNKNOWN, RangeView

SIGMA = 0.005  # position bandwidth: tolerance 3 σ = 1.5 cm, cells 2.5 σ / range


@pytest.fixture(scope="module")
def wall_view():
    """A 1 m × 1 m wall at z = 1 (points every 5 mm) seen from the origin."""
    g = np.arange(-0.5, 0.5001, 0.005)
    wall = np.array([[x, y, 1.0] for x in g for y in g])
    return RangeView(wall, np.zeros(3), SIGMA)


def test_points_in_front_of_a_wall_are_free_behind_it_occluded(wall_view):
    pts = np.array([[0.0, 0.0, 0.5],     # in front: the sensor saw through it
                    [0.1, -0.1, 1.005],  # on the wall (within 3 σ)
                    [0.0, 0.2, 1.5],     # behind the wall
                    [3.0, 0.0, 0.5],     # outside the view
                    [0.0, 0.0, -1.0]])   # behind the sensor
    np.testing.assert_array_equal(wall_view.classify(pts), [FREE, SURFACE, OCCLUDED, UNKNOWN, UNKNOWN])


def test_free_fraction_matches_a_point_by_point_count(wall_view):
    """The vectorised fraction equals counting FREE labels pose by pose; a cube half in front
    of the wall and half behind has about half of its points free."""
    rng = np.random.default_rng(0)
    cube = rng.uniform(-0.05, 0.05, size=(500, 3))
    axes = rng.normal(size=(6, 3))
    poses = np.array([np.concatenate([[rng.uniform(-0.2, 0.2), rng.uniform(-0.2, 0.2), rng.uniform(0.9, 1.1)],
                                      quat_from_axis_angle(a, rng.uniform(0, np.pi))]) for a in axes])
    got = wall_view.free_fraction(cube, poses, chunk=700)  # several chunks
    want = [np.mean(wall_view.classify(cube @ matrix_from_quat(x[3:]).T + x[:3]) == FREE) for x in poses]
    np.testing.assert_allclose(got, want, atol=0)
    centred = np.array([[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0]])
    # Points with z < 1 − τ are free: (0.05 − 0.015) / 0.1 of a uniform cube, ± 4.5 binomial σ.
    p = 0.035 / 0.1
    assert abs(wall_view.free_fraction(cube, centred)[0] - p) < 4.5 * np.sqrt(p * (1 - p) / 500)


def test_self_visibility_keeps_the_near_side_of_a_sphere(wall_view):
    """A sphere (r = 5 cm, 0.5 m in front of the sensor) sees its own near hemisphere only. Near
    the silhouette a cell (5 mm here) spans more depth than the tolerance, so the property is
    checked away from it, on a sampling dense enough that every cell holds near-side points:
    points facing the sensor (cos > 0.5 between the outward normal and
    the direction to the sensor) are visible, those facing away (cos < −0.5) hidden."""
    rng = np.random.default_rng(1)
    d = rng.normal(size=(20000, 3))  # ≈ 16 points per cell on the near side: no empty cell
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    centre = np.array([0.0, 0.0, 0.5])
    sphere = centre + 0.05 * d
    seen = wall_view.self_visible(sphere)
    facing = np.einsum("ij,ij->i", d, -sphere / np.linalg.norm(sphere, axis=1, keepdims=True))
    assert np.all(seen[facing > 0.5])
    assert not np.any(seen[facing < -0.5])
    # The wall 0.5 m behind contradicts none of it: what the sensor should have seen of the
    # sphere is what the sphere itself leaves visible.
    np.testing.assert_array_equal(wall_view.predicted_visible(sphere), seen)


def test_range_view_validates_its_input():
    with pytest.raises(ValueError):
        RangeView(np.zeros((0, 3)), np.zeros(3), SIGMA)
    with pytest.raises(ValueError):
        RangeView(np.ones((5, 3)), [0.0, np.nan, 0.0], SIGMA)
    with pytest.raises(ValueError):
        RangeView(np.full((5, 3), np.nan), np.zeros(3), SIGMA)
    with pytest.raises(ValueError):
        RangeView(np.ones((5, 3)), np.zeros(3), 0.0)
    with pytest.raises(ValueError):
        RangeView(np.zeros((5, 3)), np.zeros(3), SIGMA)  # every point at the viewpoint


def test_belief_of_a_single_leaf_hypothesis_does_not_depend_on_its_depth():
    """``log b = Σ_c max(log m_c, L_c log f)``: a pose supported by one leaf with evidence w
    scores ``log w`` plus the floors of the other leaves, wherever the leaf sits in the tree."""
    eps = 0.05
    log_f = np.log(eps / (1 + eps))
    y = np.array([[0.0, 0, 0, 1, 0, 0, 0]])
    w = np.log(0.3)
    # Shallow: the supporting leaf is a direct child, the sibling a subtree of 3 leaves.
    shallow = inf._log_belief(y, [(y, np.array([w]), 1), (np.zeros((0, 7)), np.zeros(0), 3)], log_f, 0.01, 0.1)
    # Deep: the supporting leaf's message passed through two inner parts first (each adding the
    # floor of an empty sibling leaf), the sibling of the top a single leaf.
    inner = w + 2 * log_f
    deep = inf._log_belief(y, [(y, np.array([inner]), 3), (np.zeros((0, 7)), np.zeros(0), 1)], log_f, 0.01, 0.1)
    np.testing.assert_allclose(shallow, w + 3 * log_f)
    np.testing.assert_allclose(deep, shallow)
    # Far from every particle only the floors remain: 4 leaves without evidence.
    far = np.array([[1.0, 0, 0, 1, 0, 0, 0]])
    np.testing.assert_allclose(inf._log_belief(far, [(y, np.array([w]), 1), (y, np.array([w]), 3)], log_f, 0.01, 0.1),
                               4 * log_f)
