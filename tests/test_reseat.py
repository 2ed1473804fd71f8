"""Reseating assembled views against the union of the others (graspdens.multiview.reseat):
known answers from mug views cut at known camera poses, one of them turned about the mug's axis
as the assembly misplaced view 5 of the benchmark's seed 3 (docs/views.md)."""
from __future__ import annotations

import numpy as np
import pytest

from graspdens.conventions import matrix_from_pose
from graspdens.multiview.fusion import MAX_FREE_SPACE, MAX_RMS_VOXELS, MIN_OVERLAP
from graspdens.multiview.measures import prepare_views
from graspdens.multiview.reseat import reseat
from graspdens.multiview.revolution import about_line
from graspdens.multiview.synthetic import mesh_views, relative_poses
from graspdens.scenes import CameraIntrinsics

QVGA = CameraIntrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
VOXEL = 0.126 / 40


@pytest.fixture(scope="module")
def mug_views():
    """Four views of the built-in mug (axis z through the origin, handle towards +x), every
    one seeing the handle, at their true poses in the first view's frame."""
    from graspdens.grasp.objects import load_object

    mug = load_object("mug").trimesh()
    a = np.radians([-40.0, 0.0, 40.0, 20.0])
    dirs = np.column_stack([np.cos(a), np.sin(a), [0.5, 0.3, 0.6, -0.2]])
    views = mesh_views(mug, 4, seed=1, intrinsics=QVGA, directions=dirs)
    prepared, voxel = prepare_views([v.points for v in views], None, VOXEL, 16)
    truth = {i: matrix_from_pose(p) for i, p in enumerate(relative_poses(views))}
    # The mug's axis in the first view's frame.
    cam0 = np.linalg.inv(matrix_from_pose(views[0].camera_pose))
    axis_point, axis_dir = cam0[:3, 3], cam0[:3, 2]
    return {v.index: v for v in prepared}, truth, (axis_point, axis_dir)


def _limits():
    return (MIN_OVERLAP, MAX_RMS_VOXELS * VOXEL, MAX_FREE_SPACE)


def _errors(m, true, points):
    """Rotation (degrees) and largest motion of the view's points (voxels) between placements."""
    r = m[:3, :3].T @ true[:3, :3]
    angle = np.degrees(np.arccos(np.clip((np.trace(r) - 1) / 2, -1, 1)))
    shift = np.linalg.norm(points @ (m[:3, :3] - true[:3, :3]).T + m[:3, 3] - true[:3, 3], axis=1).max()
    return angle, shift / VOXEL


def test_a_view_turned_about_the_axis_is_reseated_at_the_truth(mug_views):
    views, truth, (point, direction) = mug_views
    wrong = dict(truth)
    wrong[2] = about_line(point, direction, np.radians(140.0)) @ truth[2]
    trace = []
    out = reseat(views, wrong, [0, 1, 2, 3], VOXEL, _limits(), trace=trace)
    angle, shift = _errors(out[2], truth[2], views[2].points)
    assert angle < 2.0 and shift < 1.0, (angle, shift)
    assert [t["reseated"] for t in trace] == [2]
    assert trace[0]["after"] < trace[0]["before"]
    for v in (0, 1, 3):
        np.testing.assert_array_equal(out[v], truth[v])   # the right ones stay put
    np.testing.assert_array_equal(wrong[2], about_line(point, direction, np.radians(140.0)) @ truth[2])


def test_views_at_their_true_poses_stay(mug_views):
    views, truth, _ = mug_views
    trace = []
    out = reseat(views, truth, [0, 1, 2, 3], VOXEL, _limits(), trace=trace)
    assert trace == []
    for v in truth:
        np.testing.assert_array_equal(out[v], truth[v])


def test_no_probes_or_too_few_views_change_nothing(mug_views):
    views, truth, (point, direction) = mug_views
    wrong = dict(truth)
    wrong[2] = about_line(point, direction, np.radians(140.0)) @ truth[2]
    for order, turns in (([0, 1, 2, 3], 0), ([0, 2], 24)):
        out = reseat(views, wrong, order, VOXEL, _limits(), turns=turns)
        np.testing.assert_array_equal(out[2], wrong[2])


def _wrong_hypothesis(a, b, truth, point, direction, degrees):
    """A pair hypothesis placing view ``a`` in ``b``'s frame turned by ``degrees`` about the axis."""
    from graspdens.multiview.pairwise import PairHypothesis

    m = np.linalg.inv(truth[b]) @ about_line(point, direction, np.radians(degrees)) @ truth[a]
    return PairHypothesis(a, b, m, 0.9, 0.9, 0.0, 0.0)


def test_an_outside_view_is_seated_from_a_wrong_pair_hypothesis(mug_views):
    from graspdens.multiview.reseat import complete

    views, truth, (point, direction) = mug_views
    members = {v: truth[v] for v in (0, 1, 2)}
    hyps = {(3, 1): [_wrong_hypothesis(3, 1, truth, point, direction, 150.0)]}
    pose, order = complete(views, hyps, members, [0, 1, 2], VOXEL, _limits())
    assert order == [0, 1, 2, 3]
    angle, shift = _errors(pose[3], truth[3], views[3].points)
    assert angle < 2.0 and shift < 1.0, (angle, shift)
    # Without any hypothesis linking it to a member, the view has no start and stays out.
    pose, order = complete(views, {}, members, [0, 1, 2], VOXEL, _limits())
    assert order == [0, 1, 2] and 3 not in pose


def test_prune_drops_the_view_that_contradicts_the_others(mug_views):
    from graspdens.multiview.assembly import _Graph
    from graspdens.multiview.measures import pair_free_space

    views, truth, (point, direction) = mug_views
    graph = _Graph(list(views.values()), {}, VOXEL, MAX_FREE_SPACE)
    assert graph.prune(truth, [0, 1, 2, 3]) == [0, 1, 2, 3]
    wrong = dict(truth)
    wrong[2] = about_line(point, direction, np.radians(140.0)) @ truth[2]
    over = [u for u in (0, 1, 3)
            if pair_free_space(views[2], views[u], np.linalg.inv(wrong[u]) @ wrong[2], VOXEL) > MAX_FREE_SPACE]
    assert over, "the turned view must contradict some other view beyond the limit"
    assert graph.prune(wrong, [0, 1, 2, 3]) == [0, 1, 3]


@pytest.mark.parametrize("kwargs, match", [
    ({"turns": -1}, "turns must be an int"),
    ({"turns": 2.5}, "turns must be an int"),
    ({"polish": 0}, "polish must be an int"),
    ({"rounds": True}, "rounds must be an int"),
    ({"limits": (0.3, 0.001)}, "limits must be"),
    ({"limits": (0.0, 0.001, 0.05)}, "limits must be"),
    ({"limits": (0.3, 0.001, float("nan"))}, "limits must be"),
])
def test_bad_settings_are_refused_by_name(mug_views, kwargs, match):
    views, truth, _ = mug_views
    limits = kwargs.pop("limits", _limits())
    with pytest.raises(ValueError, match=match):
        reseat(views, truth, [0, 1, 2, 3], VOXEL, limits, **kwargs)
