"""Synthetic cluttered scenes: occlusion in range, ground truth consistent, determinism.

Scenes use a QVGA camera to keep the suite fast; the target is the Stanford bunny when the
shared data folder is present, else a procedural non-convex object (a mug-like union).
"""

from __future__ import annotations


import numpy as np
import pytest
import trimesh
from graspdens import scenes
from graspdens.conventions import matrix_from_pose
from scipy.spatial import cKDTree

from _data import SHARED_DATA as DATA

QVGA = scenes.CameraIntrinsics(320, 240, 262.5, 262.5, 159.5, 119.5)
NOISE = 0.001


def _procedural_target():
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    handle = trimesh.creation.box(extents=[0.05, 0.015, 0.06])
    handle.apply_translation([0.055, 0, 0.0])
    return trimesh.util.concatenate([body, handle])


@pytest.fixture(scope="module")
def target():
    path = DATA / "scans" / "stanford-bunny.obj"
    if path.exists():
        return trimesh.load(path, force="mesh", process=False)
    return _procedural_target()


@pytest.fixture(scope="module")
def surface(target):
    """Dense surface samples of the target (object frame) and their spacing."""
    pts, _ = scenes.sample_surface(target, 200_000, np.random.default_rng(0))
    return cKDTree(pts), np.sqrt(target.area / 200_000)


@pytest.fixture(scope="module")
def moderate(target):
    return scenes.make_cluttered_scene(target, seed=11, intrinsics=QVGA, noise=NOISE,
                                       n_points=8000, **scenes.SETTINGS["moderate"])


@pytest.fixture(scope="module")
def hard(target):
    return scenes.make_cluttered_scene(target, seed=12, intrinsics=QVGA, noise=NOISE,
                                       n_points=8000, **scenes.SETTINGS["hard"])


def _to_object(scene, pts):
    m = matrix_from_pose(scene.pose_gt)
    return (pts - m[:3, 3]) @ m[:3, :3]


@pytest.mark.parametrize("name, lo, hi", [("moderate", 0.55, 0.70), ("hard", 0.60, 0.90)])
def test_occlusion_in_range_and_scene_content(request, name, lo, hi):
    s = request.getfixturevalue(name)
    assert lo <= s.occlusion <= hi
    assert len(s) <= 8000 and s.points.shape == (len(s), 3)
    labels = set(np.unique(s.labels))
    assert {0, -1} <= labels and max(labels) >= 1          # target, support plane, clutter
    assert (s.labels == 0).sum() > 50
    if name == "hard":
        assert s.info["occluder"] and len(s.clutter_poses) >= 1


@pytest.mark.parametrize("name", ["moderate", "hard"])
def test_target_points_lie_on_posed_mesh(request, surface, name):
    """Ground truth: target points mapped by pose_gt⁻¹ lie on the model within the noise."""
    s = request.getfixturevalue(name)
    tree, spacing = surface
    d, _ = tree.query(_to_object(s, s.target_points))
    assert np.median(d) < NOISE + spacing
    assert np.quantile(d, 0.99) < 4 * NOISE + 2 * spacing
    # Clutter points are not on the target (they would be if the pose were wrong).
    far, _ = tree.query(_to_object(s, s.points[s.labels >= 1]))
    assert np.median(far) > 10 * NOISE


def _distance_to_mesh(mesh, pts):
    """Exact distance to the mesh for points on (or very near) it: nearest candidate triangle
    whose plane contains the point's foot; inf if no candidate does. Candidates: all triangles
    of a small mesh, else the 64 with the nearest centroids (the bunny's triangles are small)."""
    tri = mesh.triangles
    if len(tri) <= 2000:
        cand = np.broadcast_to(np.arange(len(tri)), (len(pts), len(tri)))
    else:
        _, cand = cKDTree(tri.mean(axis=1)).query(pts, k=64)
    a, b, c = tri[cand, 0], tri[cand, 1], tri[cand, 2]            # (n, k, 3)
    nrm = np.cross(b - a, c - a)
    nrm /= np.linalg.norm(nrm, axis=-1, keepdims=True)
    h = np.einsum("nkj,nkj->nk", pts[:, None, :] - a, nrm)
    foot = pts[:, None, :] - h[..., None] * nrm
    # Barycentric coordinates of the foot point.
    v0, v1, v2 = b - a, c - a, foot - a
    d00, d01, d11 = (np.einsum("nkj,nkj->nk", x, y) for x, y in ((v0, v0), (v0, v1), (v1, v1)))
    d20, d21 = np.einsum("nkj,nkj->nk", v2, v0), np.einsum("nkj,nkj->nk", v2, v1)
    den = d00 * d11 - d01 * d01
    v, w = (d11 * d20 - d01 * d21) / den, (d00 * d21 - d01 * d20) / den
    inside = (v >= -1e-6) & (w >= -1e-6) & (v + w <= 1 + 1e-6)
    return np.where(inside, np.abs(h), np.inf).min(axis=1)


def test_noise_free_points_exact(target):
    """Without noise every target point is on a triangle of the posed model (float32 mesh)."""
    s = scenes.make_cluttered_scene(target, seed=5, intrinsics=QVGA, noise=0.0)
    d = _distance_to_mesh(target, _to_object(s, s.target_points))
    assert d.max() < 1e-5
    table = s.points[s.labels == -1]
    np.testing.assert_allclose(table[:, 2], 0.0, atol=1e-6)  # support plane z = 0


@pytest.mark.parametrize("setting, seed", [("moderate", 21), ("hard", 22)])
def test_occlusion_matches_pixel_integration(target, setting, seed):
    """Mian's occlusion, estimated from visible surface samples, agrees with an independent
    estimate: the target area seen by the pixels, each covering r² cos³α / (fx fy |n·d|)."""
    s = scenes.make_cluttered_scene(target, seed=seed, noise=0.0, n_points=10**7,
                                    **scenes.SETTINGS[setting])   # every VGA hit is kept
    cam = s.in_camera_frame()
    on = cam.labels == 0
    r = np.linalg.norm(cam.points[on], axis=1)
    d = cam.points[on] / r[:, None]
    cos_n = np.abs(np.einsum("ij,ij->i", cam.normals[on], d))
    k = s.intrinsics
    seen = np.sum(r**2 * d[:, 2] ** 3 / (k.fx * k.fy) / np.maximum(cos_n, 0.05))
    assert abs((1.0 - seen / target.area) - s.occlusion) < 0.03


def test_camera_geometry(moderate):
    """Noise is along the rays: every point still projects onto its own pixel centre."""
    cam = moderate.in_camera_frame()
    uv, inside = QVGA.project(cam.points)
    assert inside.all()
    np.testing.assert_allclose(uv, moderate.pixels, atol=1e-6)
    # Normals are unit and face the camera.
    np.testing.assert_allclose(np.linalg.norm(cam.normals, axis=1), 1.0, atol=1e-9)
    assert (np.einsum("ij,ij->i", cam.normals, cam.points) < 0).all()
    # Poses re-expressed consistently: object points map to the same place in both frames.
    w2c = np.linalg.inv(matrix_from_pose(moderate.camera_pose))
    np.testing.assert_allclose(matrix_from_pose(cam.pose_gt),
                               w2c @ matrix_from_pose(moderate.pose_gt), atol=1e-9)


def test_deterministic_for_a_seed(target):
    a = scenes.make_cluttered_scene(target, seed=3, intrinsics=QVGA, n_points=3000)
    b = scenes.make_cluttered_scene(target, seed=3, intrinsics=QVGA, n_points=3000)
    c = scenes.make_cluttered_scene(target, seed=4, intrinsics=QVGA, n_points=3000)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.labels, b.labels)
    np.testing.assert_array_equal(a.pose_gt, b.pose_gt)
    assert a.occlusion == b.occlusion
    assert not np.array_equal(a.pose_gt, c.pose_gt)


def test_benchmark_scenes_stratified(target):
    ss = scenes.make_benchmark_scenes(target, "hard", 3, seed=2, intrinsics=QVGA, n_points=2000)
    bins = np.linspace(0.6, 0.9, 4)
    for i, s in enumerate(ss):
        assert bins[i] <= s.occlusion <= bins[i + 1]
        assert s.info["setting"] == "hard" and s.info["index"] == i


def test_bad_arguments(target):
    with pytest.raises(TypeError, match="trimesh"):
        scenes.make_cluttered_scene(np.zeros((3, 3)), seed=0)
    with pytest.raises(ValueError, match="occlusion_range"):
        scenes.make_cluttered_scene(target, occlusion_range=(0.8, 0.5), seed=0)
    with pytest.raises(ValueError, match="outside occlusion_range"):
        scenes.make_cluttered_scene(target, occlusion_target=0.95, seed=0)
    with pytest.raises(ValueError, match="n_points"):
        scenes.make_cluttered_scene(target, n_points=0, seed=0)
    with pytest.raises(ValueError, match="unknown setting"):
        scenes.make_benchmark_scenes(target, "impossible", 1)
    with pytest.raises(RuntimeError, match="no layout"):
        scenes.make_cluttered_scene(target, occlusion_range=(0.0, 0.01), max_tries=3, seed=0,
                                    intrinsics=QVGA)
