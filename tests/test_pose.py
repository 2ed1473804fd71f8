"""Pose estimation and recognition (graspdens.pose) on small synthetic scenes, and the R³×S²
cross-correlation against an independent integral. Seeded; no timing assertions."""
from __future__ import annotations

import math

import numpy as np
import pytest

import graspdens as gd
from graspdens import scenes, visual
from graspdens.conventions import matrix_from_pose, quat_from_axis_angle, transform_points
from graspdens.pose import estimate_pose, recognize

trimesh = pytest.importorskip("trimesh")


def add_error(pose, truth, points):
    """ADD (metres): mean distance between model points moved by the two poses."""
    return float(np.linalg.norm(transform_points(pose, points) - transform_points(truth, points), axis=1).mean())


@pytest.fixture(scope="module")
def bunny(shared_data):
    from graspdens import io

    return io.read_mesh(shared_data / "scans" / "stanford-bunny.obj")


@pytest.fixture(scope="module")
def bunny_model(bunny):
    return visual.mesh_surface_model(bunny, seed=0)


def _scene(mesh, seed, clutter=None, occlusion=(0.35, 0.55)):
    # A Kinect view as in the benchmark (20 000 points), at milder occlusion: the test checks
    # that the estimator works, the benchmark how well.
    return scenes.make_cluttered_scene(mesh, seed=seed, clutter=clutter, occlusion_range=occlusion,
                                       n_clutter=(2, 3))


def _scene_model(scene, voxel):
    return visual.scene_model(scene.points, voxel=voxel, viewpoint=scene.camera_pose[:3])


# ----------------------------------------------------------------------------- pose recovery

@pytest.fixture(scope="module")
def bunny_scenes(bunny):
    return [_scene(bunny, seed) for seed in (101, 102, 103)]


def test_recovers_known_poses_in_cluttered_scenes(bunny, bunny_model, bunny_scenes):
    diameter = visual.cloud_diameter(bunny.vertices)
    voxel = visual.default_voxel(diameter)
    points = bunny_model.particles[:, :3]
    for sc in bunny_scenes:
        est = estimate_pose(bunny_model, _scene_model(sc, voxel), seed=7)
        err = add_error(est.pose, sc.pose_gt, points)
        # The benchmark's success criterion (ADD < 0.1 diameter), at moderate occlusion.
        assert err < 0.1 * diameter, f"occlusion {sc.occlusion:.2f}: ADD {err * 1e3:.1f} mm"
        assert est.chains.shape == (8, 7) and np.all(np.diff(est.chain_scores) <= 0)
        assert est.score == est.chain_scores[0]


def test_same_result_for_any_thread_count(bunny_model, bunny_scenes, bunny):
    scene = _scene_model(bunny_scenes[0], visual.default_voxel(visual.cloud_diameter(bunny.vertices)))
    runs = []
    for threads in (1, 2):
        gd.set_num_threads(threads)
        runs.append(estimate_pose(bunny_model, scene, seed=3, chains=4, steps=300, refine_steps=50))
    assert np.array_equal(runs[0].chains, runs[1].chains)
    assert np.array_equal(runs[0].chain_scores, runs[1].chain_scores)
    other = estimate_pose(bunny_model, scene, seed=4, chains=4, steps=300, refine_steps=50)
    assert not np.array_equal(other.chains, runs[0].chains)


# ----------------------------------------------------------------------------- recognition

def _box_like_milk():
    return trimesh.creation.box(extents=[0.07, 0.07, 0.2])


def _mug():
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    handle = trimesh.creation.box(extents=[0.05, 0.015, 0.06])
    handle.apply_translation([0.055, 0, 0.0])
    return trimesh.util.concatenate([body, handle])


def _isolated(mesh, seed):
    """A view of ``mesh`` alone with the support plane removed (labels −1), as a tabletop
    segmentation would deliver it: with the table kept, a box model sunk into the table plane
    explains as much of the scene as a partly visible object does, and nothing in the score
    (no free-space term) tells them apart."""
    sc = scenes.make_cluttered_scene(mesh, seed=seed, occlusion_range=(0.35, 0.7), n_clutter=(0, 0))
    return sc, sc.points[sc.labels != -1]


def test_recognize_picks_the_right_model_and_none_when_absent(bunny, bunny_model):
    voxel = visual.default_voxel(visual.cloud_diameter(bunny.vertices))
    # All models and scenes on the bunny's voxel grid, as recognize() assumes.
    models = {"bunny": bunny_model,
              "carton": visual.mesh_surface_model(_box_like_milk(), voxel=voxel),
              "mug": visual.mesh_surface_model(_mug(), voxel=voxel)}
    sc, points = _isolated(bunny, 101)
    rec = recognize(models, visual.scene_model(points, voxel=voxel, viewpoint=sc.camera_pose[:3]), seed=5)
    assert rec.best == "bunny", [(n, round(s, 3)) for n, s, _ in rec.ranking]
    assert len(rec.ranking) == 3 and rec.ranking[0][1] > 1.5 * rec.ranking[1][1]
    # The mug alone: the bunny model finds no good match.
    sc, points = _isolated(_mug(), 104)
    rec = recognize({"bunny": bunny_model}, visual.scene_model(points, voxel=voxel, viewpoint=sc.camera_pose[:3]),
                    seed=6)
    assert rec.best is None, [(n, round(s, 3)) for n, s, _ in rec.ranking]


# ----------------------------------------------------------------------------- cross-correlation

def fibonacci_sphere(n):
    i = np.arange(n) + 0.5
    z = 1 - 2 * i / n
    r = np.sqrt(1 - z * z)
    phi = i * math.pi * (3 - math.sqrt(5))
    return np.column_stack([r * np.cos(phi), r * np.sin(phi), z])


def brute_force_correlation(f, g, pose, n_grid=40_000):
    """``∫ f(y) g(x∘y) dy`` for Gaussian × axial-vMF mixtures, computed independently.

    Draws of ``f`` (the Monte Carlo side of Eq. 2.25) follow, per particle i, a position
    ``N(μᵢ, σ_f² I)`` and a direction of density ``½[vMF(n; νᵢ, κ_f) + vMF(n; −νᵢ, κ_f)]``,
    ``vMF = κ e^{κ n·ν} / (4π sinh κ)``. ``g`` is unnormalised:
    ``Σⱼ wⱼ e^{−|p−μⱼ|²/2σ_g²} (e^{−κ_g(1−n·νⱼ)} + e^{−κ_g(1+n·νⱼ)})``. The position integral is
    closed-form, ``(σ_g²/(σ_f²+σ_g²))^{3/2} e^{−|Rμᵢ+t−μⱼ|²/2(σ_f²+σ_g²)}``, the direction
    integral a Fibonacci-grid quadrature on S² (weight 4π/N each).
    """
    R, t = matrix_from_pose(pose)[:3, :3], np.asarray(pose[:3])
    fp, gp = f.particles, g.particles
    sf2, sg2 = f.position_bandwidth**2, g.position_bandwidth**2
    kf = 1 / (1 - math.cos(f.orientation_bandwidth))
    kg = 1 / (1 - math.cos(g.orientation_bandwidth))
    grid = fibonacci_sphere(n_grid)
    moved = grid @ R.T
    total = 0.0
    for wi, row in zip(f.weights, fp):
        mu = R @ row[:3] + t
        c = grid @ row[3:]
        f_dir = kf / (4 * math.pi * math.sinh(kf)) * np.cosh(kf * c)  # ½(vMF(ν) + vMF(−ν))
        for wj, col in zip(g.weights, gp):
            pos = (sg2 / (sf2 + sg2)) ** 1.5 * math.exp(-np.sum((mu - col[:3]) ** 2) / (2 * (sf2 + sg2)))
            a = moved @ col[3:]
            g_dir = np.exp(-kg * (1 - a)) + np.exp(-kg * (1 + a))
            total += wi * wj * pos * (4 * math.pi / n_grid) * float(np.sum(f_dir * g_dir))
    return total


def test_cross_correlation_matches_the_integral():
    rng = np.random.default_rng(8)

    def random_density(n, st, sr):
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return gd.R3S2Density(np.hstack([rng.normal(0, 0.01, (n, 3)), d]), rng.uniform(0.5, 1, n),
                              position_bandwidth=st, orientation_bandwidth=sr)

    f, g = random_density(3, 0.006, 0.4), random_density(4, 0.008, 0.3)
    q = quat_from_axis_angle([0.3, -0.5, 0.8], 0.4)
    poses = np.array([[0.002, -0.001, 0.003, *q], [0, 0, 0, 1, 0, 0, 0]])
    n = 200_000
    got = gd.cross_correlation(f, g, poses, n_samples=n, seed=9)
    for pose, value in zip(poses, got):
        expect = brute_force_correlation(f, g, pose)
        # Monte Carlo standard error from the spread of g at draws of f, plus g's truncation.
        y = f.sample(20_000, seed=10)
        moved = np.hstack([transform_points(pose, y[:, :3]), y[:, 3:] @ matrix_from_pose(pose)[:3, :3].T])
        se = g.evaluate(moved).std() / math.sqrt(n)
        assert abs(value - expect) < 4 * se + g.truncation_bound, (value, expect, se)
        assert expect > 10 * se  # the test has power: the value is far from zero


# ----------------------------------------------------------------------------- bad input

def test_bad_input(bunny_model):
    scene = bunny_model
    with pytest.raises(TypeError, match="model must be an R3S2Density"):
        estimate_pose(np.zeros((10, 6)), scene)
    with pytest.raises(ValueError, match="method"):
        estimate_pose(bunny_model, scene, method="slow")
    with pytest.raises(ValueError, match="chains"):
        estimate_pose(bunny_model, scene, chains=0)
    with pytest.raises(TypeError, match="unknown settings"):
        estimate_pose(bunny_model, scene, stepz=10)
    with pytest.raises(ValueError, match="recognize needs a non-empty dict"):
        recognize({}, scene)
    with pytest.raises(TypeError, match="seed"):
        estimate_pose(bunny_model, scene, seed=1.5)


# ----------------------------------------------------------------------------- command line

def test_pose_command_writes_json_and_png(shared_data, tmp_path):
    import json

    from graspdens.cli import main

    nuklei = shared_data / "nuklei"
    out, png = tmp_path / "pose.json", tmp_path / "overlay.png"
    rc = main(["pose", str(nuklei / "spray.ply"), str(nuklei / "spray_view.pcd"), "--units", "mm",
               "--out", str(out), "--image", str(png), "--seed", "1", "--chains", "2"])
    assert rc == 0 and png.stat().st_size > 10_000
    doc = json.loads(out.read_text())
    m = np.array(doc["matrix"])
    assert np.allclose(m, matrix_from_pose(doc["pose"])) and np.allclose(m[:3, :3] @ m[:3, :3].T, np.eye(3))
    assert doc["settings"]["voxel"] > 0 and doc["settings"]["model_units"] == "mm"
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
    assert main(["pose", str(tmp_path / "missing.ply"), str(nuklei / "spray_view.pcd")]) == 2
