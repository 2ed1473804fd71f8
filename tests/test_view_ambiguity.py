"""Registration errors up to what a view determines (multiview.evaluate.turn_ambiguity)."""
import numpy as np
import pytest
import trimesh

from graspdens.conventions import compose_poses, invert_pose, rotation_distance
from graspdens.multiview.evaluate import relative_pose_error_up_to_turns, turn_ambiguity

STEP = 0.5  # degrees


def _turn(deg):
    a = np.radians(deg)
    return np.array([0, 0, 0, np.cos(a / 2), 0, 0, np.sin(a / 2)])


def _surface(mesh, n=3000, seed=0):
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts)


def test_a_cylinder_view_is_free_to_turn_and_a_box_view_is_not():
    cyl = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=256)
    free = turn_ambiguity(cyl, _surface(cyl), tolerance=3e-4, step_deg=STEP)
    assert len(free) == round(360 / STEP)  # every turn keeps a surface of revolution on itself
    box = trimesh.creation.box(extents=[0.10, 0.06, 0.04])
    fixed = np.degrees(turn_ambiguity(box, _surface(box), tolerance=3e-4, step_deg=STEP))
    # A box with distinct x and y extents maps onto itself only by 0 and 180 degrees.
    assert np.all((fixed < 1.0) | (np.abs(fixed - 180.0) < 1.0) | (fixed > 359.0))
    assert np.any(np.abs(fixed - 180.0) < 1.0)


def test_turn_error_is_zero_for_the_free_turn_and_the_turn_itself_otherwise():
    first = np.array([0.3, -0.2, 0.5, 0.8, 0.2, -0.4, np.sqrt(1 - 0.64 - 0.04 - 0.16)])
    view = np.array([-0.4, 0.1, 0.6, np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0])
    truth = compose_poses(invert_pose(first), view)
    wrong = compose_poses(invert_pose(first), compose_poses(_turn(30.0), view))
    assert np.degrees(rotation_distance(wrong[3:], truth[3:])) == pytest.approx(30.0, abs=1e-6)
    all_turns = np.radians(np.arange(0, 360, STEP))
    rot, trans, turn = relative_pose_error_up_to_turns(wrong, view, first, all_turns, [0.0])
    assert rot == pytest.approx(0.0, abs=1e-6) and trans == pytest.approx(0.0, abs=1e-9)
    assert np.degrees(turn) == pytest.approx(30.0, abs=1e-6)
    rot, trans, turn = relative_pose_error_up_to_turns(wrong, view, first, [0.0], [0.0])
    assert np.degrees(rot) == pytest.approx(30.0, abs=1e-6) and turn == 0.0
    # The first view's freedom counts too: β − α, not β alone.
    rot, _, turn = relative_pose_error_up_to_turns(wrong, view, first, [0.0], [np.radians(-30.0)])
    assert rot == pytest.approx(0.0, abs=1e-6) and np.degrees(turn) == pytest.approx(30.0, abs=1e-6)


@pytest.mark.parametrize("kwargs, match", [({"tolerance": 0.0}, "tolerance"), ({"tolerance": float("nan")}, "tolerance"),
                                            ({"tolerance": 3e-4, "clip": -1.0}, "clip"),
                                            ({"tolerance": 3e-4, "step_deg": 0.0}, "step_deg")])
def test_bad_settings_are_refused(kwargs, match):
    box = trimesh.creation.box(extents=[0.1, 0.06, 0.04])
    with pytest.raises(ValueError, match=match):
        turn_ambiguity(box, _surface(box, 100), **kwargs)
    with pytest.raises(ValueError, match="empty"):
        turn_ambiguity(box, np.zeros((0, 3)), tolerance=3e-4)
