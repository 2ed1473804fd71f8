"""Hierarchical visual models (graspdens.hierarchy, SPEC §11): structure, the placed leaves against
the flat model, save/load, and belief propagation on scenes with known answers. Seeded; no
timing assertions."""
from __future__ import annotations

import numpy as np
import pytest

import graspdens as gd
from graspdens import visual
from graspdens.conventions import quat_from_axis_angle, transform_points
from graspdens.hierarchy import (HierarchicalModel, HierarchicalPoseEstimate, learn_hierarchy, load_hierarchy,
                                 save_hierarchy)

trimesh = pytest.importorskip("trimesh")

TRUE_POSE = np.concatenate([[0.31, -0.12, 0.05], quat_from_axis_angle([0.3, -0.5, 0.8], 2.1)])


@pytest.fixture(scope="module")
def flat():
    """A box with a post and a ball on it (≈ 0.25 m): distinct parts, no symmetry."""
    box = trimesh.creation.box(extents=[0.16, 0.10, 0.06])
    post = trimesh.creation.cylinder(radius=0.02, height=0.12, sections=32)
    post.apply_translation([0.05, 0.02, 0.09])
    ball = trimesh.creation.icosphere(subdivisions=3, radius=0.035)
    ball.apply_translation([-0.06, -0.02, 0.065])
    return visual.mesh_surface_model(trimesh.util.concatenate([box, post, ball]), seed=0)


@pytest.fixture(scope="module")
def tree(flat):
    return learn_hierarchy(flat, seed=0)


def _scene_of(flat, pose, keep=None):
    """The flat model at ``pose`` as a scene (its particles moved, normals rotated)."""
    moved = flat.transformed(pose)
    p = moved.particles if keep is None else moved.particles[keep]
    return gd.R3S2Density(p, position_bandwidth=flat.position_bandwidth,
                          orientation_bandwidth=flat.orientation_bandwidth)


def _add(pose, truth, points):
    return float(np.linalg.norm(transform_points(pose, points) - transform_points(truth, points), axis=1).mean())


# ----------------------------------------------------------------------------- learning

def test_tree_structure_partitions_the_model(flat, tree):
    assert isinstance(tree, HierarchicalModel)
    leaves = tree.leaves
    assert len(leaves) == 6 and len(tree.parts) == 2 * 6 - 1  # binary agglomeration
    labels = tree.leaf_labels()
    assert np.all(labels >= 0)  # every primitive in exactly one leaf
    assert sorted(np.concatenate([tree.parts[k].particles for k in leaves]).tolist()) == list(range(len(flat)))
    for p in tree.parts:
        if p.is_leaf:
            assert len(p.particles) >= 64 and p.density is not None
        else:  # an inner part holds exactly its children's primitives
            below = np.sort(np.concatenate([tree.parts[c].particles for c in p.children]))
            np.testing.assert_array_equal(below, p.particles)
        assert (p.relation is None) == (p.index == tree.root)
    assert 3 <= tree.depth <= 6


def test_placed_leaves_sum_to_the_flat_density(flat, tree):
    """Leaves placed by the relation modes are the flat model's particles again: equal values
    at any query, to rounding."""
    rng = np.random.default_rng(1)
    q = flat.sample(300, seed=2)
    far = np.hstack([rng.uniform(-0.15, 0.15, (100, 3)), rng.normal(size=(100, 3))])
    far[:, 3:] /= np.linalg.norm(far[:, 3:], axis=1, keepdims=True)
    q = np.vstack([q, far])
    placed = tree.placed_leaves()
    np.testing.assert_allclose(placed.evaluate(q, method="linear"), flat.evaluate(q, method="linear"),
                               rtol=1e-9, atol=1e-12)


def test_one_part_model_is_the_flat_model(flat):
    one = learn_hierarchy(flat, leaves=1)
    assert len(one.parts) == 1 and one.depth == 1 and one.leaves == [0]
    np.testing.assert_allclose(one.placed_leaves().particles, flat.particles, atol=1e-12)


def test_learning_is_deterministic_and_validated(flat, tree):
    again = learn_hierarchy(flat, seed=0)
    for a, b in zip(tree.parts, again.parts):
        np.testing.assert_array_equal(a.particles, b.particles)
    with pytest.raises(TypeError):
        learn_hierarchy(flat.particles)
    with pytest.raises(ValueError):
        learn_hierarchy(flat, leaves=0)
    with pytest.raises(TypeError):
        learn_hierarchy(flat, leaves=True)
    with pytest.raises(ValueError):
        learn_hierarchy(flat, normal_weight=float("nan"))
    with pytest.raises(ValueError):
        learn_hierarchy(flat, relation_orientation_bandwidth=0.0)


def test_save_load_round_trip(tmp_path, flat, tree):
    path = save_hierarchy(tree, tmp_path / "tree")
    assert path.suffix == ".npz"
    back = load_hierarchy(path)
    assert len(back.parts) == len(tree.parts) and back.settings == tree.settings
    np.testing.assert_array_equal(back.flat.particles, flat.particles)
    for a, b in zip(tree.parts, back.parts):
        assert a.parent == b.parent and a.children == b.children
        np.testing.assert_array_equal(a.frame, b.frame)
        if a.density is not None:
            np.testing.assert_allclose(a.density.particles, b.density.particles, atol=1e-15)
    with pytest.raises(FileNotFoundError):
        load_hierarchy(tmp_path / "missing.npz")
    flat.save(tmp_path / "flat.npz")
    with pytest.raises(ValueError, match="not a graspdens hierarchical model"):
        load_hierarchy(tmp_path / "flat.npz")


# ----------------------------------------------------------------------------- inference

def test_bp_finds_the_model_at_a_known_pose(flat, tree):
    est = gd.estimate_pose(tree, _scene_of(flat, TRUE_POSE), seed=4, anchors=60, flat_evidence=False)
    assert isinstance(est, HierarchicalPoseEstimate) and est.method == "hierarchical"
    diameter = visual.cloud_diameter(flat.positions)
    # ICP onto the exact surface: errors far below a voxel (diameter / 40).
    assert _add(est.pose, TRUE_POSE, flat.positions) < 0.005 * diameter
    assert len(est.parts) == len(tree.parts)
    assert all(p.visible and p.visibility > 0.95 for p in est.parts)
    # Per-part beliefs: each part's pose is the estimate pushed down the tree.
    for p, part in zip(est.parts, tree.parts):
        np.testing.assert_allclose(transform_points(p.pose, [[0, 0, 0]])[0],
                                   transform_points(TRUE_POSE, part.frame[None, :3])[0], atol=0.005 * diameter)


def test_hidden_part_gets_low_visibility(flat, tree):
    """One leaf removed from the scene and a wall of points in front of where it was: that leaf
    is reported invisible, the others visible, and the pose is still found from them."""
    hidden = max(tree.leaves, key=lambda k: len(tree.parts[k].particles))
    keep = np.ones(len(flat), dtype=bool)
    keep[tree.parts[hidden].particles] = False
    scene = _scene_of(flat, TRUE_POSE, keep)
    # The occluder: a 6 × 6 cm grid of points 5 cm outside the hidden leaf, facing it.
    c = transform_points(TRUE_POSE, tree.parts[hidden].frame[None, :3])[0]
    g = np.linspace(-0.03, 0.03, 13)
    wall = np.array([[x, y, 0.0] for x in g for y in g]) + c + [0, 0, 0.05]
    rows = np.vstack([scene.particles, np.hstack([wall, np.tile([0, 0, 1.0], (len(wall), 1))])])
    scene = gd.R3S2Density(rows, position_bandwidth=flat.position_bandwidth,
                           orientation_bandwidth=flat.orientation_bandwidth)
    est = gd.estimate_pose(tree, scene, seed=5, anchors=60, flat_evidence=False)
    diameter = visual.cloud_diameter(flat.positions)
    assert _add(est.pose, TRUE_POSE, flat.positions) < 0.01 * diameter
    vis = {p.index: p.visibility for p in est.parts}
    assert vis[hidden] < 0.1 and not est.parts[hidden].visible
    assert all(vis[k] > 0.9 for k in tree.leaves if k != hidden)


def test_recognition_with_hierarchical_models(flat, tree):
    other = visual.mesh_surface_model(trimesh.creation.icosphere(subdivisions=3, radius=0.1), seed=0)
    models = {"sphere": learn_hierarchy(other), "object": tree}
    rec = gd.recognize(models, _scene_of(flat, TRUE_POSE), seed=6, anchors=60, flat_evidence=False)
    assert rec.best == "object"
    assert rec.ranking[0][1] > 0.9


def test_inference_validates_its_input(flat, tree):
    from graspdens.hierarchy import estimate_pose_hierarchical

    scene = _scene_of(flat, TRUE_POSE)
    with pytest.raises(TypeError):
        estimate_pose_hierarchical(flat, scene)
    with pytest.raises(TypeError):
        estimate_pose_hierarchical(tree, scene.particles)
    with pytest.raises(ValueError):
        estimate_pose_hierarchical(tree, scene, anchors=0)
    with pytest.raises(TypeError):
        estimate_pose_hierarchical(tree, scene, per_part=2.5)
    with pytest.raises(ValueError):
        estimate_pose_hierarchical(tree, scene, floor=0.0)


def test_parts_figure(tmp_path, tree):
    from graspdens.hierarchy.figures import save_parts_figure

    out = save_parts_figure(tree, tmp_path / "parts.png", title="test")
    assert out.stat().st_size > 10_000
    with pytest.raises(TypeError):
        save_parts_figure(tree.flat, tmp_path / "x.png")


# ----------------------------------------------------------------------------- range-view terms

VIEWPOINT = TRUE_POSE[:3] + np.array([0.0, 0.0, 0.6])  # 60 cm above the object


def _view_of(flat, pose):
    """What a sensor at VIEWPOINT sees of the model at ``pose``: the points it leaves visible."""
    from graspdens.hierarchy.visibility import RangeView

    moved = flat.transformed(pose)
    seen = RangeView(moved.positions, VIEWPOINT, flat.position_bandwidth).self_visible(moved.positions)
    return gd.R3S2Density(moved.particles[seen], position_bandwidth=flat.position_bandwidth,
                          orientation_bandwidth=flat.orientation_bandwidth)


def test_visibility_score_penalises_what_the_sensor_should_have_seen(flat):
    """At the true pose what the view predicts visible is explained (K small); the same pose
    moved 3 cm towards the sensor floats in space seen empty: most of its predicted-visible
    points are unexplained, so V − λK ranks it far below the truth."""
    from graspdens.hierarchy import inference as inf
    from graspdens.pose import pose_verification

    scene = _view_of(flat, TRUE_POSE)
    view = inf._view(scene, VIEWPOINT)
    index = inf._SceneIndex(scene)
    lifted = TRUE_POSE.copy()
    lifted[2] += 0.03
    poses = np.vstack([TRUE_POSE, lifted])
    v = pose_verification(flat, scene, poses)
    # One pose per call: the ranking skips poses whose V cannot beat the best score found.
    k_true, k_lifted = (v[i] - inf._visibility_scores(flat, view, index, poses[i:i + 1], v[i:i + 1], 1.0)[0]
                        for i in range(2))
    ranked = inf._visibility_scores(flat, view, index, poses, v, 1.0)
    assert ranked[0] == pytest.approx(v[0] - k_true) and ranked[0] > ranked[1]
    assert k_true < 0.05  # noise of the explanation test at the silhouette only
    assert k_lifted > 0.25 and k_lifted > 10 * k_true
    assert view.free_fraction(flat.positions, lifted[None])[0] > 0.2


def test_bp_with_a_viewpoint_finds_a_single_view(flat, tree):
    """A one-sided view (what a sensor sees) with the free-space and visibility terms on."""
    scene = _view_of(flat, TRUE_POSE)
    est = gd.estimate_pose(tree, scene, seed=7, anchors=80, flat_evidence=False, viewpoint=VIEWPOINT)
    diameter = visual.cloud_diameter(flat.positions)
    assert _add(est.pose, TRUE_POSE, flat.positions) < 0.01 * diameter
    assert est.settings["ranking"] == "visibility" and set(est.stage_seconds) >= {"upward", "polish", "ranking"}
    with pytest.raises(ValueError, match="ranking"):
        gd.estimate_pose(tree, scene, ranking="best", flat_evidence=False)
    with pytest.raises(ValueError, match="contradiction_weight"):
        gd.estimate_pose(tree, scene, contradiction_weight=float("nan"), flat_evidence=False)
