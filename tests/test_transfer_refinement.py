"""Alignment refinement (graspdens.learning.refine) and the settle along the approach
(graspdens.learning.settle), against geometry known exactly."""
from __future__ import annotations

import math

import numpy as np
import pytest

import graspdens as gd
from graspdens.conventions import compose_poses, quat_from_axis_angle, rotation_distance
from graspdens.grasp.density import approach_poses
from graspdens.learning.generalize import LearnedObject, Part, generalized_density
from graspdens.learning.refine import refine_alignment
from graspdens.learning.settle import settle_grasps, settled_density
from graspdens.learning.transfer import PartAlignment

DOWN = quat_from_axis_angle([1.0, 0.0, 0.0], math.pi)  # hand z (approach) along the world's −z


# ----------------------------------------------------------------------------- settle

def _plane(z0: float = 0.0, half: float = 0.1, step: float = 0.004) -> gd.R3S2Density:
    """A square of surface points at height ``z0``, outward normal +z."""
    g = np.arange(-half, half + 1e-12, step)
    xx, yy = np.meshgrid(g, g)
    pts = np.column_stack([xx.ravel(), yy.ravel(), np.full(xx.size, z0)])
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    return gd.R3S2Density(np.hstack([pts, nrm]), position_bandwidth=0.003, orientation_bandwidth=0.3)


def _down_grasps(heights, xy=(0.0, 0.0), spin_seed=0) -> np.ndarray:
    """Grasps above the plane approaching straight down, each with its own spin about the approach."""
    rng = np.random.default_rng(spin_seed)
    out = []
    for h in heights:
        spin = quat_from_axis_angle([0.0, 0.0, 1.0], rng.uniform(0, 2 * math.pi))
        out.append(compose_poses(np.r_[xy, h, DOWN], np.r_[0, 0, 0, spin]))
    return np.array(out)


def test_settle_puts_every_palm_at_the_standoff_above_a_plane_and_only_moves_along_the_approach():
    plane = _plane()
    heights = np.linspace(-0.008, 0.019, 28)  # inside the surface (≤ 8 mm deep) to 19 mm above it
    x = _down_grasps(heights)
    y = settle_grasps(x, plane, standoff=(0.001, 0.004), seed=1)
    # Palm height above the plane: the drawn stand-off, within [1, 4] mm.
    assert np.all((y[:, 2] >= 0.001 - 1e-12) & (y[:, 2] <= 0.004 + 1e-12))
    np.testing.assert_allclose(y[:, :2], x[:, :2], atol=1e-12)  # the approach is vertical: no sideways motion
    np.testing.assert_array_equal(y[:, 3:], x[:, 3:])  # orientation unchanged
    # Seeded: the same call gives the same stand-offs, another seed other ones.
    np.testing.assert_array_equal(settle_grasps(x, plane, seed=1), y)
    assert not np.array_equal(settle_grasps(x, plane, seed=2), y)


def test_settle_follows_a_tilted_approach_axis():
    plane = _plane()
    tilt = quat_from_axis_angle([0.0, 1.0, 0.0], 0.3)
    x = compose_poses(np.r_[0, 0, 0, tilt], np.r_[0, 0, 0.012, DOWN])[None]  # palm 12 mm up, tilted
    y = settle_grasps(x, plane, standoff=0.002)[0]
    z = gd.conventions.matrix_from_quat(x[0, 3:])[:, 2]
    moved = y[:3] - x[0, :3]
    # Parallel to the approach (a multiple of z), and the palm's nearest footprint point is 2 mm ahead.
    np.testing.assert_allclose(np.cross(moved, z), 0.0, atol=1e-12)
    pts = plane.positions - y[:3]
    axial = pts @ z
    lateral = np.linalg.norm(pts - axial[:, None] * z, axis=1)
    assert axial[lateral <= 0.0445].min() == pytest.approx(0.002, abs=1e-12)


def test_settle_leaves_grasps_aimed_at_nothing_or_too_far():
    plane = _plane()
    far = _down_grasps([0.05])                       # 50 mm above: beyond max_travel (20 mm)
    off = _down_grasps([0.003], xy=(0.5, 0.5))       # over no surface point at all
    up = compose_poses(np.r_[0, 0, 0.003, 1, 0, 0, 0], np.r_[0, 0, 0, 1, 0, 0, 0])[None]  # facing away
    for x in (far, off):
        np.testing.assert_array_equal(settle_grasps(x, plane), x)
    # Facing away from the plane with the palm 3 mm above it: the plane is behind the palm face,
    # within its depth, so the hand backs off until the plane is s ahead... of nothing: moves up
    # never more than max_travel.
    y = settle_grasps(up, plane, max_travel=0.02)
    assert abs(y[0, 2] - up[0, 2]) <= 0.02 + 1e-12


@pytest.mark.parametrize("grasps, kwargs, err, match", [
    (np.zeros((2, 6)), {}, ValueError, "shape"),
    (np.array([[0, 0, 0, 1, 0, 0, np.nan]]), {}, ValueError, "finite"),
    (np.array([[0, 0, 0, 1, 0, 0, 0.5]]), {}, ValueError, "non-unit quaternion"),
    (np.array([[0, 0, 0, 1, 0, 0, 0.0]]), {"standoff": (0.004, 0.001)}, ValueError, "standoff"),
    (np.array([[0, 0, 0, 1, 0, 0, 0.0]]), {"max_travel": -1.0}, ValueError, "max_travel"),
    (np.array([[0, 0, 0, 1, 0, 0, 0.0]]), {"palm_radius": float("nan")}, ValueError, "palm_radius"),
])
def test_settle_rejects_bad_input(grasps, kwargs, err, match):
    with pytest.raises(err, match=match):
        settle_grasps(grasps, _plane(), **kwargs)


def test_settled_density_keeps_weights_and_kernels():
    plane = _plane()
    d = gd.SE3Density(_down_grasps([0.01, 0.015]), [0.25, 0.75], position_bandwidth=0.001,
                      orientation_bandwidth=0.005)
    s = settled_density(d, plane, seed=3)
    np.testing.assert_allclose(s.weights, d.weights)
    assert (s.position_bandwidth, s.orientation_bandwidth) == (0.001, 0.005)
    np.testing.assert_array_equal(s.particles, settle_grasps(d.particles, plane, seed=3))
    with pytest.raises(TypeError, match="SE3Density"):
        settled_density(plane, plane)


# ----------------------------------------------------------------------------- refine

def _blob(seed: int, n: int = 300) -> LearnedObject:
    """A surface without symmetry: points on an ellipsoid with bumps, outward normals."""
    rng = np.random.default_rng(seed)
    u = rng.normal(size=(n, 3))
    u /= np.linalg.norm(u, axis=1, keepdims=True)
    axes = np.array([0.05, 0.035, 0.025])
    bump = 1 + 0.15 * np.sin(7 * u[:, 0]) * np.cos(5 * u[:, 1])
    pts = u * axes * bump[:, None]
    # Normals of the bumpy surface, numerically: the gradient of its implicit function.
    eps = 1e-6

    def f(p):
        r = np.linalg.norm(p / axes, axis=1)
        v = p / np.linalg.norm(p, axis=1, keepdims=True)
        return r - (1 + 0.15 * np.sin(7 * v[:, 0]) * np.cos(5 * v[:, 1]))

    grad = np.column_stack([(f(pts + eps * e) - f(pts - eps * e)) / (2 * eps) for e in np.eye(3)])
    nrm = grad / np.linalg.norm(grad, axis=1, keepdims=True)
    visual = gd.R3S2Density(np.hstack([pts, nrm]), position_bandwidth=0.003, orientation_bandwidth=0.3)
    grasp = gd.SE3Density(approach_poses(pts, nrm, standoff=0.002, seed=seed), position_bandwidth=0.001,
                          orientation_bandwidth=0.005)
    return LearnedObject("bumpy", visual, grasp)


@pytest.fixture(scope="module")
def bumpy() -> LearnedObject:
    return _blob(4)


def _whole(obj: LearnedObject) -> Part:
    return Part(obj.visual, obj.grasp, np.zeros(3), 1.0, obj.name)


def _perturbed(n: int, t: float, angle: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    axes = rng.normal(size=(n, 3))
    rot = np.array([quat_from_axis_angle(a, angle) for a in axes])
    return np.hstack([rng.normal(scale=t, size=(n, 3)), rot])


def test_refinement_takes_perturbed_poses_back_to_the_true_one(bumpy):
    part = _whole(bumpy)
    # Poses 3 mm / 0.1 rad (≈ 6°) off the identity, the errors measured on the built-in objects.
    poses = _perturbed(12, 0.003, 0.1, seed=5)
    al = PartAlignment(part, poses, np.ones(12), np.zeros(12), 5.0)
    r = refine_alignment(al, bumpy.visual, seed=1)
    assert r.refined and len(r.poses) == 12
    best = r.poses[np.argmax(r.weights)]
    assert np.linalg.norm(best[:3]) < 5e-4
    assert rotation_distance(best[3:], [1, 0, 0, 0]) < 0.02
    # Most refined poses converge (ICP from 6° on a bumpy surface without symmetry).
    err = np.array([rotation_distance(p[3:], [1, 0, 0, 0]) for p in r.poses])
    assert np.mean(err < 0.02) >= 0.75
    # The part's share in Eq. 5.7 is unchanged: the refined weights average the sample's Z.
    assert r.log_mass == pytest.approx(al.log_mass, abs=1e-9)


def test_refinement_keeps_the_top_poses_and_is_seeded(bumpy):
    part = _whole(bumpy)
    poses = _perturbed(30, 0.002, 0.05, seed=6)
    lik = np.linspace(0.1, 1.0, 30)
    al = PartAlignment(part, poses, lik, np.zeros(30), 5.0)
    r = refine_alignment(al, bumpy.visual, top=5, seed=2)
    assert len(r.poses) == 5
    r2 = refine_alignment(al, bumpy.visual, top=5, seed=2)
    np.testing.assert_array_equal(r.poses, r2.poses)
    np.testing.assert_array_equal(r.likelihood, r2.likelihood)


def test_refined_generalized_density_puts_grasps_back_on_the_object(bumpy):
    # The object's own grasps transferred onto itself: refined, they land where they came from.
    part = _whole(bumpy)
    h = generalized_density([part], bumpy.visual, refine=True, n=400, seed=3, n_proposals=300, n_refine=150)
    plain = generalized_density([part], bumpy.visual, n=400, seed=3, n_proposals=300, n_refine=150)

    def tilt(d):  # approach axis against the source grasp nearest in position (same grasp moved)
        from scipy.spatial import cKDTree

        _, j = cKDTree(bumpy.grasp.positions).query(d.positions)
        return np.array([rotation_distance(a, b) for a, b in zip(d.orientations, bumpy.grasp.orientations[j])])

    assert np.median(tilt(h)) < 0.02 < np.median(tilt(plain))


@pytest.mark.parametrize("kwargs, err, match", [
    ({"top": 0}, ValueError, "top"),
    ({"max_distance": 0.0}, ValueError, "max_distance"),
    ({"fine_bandwidths": 0.1}, TypeError, "fine_bandwidths"),
    ({"fine_bandwidths": (0.001, -1.0)}, ValueError, "fine_bandwidths"),
])
def test_refinement_rejects_bad_options(bumpy, kwargs, err, match):
    al = PartAlignment(_whole(bumpy), _perturbed(3, 0.001, 0.01, 0), np.ones(3), np.zeros(3), 5.0)
    with pytest.raises(err, match=match):
        refine_alignment(al, bumpy.visual, **kwargs)


def test_refinement_rejects_a_non_alignment_and_a_weightless_one(bumpy):
    with pytest.raises(TypeError, match="PartAlignment"):
        refine_alignment(np.zeros((3, 7)), bumpy.visual)
    al = PartAlignment(_whole(bumpy), _perturbed(3, 0.001, 0.01, 0), np.zeros(3), np.zeros(3), 5.0)
    with pytest.raises(ValueError, match="no pose of positive weight"):
        refine_alignment(al, bumpy.visual)
    with pytest.raises(TypeError, match="refine"):
        generalized_density([_whole(bumpy)], bumpy.visual, refine="yes")


def test_upright_refinement_recovers_a_yaw_and_shift_and_never_tilts(bumpy):
    from graspdens.conventions import matrix_from_quat

    part = _whole(bumpy)
    # The object moved by a known yaw and translation: the part's pose in it is that motion.
    yaw = quat_from_axis_angle([0, 0, 1.0], 0.4)
    truth = np.r_[0.01, -0.005, 0.003, yaw]
    moved = compose_poses(np.tile(truth, (len(bumpy.visual), 1)), np.c_[bumpy.visual.positions,
                                                                         np.tile([1.0, 0, 0, 0], (len(bumpy.visual), 1))])
    rot = matrix_from_quat(yaw)
    target = gd.R3S2Density(np.c_[moved[:, :3], bumpy.visual.particles[:, 3:] @ rot.T],
                            position_bandwidth=0.003, orientation_bandwidth=0.3)
    # Starting 3 mm and 0.1 rad (tilt included) off the truth.
    start = compose_poses(np.tile(truth, (8, 1)), _perturbed(8, 0.003, 0.1, seed=7))
    al = PartAlignment(part, start, np.ones(8), np.zeros(8), 5.0)
    r = refine_alignment(al, target, upright=True, seed=3)
    z = matrix_from_quat(r.poses[:, 3:])[:, :, 2]
    np.testing.assert_allclose(z, np.tile([0, 0, 1.0], (8, 1)), atol=1e-9)  # rotations about +z only
    best = r.poses[np.argmax(r.weights)]
    assert np.linalg.norm(best[:3] - truth[:3]) < 5e-4
    assert rotation_distance(best[3:], truth[3:]) < 0.01
    with pytest.raises(TypeError, match="upright"):
        refine_alignment(al, target, upright="yes")
