"""Simultaneous registration of many views (graspdens.multiview.simultaneous) and the turn-aware
pose error of the benchmark (graspdens.multiview.evaluate): known answers on noise-free views."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from graspdens.conventions import (compose_poses, matrix_from_pose, pose_from_matrix, quat_from_axis_angle,
                                   rotation_distance)
from graspdens.multiview import learn_model
from graspdens.multiview.evaluate import displacement_at_turn, relative_pose_error_up_to_turns
from graspdens.multiview.measures import View
from graspdens.multiview.simultaneous import register_simultaneously

VOXEL = 0.004


def _views_of(pts, nrm, centres):
    """The parts of noise-free oriented samples facing each of ``centres`` (one view each), in
    the object's frame (every true pose is the identity)."""
    views = []
    for i, c in enumerate(centres):
        facing = np.einsum("ij,ij->i", c - pts, nrm)
        keep = facing > 0.3 * np.linalg.norm(c - pts, axis=1)
        v = View(i, pts[keep], nrm[keep], None, np.asarray(c, dtype=float))
        v.fine, v.fine_normals = v.points, v.normals
        v.pose = np.eye(4)
        views.append(v)
    return views


def _ellipsoid(count=6000):
    """Samples of a faceted ellipsoid (no rotational symmetry) with their face normals."""
    mesh = trimesh.creation.icosphere(4, 0.05)
    mesh.vertices *= [1.0, 0.7, 1.4]
    pts, face = trimesh.sample.sample_surface(mesh, count, seed=0)
    return pts, mesh.face_normals[face]


def _sphere(count=6000, radius=0.05):
    """Uniform samples of an exact sphere about the origin, with exact normals."""
    n = np.random.default_rng(2).normal(size=(count, 3))
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    return radius * n, n


SENSORS = 0.6 * np.array([[1.0, 0.2, 0.3], [0.3, 1.0, 0.2], [0.6, 0.6, -0.6], [-0.2, 0.8, 0.7]])


def test_perturbed_views_return_to_the_truth_and_the_first_view_stays():
    views = _views_of(*_ellipsoid(), SENSORS)
    rng = np.random.default_rng(1)
    for v in views[1:]:
        motion = np.concatenate([rng.normal(size=3) * 0.002, quat_from_axis_angle(rng.normal(size=3), np.radians(2))])
        v.pose = matrix_from_pose(motion)
    # No pull towards the start: the plain energy's minimum, which is the truth.
    info = register_simultaneously(views, VOXEL, iterations=30, anchor=0.0)
    np.testing.assert_array_equal(views[0].pose, np.eye(4))
    for v in views[1:]:
        got = pose_from_matrix(v.pose)
        # Noise-free samples 2.3 mm apart on a faceted surface: what is left is the pairing of
        # different samples (measured 0.014°, 10 µm), under 3 % of the 2 mm / 2° perturbation.
        assert np.linalg.norm(got[:3]) < 5e-5, v.index
        assert np.degrees(rotation_distance(got[3:], [1.0, 0, 0, 0])) < 0.05, v.index
    assert info["rms"] < 1e-5
    assert len(info["iterations"]) == 2


def test_a_direction_no_pair_constrains_does_not_wander():
    """Views of a sphere fit each other turned any way about its centre: the energy is flat
    there (singular without the anchor). The registration must undo a shift and stop: the turn
    settles once and more steps leave it alone."""
    turn = quat_from_axis_angle([0.3, -0.5, 0.8], np.radians(5))
    shifted = compose_poses(np.array([0.0015, -0.001, 0.0005, 1, 0, 0, 0]), np.concatenate([[0, 0, 0], turn]))
    got = {}
    for steps in (10, 50):
        views = _views_of(*_sphere(), SENSORS[:3])
        views[1].pose = matrix_from_pose(shifted)
        info = register_simultaneously(views, VOXEL, iterations=steps)
        got[steps] = pose_from_matrix(views[1].pose)
        assert np.linalg.norm(got[steps][:3]) < 2e-5               # the shift is undone
        assert info["rms"] < 1e-4
        assert np.linalg.norm(views[2].pose[:3, 3]) < 2e-5      # at most turned about the centre
    # The turn moved only as far as undoing the shift of a cap pulls it (measured 0.76°)...
    assert np.degrees(rotation_distance(got[10][3:], turn)) < 2.0
    # ... and then stays: five times the steps move it by under 1 % of the given 5° (measured
    # 0.008°; it converges within 20 steps).
    assert np.degrees(rotation_distance(got[10][3:], got[50][3:])) < 0.05


def test_a_view_that_meets_no_other_stays_where_it_is():
    views = _views_of(*_ellipsoid(), SENSORS[:3])
    far = np.eye(4)
    far[:3, 3] = [1.0, 0.0, 0.0]                                 # 1 m away: no pairs with anyone
    views[2].pose = far.copy()
    register_simultaneously(views, VOXEL, anchor=0.0)
    np.testing.assert_allclose(views[2].pose, far, atol=1e-12)
    assert np.linalg.norm(views[1].pose[:3, 3]) < 5e-5           # the others still register


def test_one_view_is_left_alone():
    views = _views_of(*_ellipsoid(), SENSORS[:1])
    assert register_simultaneously(views, VOXEL) == {"iterations": [], "rms": 0.0}
    np.testing.assert_array_equal(views[0].pose, np.eye(4))


@pytest.mark.parametrize("settings, match", [
    ({"voxel": 0.0}, "voxel"), ({"voxel": float("nan")}, "voxel"),
    ({"iterations": 0}, "iterations"), ({"iterations": True}, "iterations"),
    ({"anchor": -1.0}, "anchor"), ({"anchor": float("inf")}, "anchor"),
    ({"distances": ()}, "distances"), ({"distances": (1.0, 0.0)}, "distances"),
])
def test_bad_settings_are_refused_by_name(settings, match):
    views = _views_of(*_ellipsoid(600), SENSORS[:2])
    args = {"voxel": VOXEL} | settings
    voxel = args.pop("voxel")
    with pytest.raises(ValueError, match=match):
        register_simultaneously(views, voxel, **args)


def test_views_without_a_pose_are_refused():
    views = _views_of(*_ellipsoid(600), SENSORS[:2])
    views[1].pose = None
    with pytest.raises(TypeError, match="pose"):
        register_simultaneously(views, VOXEL)


def test_learn_model_refuses_an_unknown_refinement():
    pts = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(ValueError, match="refinement must be one of"):
        learn_model([pts, pts], voxel=0.1, refinement="bundle")


def test_error_up_to_turns_is_continuous_within_the_grid_step():
    """A view turned by 0.1° about the mesh axis, between the 0.25° grid's turns 0 and 0.25°:
    the grid alone sees 0.1° of rotation error; refined within half a step, none."""
    first = np.array([0.0, -0.6, 0.1, *quat_from_axis_angle([1.0, 0, 0], np.radians(80))])
    view = np.array([0.5, 0.3, 0.2, *quat_from_axis_angle([0.2, 0.9, 0.1], np.radians(120))])
    step = np.radians(0.25)
    grid = np.arange(0.0, np.radians(3.0), step)               # both views free over 3°
    turned = compose_poses(np.array([0, 0, 0, *quat_from_axis_angle([0, 0, 1.0], np.radians(0.1))]), view)
    from graspdens.conventions import invert_pose

    estimate = compose_poses(invert_pose(first), turned)
    rot, trans, turn = relative_pose_error_up_to_turns(estimate, view, first, grid, grid)
    assert np.degrees(rot) == pytest.approx(0.1, abs=1e-6)
    rot, trans, turn = relative_pose_error_up_to_turns(estimate, view, first, grid, grid, step_deg=0.25)
    assert np.degrees(rot) < 1e-5 and trans < 1e-6
    assert np.degrees(turn) == pytest.approx(0.1, abs=1e-4)
    with pytest.raises(ValueError, match="step_deg"):
        relative_pose_error_up_to_turns(estimate, view, first, grid, grid, step_deg=0.0)


def test_displacement_at_turn_is_the_motion_of_the_views_own_points():
    """An estimate off by a rotation ε about an axis through the view's points moves them by at
    most 2 sin(ε/2) × their largest distance from that axis (here ≈ 0.1 m), and the sensor
    origin by 2 sin(ε/2) × its own distance (0.6 m)."""
    from graspdens.conventions import invert_pose

    rng = np.random.default_rng(4)
    first = np.array([0.1, -0.6, 0.1, *quat_from_axis_angle([1.0, 0, 0], np.radians(80))])
    view = np.array([0.5, 0.3, 0.2, *quat_from_axis_angle([0.2, 0.9, 0.1], np.radians(120))])
    points = rng.normal(size=(500, 3)) * 0.03 + [0.0, 0.0, 0.6]           # 0.6 m in front of the sensor
    centre = points.mean(axis=0)
    eps = np.radians(0.3)
    about_centre = compose_poses(np.array([*centre, 1, 0, 0, 0]),
                                 compose_poses(np.array([0, 0, 0, *quat_from_axis_angle([0, 1.0, 0], eps)]),
                                               np.array([*(-centre), 1, 0, 0, 0])))
    truth = compose_poses(invert_pose(first), view)
    estimate = compose_poses(truth, about_centre)                          # wrong by ε about the cloud's y axis
    got = displacement_at_turn(estimate, view, first, 0.0, points)
    lever = np.linalg.norm((points - centre)[:, [0, 2]], axis=1).max()     # distance from that axis
    assert got == pytest.approx(2 * np.sin(eps / 2) * lever, rel=1e-9)
    origin_error = np.linalg.norm(estimate[:3] - truth[:3])
    assert origin_error == pytest.approx(2 * np.sin(eps / 2) * np.linalg.norm(centre[[0, 2]]), rel=1e-9)
    with pytest.raises(ValueError, match="empty"):
        displacement_at_turn(estimate, view, first, 0.0, np.zeros((0, 3)))
    # (6, 2) would reshape into four plausible points: refused by name instead.
    with pytest.raises(ValueError, match=r"points must have shape \(n, 3\)"):
        displacement_at_turn(estimate, view, first, 0.0, np.zeros((6, 2)))
    with pytest.raises(ValueError, match="NaN"):
        displacement_at_turn(estimate, view, first, 0.0, np.full((2, 3), np.nan))


def test_model_command_offers_exactly_the_library_choices():
    import argparse

    from graspdens import views_cli
    from graspdens.multiview.fusion import REFINEMENTS, REGISTRATIONS

    parser = argparse.ArgumentParser()
    views_cli.add_parser(parser.add_subparsers())
    sub = parser._subparsers._group_actions[0].choices["model"]
    choices = {a.dest: tuple(a.choices) for a in sub._actions if a.choices}
    assert choices["registration"] == REGISTRATIONS
    assert choices["refinement"] == REFINEMENTS
