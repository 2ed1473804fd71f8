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
        # Verified candidates: the 8 chains' bests and the 8 best point-pair hypotheses, ordered
        # by their segment-coverage scores.
        assert est.chains.shape == (16, 7) and np.all(np.diff(est.chain_verification) <= 0)
        assert est.score == est.chain_scores[0] and est.verification == est.chain_verification[0]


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


def _verification_by_numpy(model, scene, poses):
    """Segment-coverage scores V computed independently (scipy kd-tree, connected components):
    segments join particles within 1.5 σ_t with normals within 10°; a moved model particle is
    explained by its nearest scene particle's segment within 1.5 σ_t and 1.5 σ_r;
    V = (1/m) Σ_s e_s min(1, u_s / |s|), u_s the distinct scene particles of s explaining."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    st, sr = scene.position_bandwidth, scene.orientation_bandwidth
    sp, sn = scene.particles[:, :3], scene.particles[:, 3:]
    tree = cKDTree(sp)
    pairs = tree.query_pairs(1.5 * st, output_type="ndarray")
    keep = np.abs(np.einsum("ij,ij->i", sn[pairs[:, 0]], sn[pairs[:, 1]])) >= math.cos(math.radians(10))
    pairs = pairs[keep]
    n = len(sp)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    labels = connected_components(graph, directed=False)[1]
    sizes = np.bincount(labels)
    out = []
    for pose in poses:
        T = matrix_from_pose(pose)
        p = model.particles[:, :3] @ T[:3, :3].T + T[:3, 3]
        nrm = model.particles[:, 3:] @ T[:3, :3].T
        d, j = tree.query(p, distance_upper_bound=1.5 * st)
        ok = np.isfinite(d)
        ok[ok] = np.abs(np.einsum("ij,ij->i", nrm[ok], sn[j[ok]])) >= math.cos(1.5 * sr)
        e = np.bincount(labels[j[ok]], minlength=len(sizes)).astype(float)
        u = np.bincount(labels[np.unique(j[ok])], minlength=len(sizes)).astype(float)
        out.append(np.sum(e * np.minimum(1.0, u / sizes)) / len(p))
    return np.array(out), labels


def test_pose_verification_matches_an_independent_computation(bunny, bunny_model, bunny_scenes):
    voxel = visual.default_voxel(visual.cloud_diameter(bunny.vertices))
    sc = bunny_scenes[1]
    scene = _scene_model(sc, voxel)
    rng = np.random.default_rng(11)
    # The truth, small perturbations of it, and poses elsewhere in the scene.
    poses = [sc.pose_gt]
    for k in range(6):
        axis = rng.normal(size=3)
        dq = quat_from_axis_angle(axis / np.linalg.norm(axis), 0.05 * k)
        from graspdens.conventions import quat_multiply

        poses.append(np.r_[sc.pose_gt[:3] + rng.normal(scale=0.004, size=3), quat_multiply(dq, sc.pose_gt[3:])])
    poses = np.array(poses)
    got, labels = gd.pose.pose_verification(bunny_model, scene, poses, return_segments=True)
    want, want_labels = _verification_by_numpy(bunny_model, scene, poses)
    np.testing.assert_allclose(got, want, rtol=1e-12, atol=1e-12)
    # The same partition of the scene (labels may be numbered differently).
    pairs = set(zip(labels.tolist(), want_labels.tolist()))
    assert len(pairs) == len(set(labels.tolist())) == len(set(want_labels.tolist()))
    # The truth explains the most; V is a fraction of the model.
    assert np.argmax(got) == 0 and 0.0 < got[0] <= 1.0


def test_verification_prefers_a_whole_small_surface_to_part_of_a_large_one():
    """A box whose true pose shows only half of one face, and a large plane elsewhere: laid on
    the plane, the box has one whole face supported — twice the supported fraction of the truth —
    but covers a small part of the plane's segment, so V prefers the truth (by the coverage
    ratio: 0.07 × 0.2 m face on a 0.5 × 0.5 m plane, ≈ 6 %)."""
    voxel = 0.005
    box = trimesh.creation.box(extents=[0.07, 0.07, 0.2])
    model = visual.mesh_surface_model(box, voxel=voxel, seed=0)
    rng = np.random.default_rng(0)
    face = np.c_[np.full(2000, 0.035), rng.uniform(-0.035, 0.035, 2000), rng.uniform(-0.1, 0.0, 2000)]
    plane = np.c_[rng.uniform(0.5, 1.0, 40000), rng.uniform(-0.25, 0.25, 40000), np.full(40000, -0.5)]
    normals = np.r_[np.tile([1.0, 0.0, 0.0], (len(face), 1)), np.tile([0.0, 0.0, 1.0], (len(plane), 1))]
    scene = visual.surface_model(np.r_[face, plane], normals, voxel=voxel)
    truth = np.array([0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0])
    # The −x face (0.07 × 0.2 m) down on the plane.
    lying = np.r_[[0.75, 0.0, -0.5 + 0.035], quat_from_axis_angle([0.0, 1.0, 0.0], -math.pi / 2)]
    poses = np.array([truth, lying])
    supported = gd.pose.pose_scores(model, scene, poses, saturation=0.5)
    v = gd.pose.pose_verification(model, scene, poses)
    assert supported[1] > 1.5 * supported[0], supported
    # The truth explains its whole segment: V is its supported fraction; lying: discounted.
    assert v[0] == pytest.approx(supported[0], rel=0.1) and v[1] < 0.1 * supported[1], (v, supported)
    assert v[0] > 5 * v[1]


# ----------------------------------------------------------------------------- recognition

def _box_like_milk():
    return trimesh.creation.box(extents=[0.07, 0.07, 0.2])


def _mug():
    body = trimesh.creation.cylinder(radius=0.04, height=0.1, sections=64)
    handle = trimesh.creation.box(extents=[0.05, 0.015, 0.06])
    handle.apply_translation([0.055, 0, 0.0])
    return trimesh.util.concatenate([body, handle])


def _tabletop(mesh, seed, keep_table):
    """A view of ``mesh`` alone on the table, with the support plane (labels −1) kept or removed
    as a tabletop segmentation would deliver it."""
    sc = scenes.make_cluttered_scene(mesh, seed=seed, occlusion_range=(0.35, 0.7), n_clutter=(0, 0))
    return sc, (sc.points if keep_table else sc.points[sc.labels != -1])


@pytest.mark.parametrize("keep_table", [False, True], ids=["table-removed", "table-kept"])
def test_recognize_picks_the_right_model_and_none_when_absent(bunny, bunny_model, keep_table):
    voxel = visual.default_voxel(visual.cloud_diameter(bunny.vertices))
    # All models and scenes on the bunny's voxel grid, as recognize() assumes.
    models = {"bunny": bunny_model,
              "carton": visual.mesh_surface_model(_box_like_milk(), voxel=voxel),
              "mug": visual.mesh_surface_model(_mug(), voxel=voxel)}
    sc, points = _tabletop(bunny, 101, keep_table)
    rec = recognize(models, visual.scene_model(points, voxel=voxel, viewpoint=sc.camera_pose[:3]), seed=5)
    assert rec.best == "bunny", [(n, round(s, 3)) for n, s, _ in rec.ranking]
    # With the table kept a box face lying along the table's edge keeps a little more support.
    margin = 1.3 if keep_table else 1.5
    assert len(rec.ranking) == 3 and rec.ranking[0][1] > margin * rec.ranking[1][1]
    # The mug alone: the bunny model finds no good match.
    sc, points = _tabletop(_mug(), 104, keep_table)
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
    verify = gd.pose.pose_verification
    with pytest.raises(TypeError, match="scene must be an R3S2Density"):
        verify(bunny_model, np.zeros((10, 6)), np.array([[0, 0, 0, 1.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="poses"):
        verify(bunny_model, scene, np.zeros((2, 6)))
    with pytest.raises(ValueError, match="unit"):
        verify(bunny_model, scene, np.array([[0, 0, 0, 2.0, 0, 0, 0]]))
    with pytest.raises(ValueError, match="finite|NaN"):
        verify(bunny_model, scene, np.array([[np.nan, 0, 0, 1.0, 0, 0, 0]]))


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
    assert doc["settings"]["colour"] is False  # the scene has colours, the spray model none
    # Verified candidates (2 chains + 8 hypotheses), best first by verification.
    assert len(doc["chain_verification"]) == 10 and doc["verification"] == max(doc["chain_verification"])
    assert not list(tmp_path.glob(".*"))  # no temporary file left behind
    assert main(["pose", str(tmp_path / "missing.ply"), str(nuklei / "spray_view.pcd")]) == 2


# ---------------------------------------------------------------- settings and sizes (issue 11)

def _plane_model(n=40, seed=0):
    rng = np.random.default_rng(seed)
    pts = np.c_[rng.uniform(-0.05, 0.05, (n, 2)), np.zeros(n)]
    return gd.R3S2Density(np.c_[pts, np.tile([0.0, 0.0, 1.0], (n, 1))], position_bandwidth=0.005,
                          orientation_bandwidth=0.3)


def test_a_model_too_small_for_a_pose_says_so():
    scene = _plane_model()
    one = gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=0.01, orientation_bandwidth=0.3)
    for method in ("fast", "reference"):
        with pytest.raises(ValueError, match="the model has 1 particle: pose estimation needs at least 2"):
            estimate_pose(one, scene, method=method)
    with pytest.raises(ValueError, match="the scene has 1 particle"):
        estimate_pose(scene, one)
    stacked = gd.R3S2Density([[0, 0, 0, 0, 0, 1]] * 3, position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match="all lie at one point") as e:
        estimate_pose(stacked, scene)
    assert "local_position" not in str(e.value)


@pytest.mark.parametrize("setting, value, exc, match", [
    ("refine_steps", -1, ValueError, r"refine_steps must be an integer in \[0, 10000000\], got -1"),
    ("chains", 10**12, ValueError, r"chains must be an integer in \[1, 1024\]"),
    ("chains", 0, ValueError, r"chains must be an integer in \[1, 1024\]"),
    ("chains", 2**64, ValueError, "chains must be an integer"),
    ("steps", 2.5, TypeError, "steps must be an int"),
    ("steps", True, TypeError, "steps must be an int"),
    ("model_points", "10", TypeError, "model_points must be an int"),
    ("icp_iterations", 10**5, ValueError, r"icp_iterations must be an integer in \[0, 10000\]"),
    ("anchors", -5, ValueError, "anchors must be an integer"),
    ("saturation", "0.5", TypeError, "saturation must be a real number"),
    ("temperature", (1.0,), TypeError, "temperature must be a pair"),
    ("temperature", ("a", 1.0), TypeError, "temperature must be a real number"),
    ("verify", 1, TypeError, "verify must be a bool"),
    ("proposals", 3, TypeError, "proposals must be a str"),
    ("partners", 0, ValueError, r"partners must be an integer in \[1, 10000\], got 0"),
    ("model_references", 0, ValueError, "model_references must be an integer in"),
    ("rank_points", 1.5, TypeError, "rank_points must be an int"),
    ("fine_rank_points", 0, ValueError, "fine_rank_points must be an integer in"),
    ("verified_hypotheses", -1, ValueError, "verified_hypotheses must be an integer in"),
    ("canonical_partner_sign", "yes", TypeError, "canonical_partner_sign must be a bool"),
])
def test_pose_settings_are_validated_with_precise_messages(setting, value, exc, match):
    m = _plane_model()
    with pytest.raises(exc, match=match):
        estimate_pose(m, m, **{setting: value})


def test_pose_count_limits_match_the_core():
    from graspdens.pose import COUNT_LIMITS

    assert COUNT_LIMITS["chains"] == (1, 1024)
    assert set(COUNT_LIMITS) == {"chains", "steps", "model_points", "screen_points", "refine_steps", "anchors",
                                 "pool_size", "icp_iterations", "model_references", "partners", "rank_points",
                                 "fine_rank_points", "verified_hypotheses"}


def test_an_unknown_preset_is_refused_with_the_known_ones():
    m = _plane_model()
    with pytest.raises(ValueError, match="method must be one of 'fast', 'thorough', 'reference', got 'quick'"):
        estimate_pose(m, m, method="quick")


def test_stage_seconds_account_for_the_search(bunny_model, bunny_scenes, bunny):
    """Each stage's wall time is reported, non-negative, and together they fit within the call."""
    scene = _scene_model(bunny_scenes[0], visual.default_voxel(visual.cloud_diameter(bunny.vertices)))
    est = estimate_pose(bunny_model, scene, seed=3, chains=2, steps=100, refine_steps=20)
    stages = est.stage_seconds
    assert list(stages) == ["setup", "voting", "ranking", "annealing", "refinement", "polish"]
    assert all(v >= 0.0 for v in stages.values())
    assert sum(stages.values()) <= est.seconds


def test_fast_matches_thorough_on_the_true_pose(bunny, bunny_model, bunny_scenes):
    """The ``fast`` preset's table holds one sign per partner normal where ``thorough`` holds both
    (and ``fast`` skips the greedy refinement that ICP supersedes):
    the true correspondences vote alike, so both find the pose (ADD < 0.1 D) and their estimates
    agree to within the ICP's precision (a few millimetres, ≪ the success threshold)."""
    diameter = visual.cloud_diameter(bunny.vertices)
    voxel = visual.default_voxel(diameter)
    points = bunny_model.particles[:, :3]
    sc = bunny_scenes[1]
    scene = _scene_model(sc, voxel)
    fast = estimate_pose(bunny_model, scene, seed=5, method="fast")
    thorough = estimate_pose(bunny_model, scene, seed=5, method="thorough")
    for est in (fast, thorough):
        assert add_error(est.pose, sc.pose_gt, points) < 0.1 * diameter
    assert add_error(fast.pose, thorough.pose, points) < 0.5 * voxel
    # The thorough preset is the fast one with both partner signs, 600 steps and the greedy
    # refinement of the two best chains, nothing else.
    again = estimate_pose(bunny_model, scene, seed=5, method="fast", canonical_partner_sign=False, steps=600,
                          refine_steps=300)
    assert again.pose.tolist() == thorough.pose.tolist()
