"""Models learned from unregistered views (graspdens.multiview, SPEC §11): known answers from
views cut from meshes at known camera poses."""
from __future__ import annotations

import numpy as np
import pytest
import trimesh

from _data import SHARED_DATA
from graspdens.conventions import (matrix_from_pose, pose_from_matrix, quat_from_axis_angle, rotation_distance,
                                   transform_points)
from graspdens.multiview import learn_model
from graspdens.multiview.evaluate import coverage, surface_distances, visible_samples
from graspdens.multiview.icp import icp_point_to_plane
from graspdens.multiview.synthetic import mesh_views, relative_poses
from graspdens.scenes import CameraIntrinsics

BUNNY = SHARED_DATA / "scans" / "stanford-bunny.obj"
# A quarter-VGA camera: 4× fewer points than a Kinect, so that a fusion runs in seconds.
QVGA = CameraIntrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)


@pytest.fixture(scope="module")
def bunny():
    if not BUNNY.exists():
        pytest.skip(f"{BUNNY} not available")
    return trimesh.load(BUNNY, force="mesh")


@pytest.fixture(scope="module")
def fused(bunny):
    """Three bunny views 60° apart around one axis (known overlap) plus a view of a box."""
    a = np.radians([0.0, 60.0, 120.0])
    dirs = np.column_stack([np.cos(a), np.sin(a), np.full(3, 0.4)])
    views = mesh_views(bunny, 3, seed=3, intrinsics=QVGA, directions=dirs)
    box = trimesh.creation.box(extents=[0.12, 0.08, 0.16])
    other = mesh_views(box, 1, seed=4, intrinsics=QVGA)[0]
    voxel = 0.2 / 25
    # Few probe turns: the bunny is no body of revolution (keeps the global path quick).
    result = learn_model([v.points for v in views] + [other.points], voxel=voxel, seed=0, chains=4, turns=6)
    return views, result, voxel


def test_views_reregister_within_a_voxel(fused):
    views, result, voxel = fused
    truth = relative_poses(views)
    est = result.poses[:3]
    assert np.all(np.isfinite(est))
    np.testing.assert_allclose(est[0], [0, 0, 0, 1, 0, 0, 0], atol=1e-12)  # the first view is the frame
    # Translation of the sensor origin, ~0.6 m from the object: a 0.1° error moves it 1 mm.
    assert np.linalg.norm(est[:, :3] - truth[:, :3], axis=1).max() < voxel
    assert np.degrees(rotation_distance(est[:, 3:], truth[:, 3:])).max() < 2.0
    assert all(result.fits[i].accepted for i in range(3))


def test_view_of_another_object_is_rejected(fused):
    _, result, _ = fused
    assert result.rejected == [3]
    fit = result.fits[3]
    assert not fit.accepted and fit.reason
    assert np.isnan(result.poses[3]).all()
    assert 3 not in result.order


def test_fused_surface_lies_on_the_mesh(fused, bunny):
    views, result, voxel = fused
    particles = result.model.particles
    in_mesh = transform_points(views[0].camera_pose, particles[:, :3])
    d = surface_distances(bunny, in_mesh)
    assert d.mean() < 0.3 * voxel
    # Normals point outwards: moving along them leaves the (watertight enough) bunny.
    moved = transform_points(views[0].camera_pose, particles[:, :3] + 0.5 * voxel * particles[:, 3:])
    rot = matrix_from_pose(views[0].camera_pose)[:3, :3]
    outward = np.einsum("ij,ij->i", particles[:, 3:] @ rot.T, moved - in_mesh)
    assert np.mean(outward > 0) > 0.99
    seen = visible_samples(bunny, [v.camera_pose for v in views], count=4000)
    assert coverage(seen, in_mesh, voxel) > 0.9
    assert result.model.position_bandwidth == pytest.approx(voxel)


def test_icp_recovers_a_small_motion():
    rng = np.random.default_rng(0)
    mesh = trimesh.creation.icosphere(3, 0.05)
    mesh.vertices *= [1.0, 0.6, 1.4]  # an ellipsoid: no rotational symmetry
    pts, face = trimesh.sample.sample_surface(mesh, 4000, seed=1)
    nrm = mesh.face_normals[face]
    truth = np.concatenate([[0.004, -0.003, 0.002], quat_from_axis_angle(rng.normal(size=3), np.radians(4))])
    m = matrix_from_pose(truth)
    src = (pts - m[:3, 3]) @ m[:3, :3]  # truth maps src onto the target
    res = icp_point_to_plane(src, nrm @ m[:3, :3], pts, nrm, np.eye(4), max_distance=0.02)
    got = pose_from_matrix(res.matrix)
    assert np.linalg.norm(got[:3] - truth[:3]) < 1e-5
    assert np.degrees(rotation_distance(got[3:], truth[3:])) < 1e-3
    assert res.inlier_fraction == 1.0 and res.rms < 1e-6


def test_surface_distances_of_a_box_are_exact():
    box = trimesh.creation.box(extents=[0.2, 0.2, 0.2])
    pts = np.array([[0.0, 0.0, 0.13], [0.0, 0.0, 0.0], [0.12, 0.12, 0.0], [0.05, 0.0, 0.1]])
    expected = [0.03, 0.1, np.hypot(0.02, 0.02), 0.0]
    np.testing.assert_allclose(surface_distances(box, pts, samples=20000), expected, atol=1e-12)


@pytest.mark.parametrize("views, error, match", [
    ("a.pcd", TypeError, "sequence"),
    ([], ValueError, "between 1 and"),
    ([np.zeros((50, 2))], ValueError, r"shape \(n, 3\)"),
    ([np.full((50, 3), np.nan)], ValueError, "NaN"),
    ([np.zeros((5, 3))], ValueError, "at least"),
    (["a.pcd"], TypeError, "path"),
])
def test_bad_views_are_refused(views, error, match):
    with pytest.raises(error, match=match):
        learn_model(views)


def test_bad_settings_are_refused():
    pts = np.random.default_rng(0).normal(size=(100, 3))
    with pytest.raises(ValueError, match="voxel"):
        learn_model([pts], voxel=-1.0)
    with pytest.raises(ValueError, match="min_overlap"):
        learn_model([pts], min_overlap=0)
    with pytest.raises(ValueError, match="viewpoints"):
        learn_model([pts], viewpoints=np.zeros((2, 3)))
    with pytest.raises(TypeError, match="unknown settings"):
        learn_model([pts, pts], voxel=0.1, no_such_setting=1)


def test_a_single_view_is_its_own_model():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(500, 3)) * [0.05, 0.05, 0.002] + [0, 0, 0.5]
    r = learn_model([pts], voxel=0.01)
    assert r.rejected == [] and r.order == [0]
    np.testing.assert_allclose(r.poses, [[0, 0, 0, 1, 0, 0, 0]])
    # A plane in front of the sensor: normals face the sensor at the origin (-z).
    assert np.all(r.model.particles[:, 5] < 0)


def test_model_command_writes_model_report_and_image(fused, tmp_path, capsys):
    import json

    from graspdens import io, views_cli
    from graspdens.density import load_density

    views, _, voxel = fused
    paths = []
    for i, v in enumerate(views[:2]):
        paths.append(tmp_path / f"view{i}.ply")
        # A coloured object: every point the same orange (colours carry into the model).
        io.write_ply(paths[-1], v.points, colors=np.tile(np.array([230, 120, 20], np.uint8), (len(v.points), 1)))
    out, report, image = tmp_path / "model.npz", tmp_path / "report.json", tmp_path / "model.png"
    argv = [*map(str, paths), "--out", str(out), "--report", str(report), "--image", str(image),
            "--voxel", str(voxel)]
    assert views_cli.main(["model", *argv]) == 0
    assert "2 of 2 views fused" in capsys.readouterr().out
    model = load_density(out)
    assert len(model) > 100
    np.testing.assert_allclose(model.appearance, np.tile([230 / 255, 120 / 255, 20 / 255] * 2, (len(model), 1)),
                               atol=1e-9)
    rep = json.loads(report.read_text())
    assert rep["rejected"] == []
    truth = relative_poses(views[:2])
    # float32 PLY coordinates: the pose is the same to far below a voxel.
    assert np.linalg.norm(np.array(rep["views"][1]["pose"][:3]) - truth[1, :3]) < voxel
    assert image.stat().st_size > 1000


def _cylinder_with_handle(rng, axis, point, radius=0.04, height=0.1, n=3000):
    """Points and outward normals of a cylinder's side (axis ``axis`` through ``point``) plus
    a handle-like slab of points whose normals do not meet the axis."""
    axis = axis / np.linalg.norm(axis)
    u = np.cross(axis, [1.0, 0.0, 0.0] if abs(axis[0]) < 0.9 else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    w = np.cross(axis, u)
    phi = rng.uniform(0, 2 * np.pi, n)
    h = rng.uniform(0, height, n)
    radial = np.outer(np.cos(phi), u) + np.outer(np.sin(phi), w)
    pts = point + radius * radial + np.outer(h, axis)
    # Handle: a flat slab beside the body, facing sideways (normal along w).
    m = n // 10
    slab = point + np.outer(rng.uniform(radius, radius + 0.03, m), u) + np.outer(rng.uniform(0.03, 0.07, m), axis)
    return np.vstack([pts, slab]), np.vstack([radial, np.tile(w, (m, 1))])


def test_revolution_axis_is_recovered_despite_a_handle():
    from graspdens.multiview.revolution import fit_revolution_axis

    rng = np.random.default_rng(5)
    axis, point = np.array([0.3, -0.5, 0.8]), np.array([0.02, 0.01, 0.6])
    pts, nrm = _cylinder_with_handle(rng, axis, point)
    fit = fit_revolution_axis(pts, nrm)
    axis = axis / np.linalg.norm(axis)
    assert np.degrees(np.arccos(abs(fit.direction @ axis))) < 0.5
    off = (fit.point - point) - ((fit.point - point) @ axis) * axis   # distance between the lines
    assert np.linalg.norm(off) < 5e-4
    assert fit.rms < 1e-6      # the kept normals (the cylinder's) meet the axis exactly
    with pytest.raises(ValueError, match="shape"):
        fit_revolution_axis(pts, nrm[:10])


def test_free_space_counts_points_a_sensor_saw_through_or_past():
    from graspdens.multiview.measures import View, free_space

    # A ring (annulus) facing a sensor at the origin, 0.5 m away: rays hit it, the hole is
    # background the sensor saw past.
    g = np.linspace(-0.1, 0.1, 81)
    xy = np.array(np.meshgrid(g, g)).reshape(2, -1).T
    ring = xy[(np.hypot(*xy.T) > 0.04) & (np.hypot(*xy.T) < 0.1)]
    pts = np.column_stack([ring, np.full(len(ring), 0.5)])
    view = View(0, pts, np.tile([0.0, 0.0, -1.0], (len(pts), 1)), None, np.zeros(3))
    voxel = 0.005
    in_front = np.array([[0.07, 0.0, 0.4]])     # on a measured ray, 0.1 m before the surface
    behind = np.array([[0.07, 0.0, 0.6]])       # occluded: consistent with the view
    in_hole = np.array([[0.0, 0.0, 0.5]])       # no ray within 2 voxels: seen past
    outside = np.array([[0.3, 0.0, 0.5]])       # outside the view's cone of rays: unknown
    eye = np.eye(4)
    assert free_space(view, eye, in_front, voxel) == 1.0
    assert free_space(view, eye, behind, voxel) == 0.0
    assert free_space(view, eye, in_hole, voxel) == 1.0
    assert free_space(view, eye, in_hole, voxel, background=False) == 0.0
    assert free_space(view, eye, outside, voxel) == 0.0
    both = np.vstack([in_front, behind, in_hole, outside])
    assert free_space(view, eye, both, voxel) == pytest.approx(2 / 3)   # the outside one is not judged


def test_global_registration_places_handle_views_of_a_mug():
    """Three views of the built-in mug that all see its handle: the cylinder fits itself at
    any turn, only the handle (and the free space around it) decides; the global registration
    must recover the true turns (incremental registration, measured: view 1 rejected after a
    half-turned placement)."""
    from graspdens.grasp.objects import load_object

    mug = load_object("mug").trimesh()
    dirs = np.array([[0.19, -0.2, 0.96], [0.16, -0.82, 0.55], [0.88, -0.43, 0.23]])
    views = mesh_views(mug, 3, seed=0, intrinsics=QVGA, directions=dirs)
    voxel = 0.126 / 40
    result = learn_model([v.points for v in views], voxel=voxel, seed=0, chains=4, turns=12)
    assert result.rejected == []
    truth = relative_poses(views)
    assert np.degrees(rotation_distance(result.poses[:, 3:], truth[:, 3:])).max() < 2.0
    hyps = result.info["pair_hypotheses"]
    assert set(hyps) == {(0, 1), (0, 2), (1, 2)}
