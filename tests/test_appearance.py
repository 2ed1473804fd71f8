"""The optional colour appearance factor of R³×S² densities and visual models (thesis Figure 3.2:
edge descriptors bear the colours of both sides of the edge). Every random draw is seeded."""
from __future__ import annotations

import pickle

import numpy as np
import pytest

import graspdens as gd
from graspdens import visual

trimesh = pytest.importorskip("trimesh")

SIGMA_C = 0.1


def random_density(n, seed, *, sigma_c=SIGMA_C, cols=6, kernel="gaussian"):
    rng = np.random.default_rng(seed)
    pos = rng.uniform(-0.05, 0.05, (n, 3))
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    col = rng.uniform(0, 1, (n, cols))
    d = gd.R3S2Density(np.hstack([pos, nrm]), rng.uniform(0.5, 1.5, n), position_bandwidth=0.01,
                       orientation_bandwidth=0.4, kernel=kernel, appearance=col, appearance_bandwidth=sigma_c)
    return d, col


def numpy_factor(c, q, sigma_c):
    """A = exp(−d²/(2σ_c²)) with d² the better of the two side pairings, all particles × queries."""
    c1, c2, q1, q2 = c[:, None, :3], c[:, None, 3:], q[None, :, :3], q[None, :, 3:]
    same = ((c1 - q1) ** 2).sum(-1) + ((c2 - q2) ** 2).sum(-1)
    swap = ((c1 - q2) ** 2).sum(-1) + ((c2 - q1) ** 2).sum(-1)
    return np.exp(-np.minimum(same, swap) / (2 * sigma_c**2))


def numpy_density(d, points, colours):
    """Σ wᵢ K̃ᵢ Aᵢ from the definitions (Gaussian × antipodal vMF pair, Eq. 2.16–2.20)."""
    p, w = d.particles, d.weights
    d2 = ((p[:, None, :3] - points[None, :, :3]) ** 2).sum(-1)
    a = np.abs(p[:, 3:] @ points[:, 3:].T)
    k = d.kappa
    geo = np.exp(-d2 / (2 * d.position_bandwidth**2)) * (np.exp(-k * (1 - a)) + np.exp(-k * (1 + a)))
    return (w[:, None] * geo * numpy_factor(d.appearance, colours, d.appearance_bandwidth)).sum(0)


# ----------------------------------------------------------------------------- the factor

def test_factor_matches_numpy_linear_and_tree_agree():
    d, _ = random_density(2000, 0)
    q, qc = random_density(300, 1)
    pts, col = q.particles, qc
    want = numpy_density(d, pts, col)
    lin = d.evaluate(pts, method="linear", appearance=col)
    tree = d.evaluate(pts, method="kdtree", appearance=col)
    np.testing.assert_allclose(lin, want, rtol=1e-10, atol=1e-300)
    # Truncation drops only terms below 2e^{−c²/2} of a peak (colour exponent included), and
    # weights sum to one: the documented bound holds unchanged.
    assert np.all(lin - tree >= -1e-12) and np.all(lin - tree <= d.truncation_bound + 1e-12)
    # A ≤ 1: colour only removes support; normalised values scale like the colour-blind ones.
    blind = d.evaluate(pts, method="linear")
    assert np.all(lin <= blind + 1e-15)
    norm = d.evaluate(pts, method="linear", appearance=col, normalized=True)
    np.testing.assert_allclose(norm, lin * np.exp(d.log_normalizer), rtol=1e-12)


def test_sides_of_an_edge_have_no_order_and_surface_colours_are_pairs():
    p = [[0, 0, 0, 0, 0, 1.0]]
    d = gd.R3S2Density(p, position_bandwidth=0.01, orientation_bandwidth=0.3,
                       appearance=[[1, 0, 0, 0, 0, 1]])
    at = [[0, 0, 0, 0, 0, 1.0]]
    assert d.evaluate(at, appearance=[[0, 0, 1, 1, 0, 0]])[0] == pytest.approx(d.evaluate(at)[0], rel=1e-15)
    # (n, 3) is one surface colour, stored as c₁ = c₂; then A = exp(−|Δc|²/σ_c²).
    s = gd.R3S2Density(p, position_bandwidth=0.01, orientation_bandwidth=0.3, appearance=[[0.5, 0.5, 0.5]])
    np.testing.assert_array_equal(s.appearance, [[0.5] * 6])
    assert s.appearance_bandwidth == gd.density.DEFAULT_APPEARANCE_BANDWIDTH == 0.1
    ratio = s.evaluate(at, appearance=[[0.6, 0.5, 0.5]])[0] / s.evaluate(at)[0]
    assert ratio == pytest.approx(np.exp(-0.01 / 0.01), rel=1e-12)


def test_nuklei_kernel_with_colour_is_exact_on_the_tree():
    d, _ = random_density(500, 2, kernel="nuklei")
    q, qc = random_density(100, 3)
    lin = d.evaluate(q.particles, method="linear", appearance=qc)
    tree = d.evaluate(q.particles, method="kdtree", appearance=qc)
    np.testing.assert_allclose(tree, lin, rtol=1e-12, atol=1e-300)


# ----------------------------------------------------------------------------- validation

@pytest.mark.parametrize("bad, match", [
    (np.full((4, 3), np.nan), "NaN"),
    (np.full((4, 3), 1.5), r"\[0, 1\]"),
    (np.full((4, 6), -0.1), r"\[0, 1\]"),
    (np.zeros((4, 4)), r"shape \(4, 3\).*\(4, 6\)"),
    (np.zeros(4), "shape"),
    (np.zeros((3, 3)), "3 rows but there are 4 particles"),
])
def test_bad_appearance_raises_value_error(bad, match):
    p = np.tile([0, 0, 0, 0, 0, 1.0], (4, 1))
    with pytest.raises(ValueError, match=match):
        gd.R3S2Density(p, position_bandwidth=0.01, orientation_bandwidth=0.3, appearance=bad)


@pytest.mark.parametrize("sc", [0.0, -0.1, np.nan, np.inf])
def test_bad_appearance_bandwidth_raises(sc):
    with pytest.raises(ValueError, match="appearance_bandwidth"):
        gd.R3S2Density([[0, 0, 0, 0, 0, 1.0]], position_bandwidth=0.01, orientation_bandwidth=0.3,
                       appearance=[[0.1, 0.2, 0.3]], appearance_bandwidth=sc)


def test_query_colours_are_validated():
    d, _ = random_density(10, 4)
    pts = d.particles[:2]
    with pytest.raises(ValueError, match="NaN"):
        d.evaluate(pts, appearance=[[np.nan] * 6, [0.5] * 6])
    with pytest.raises(ValueError, match="2 particles|2 points|rows"):
        d.evaluate(pts, appearance=[[0.5] * 6])
    with pytest.raises(ValueError, match="no appearance"):
        d.with_appearance(None).evaluate(pts, appearance=[[0.5] * 6] * 2)
    with pytest.raises(ValueError, match="without appearance"):
        gd.R3S2Density(pts, position_bandwidth=0.01, orientation_bandwidth=0.3, appearance_bandwidth=0.2)


# ----------------------------------------------------------------------------- preservation, files

def test_operations_keep_colours_and_files_round_trip(tmp_path):
    d, col = random_density(200, 5, sigma_c=0.07, cols=3)
    a = d.appearance
    np.testing.assert_array_equal(a, np.hstack([col, col]))
    np.testing.assert_array_equal(d.transformed([0.1, 0, 0, 0, 1, 0, 0]).appearance, a)
    w = d.with_bandwidths(position_bandwidth=0.02)
    np.testing.assert_array_equal(w.appearance, a)
    assert w.appearance_bandwidth == 0.07
    r = d.resample(150, seed=1)
    for row, c in zip(r.particles, r.appearance):
        i = np.flatnonzero((d.particles == row).all(axis=1))[0]
        np.testing.assert_array_equal(c, a[i])
    back = gd.load_density(d.save(tmp_path / "coloured.npz"))
    np.testing.assert_array_equal(back.appearance, a)
    assert back.appearance_bandwidth == 0.07
    np.testing.assert_array_equal(back.particles, d.particles)
    np.testing.assert_array_equal(back.weights, d.weights)
    again = pickle.loads(pickle.dumps(d))
    np.testing.assert_array_equal(again.appearance, a)
    assert again.appearance_bandwidth == 0.07
    blind = d.with_appearance(None)
    assert blind.appearance is None and blind.appearance_bandwidth is None
    assert gd.load_density(blind.save(tmp_path / "blind.npz")).appearance is None
    assert pickle.loads(pickle.dumps(blind)).appearance is None
    assert d.with_appearance(a[:, :3] * 0.5).appearance_bandwidth == 0.07


# ----------------------------------------------------------------------------- visual models

PALETTE = np.array([[230, 30, 30], [30, 200, 30], [30, 30, 230], [230, 230, 30], [30, 220, 220], [220, 30, 220]])


def coloured_cube(size=0.06):
    """A cube centred at the origin whose six faces have six different colours."""
    m = trimesh.creation.box(extents=[size] * 3)
    fn = m.face_normals
    axis = np.argmax(np.abs(fn), axis=1)
    side = axis * 2 + (fn[np.arange(len(fn)), axis] > 0)
    m.visual.face_colors = np.column_stack([PALETTE[side], np.full(len(side), 255)]).astype(np.uint8)
    return m


def test_mesh_and_edge_models_take_face_colours():
    m = coloured_cube()
    s = visual.mesh_surface_model(m, voxel=0.006)
    assert s.appearance is not None and s.appearance_bandwidth == 0.1
    # Face centres carry their face's colour exactly (no neighbouring face in their voxel).
    centre = np.abs(s.positions).max(axis=1) > 0.029
    inner = (np.sort(np.abs(s.positions), axis=1)[:, 1] < 0.02) & centre
    assert inner.sum() > 50
    pal = PALETTE / 255.0
    d = np.abs(s.appearance[inner, None, :3] - pal[None]).sum(-1).min(axis=1)
    assert d.max() < 1e-12
    e = visual.edge_model(m, spacing=0.005)
    assert len(e) == 12 * 12  # 12 edges of 6 cm, a particle every 5 mm
    pairs = {tuple(sorted(map(tuple, np.round(row.reshape(2, 3) * 255).astype(int)))) for row in e.appearance}
    assert len(pairs) == 12  # each cube edge separates a different pair of faces
    assert all(a != b for a, b in pairs)
    assert visual.edge_model(m, appearance=False).appearance is None
    assert visual.mesh_surface_model(trimesh.creation.box(), voxel=0.1).appearance is None
    with pytest.raises(ValueError, match="no colours"):
        visual.edge_model(trimesh.creation.box(), appearance=True)


def test_clouds_carry_voxel_mean_colours():
    rng = np.random.default_rng(3)
    pts = np.column_stack([rng.uniform(0, 0.1, (4000, 2)), np.zeros(4000)])
    rgb = np.where(pts[:, :1] < 0.05, [255, 0, 0], [0, 0, 255]).astype(np.uint8)
    cloud = gd.io.PointCloud(pts, np.tile([0, 0, 1.0], (4000, 1)), rgb)
    d = visual.surface_model(cloud, voxel=0.01)
    a = d.appearance
    left = d.positions[:, 0] < 0.05
    np.testing.assert_allclose(a[left], np.tile([1, 0, 0, 1, 0, 0], (left.sum(), 1)))
    np.testing.assert_allclose(a[~left], np.tile([0, 0, 1, 0, 0, 1], ((~left).sum(), 1)))
    assert visual.surface_model(cloud, voxel=0.01, appearance=False).appearance is None
    assert visual.surface_model(pts, voxel=0.01).appearance is None
    with pytest.raises(ValueError, match="no colours"):
        visual.surface_model(pts, voxel=0.01, appearance=True)
    scene = visual.scene_model(cloud, voxel=0.01, remove_plane=False)
    np.testing.assert_array_equal(scene.appearance, a)
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        visual.surface_model(pts, voxel=0.01, appearance=rgb.astype(float))


def test_segment_files_with_colours(tmp_path):
    f = tmp_path / "edges.txt"
    f.write_text("# x1 y1 z1 x2 y2 z2 r1 g1 b1 r2 g2 b2\n"
                 "0 0 0 100 0 0 255 0 0 0 0 255\n"
                 "0 0 0 0 50 0 0 255 0 0 255 0\n")
    seg, col = gd.io.read_segments(f, units="mm", return_colors=True)
    np.testing.assert_allclose(seg[0, 1], [0.1, 0, 0])
    np.testing.assert_allclose(col, [[1, 0, 0, 0, 0, 1], [0, 1, 0, 0, 1, 0]])
    np.testing.assert_array_equal(gd.io.read_segments(f, units="mm"), seg)
    f01 = tmp_path / "floats.txt"
    f01.write_text("0 0 0 1 0 0 0.5 0.25 0 1 1 1\n")
    np.testing.assert_allclose(gd.io.read_segments(f01, return_colors=True)[1], [[0.5, 0.25, 0, 1, 1, 1]])
    plain = tmp_path / "plain.txt"
    plain.write_text("0 0 0 1 0 0\n")
    assert gd.io.read_segments(plain, return_colors=True)[1] is None
    bad = tmp_path / "bad.txt"
    bad.write_text("0 0 0 1 0 0 300 0 0 0 0 0\n")
    with pytest.raises(ValueError, match="above 255"):
        gd.io.read_segments(bad, return_colors=True)
    d = visual.segment_model(seg, appearance=col, spacing=0.005)
    on_x = np.abs(d.orientations[:, 0]) > 0.999
    np.testing.assert_allclose(d.appearance[on_x], np.tile([1, 0, 0, 0, 0, 1], (on_x.sum(), 1)))
    np.testing.assert_allclose(d.appearance[~on_x], np.tile([0, 1, 0, 0, 1, 0], ((~on_x).sum(), 1)))
    with pytest.raises(ValueError, match="rows but there are 2"):
        visual.segment_model(seg, appearance=col[:1])


# ----------------------------------------------------------------------------- end to end

def qmul(a, b):
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def rotation_error(q1, q2):
    return 2 * np.arccos(min(1.0, abs(float(np.dot(q1, q2)))))


def cube_group():
    """The 24 rotations of the cube as quaternions (w, x, y, z)."""
    from scipy.spatial.transform import Rotation

    return Rotation.create_group("O").as_quat()[:, [3, 0, 1, 2]]


def random_truth(seed):
    from scipy.spatial.transform import Rotation

    q = Rotation.random(random_state=seed).as_quat()[[3, 0, 1, 2]]
    return np.concatenate([[0.3, -0.1, 0.05], q])


QUARTER_TURN_Z = np.array([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)])


@pytest.mark.parametrize("kind", ["surface", "edges"])
def test_colour_separates_symmetric_poses_that_geometry_cannot(kind):
    """Scene: an independent sample of the cube at a known pose. A quarter turn about the cube's
    z axis maps its geometry onto itself, so the colour-blind scores at truth and at the turned
    pose are equal up to sampling noise: surface samples (random) differ by 0.85 % (tolerance
    3 %), edge samples (regular spacing, symmetric sets) to rounding. With colour the turned pose
    keeps only the two faces on the turn axis in colour — about 1/3 of the surface score (measured
    ratio 3.1) — and no edge keeps its pair of side colours (score 0), hence a factor > 2."""
    m = coloured_cube()
    build = (lambda seed: visual.mesh_surface_model(m, voxel=0.006, seed=seed)) if kind == "surface" \
        else (lambda seed: visual.edge_model(m, spacing=0.004 + 0.0005 * seed))
    model = build(0)
    truth = random_truth(7)
    scene = build(1).transformed(truth)
    turned = np.concatenate([truth[:3], qmul(truth[3:], QUARTER_TURN_Z)])
    poses = np.stack([truth, turned])
    blind = gd.pose.pose_scores(model.with_appearance(None), scene.with_appearance(None), poses)
    colour = gd.pose.pose_scores(model, scene, poses)
    assert abs(blind[0] - blind[1]) < 0.03 * blind[0], blind
    assert colour[0] > 2.0 * colour[1], colour
    # Colour costs the true pose little: only particles near colour boundaries mix colours.
    assert colour[0] > 0.8 * blind[0]
    # Colour is used only when both carry it.
    np.testing.assert_array_equal(gd.pose.pose_scores(model, scene.with_appearance(None), poses), blind)
    cc = gd.cross_correlation(model, scene, poses, n_samples=2000, seed=0)
    assert cc[0] > 2.0 * cc[1]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_colour_recovers_the_pose_of_a_symmetric_cube(seed):
    """Colour-blind, every one of the cube's 24 symmetric poses explains the scene equally well and
    the estimate is one of them (rotation error modulo the group < 2°, rarely the true one); with
    face colours the true pose is the only good one and is found (< 2°: the fast preset ends with
    ICP, measured errors 0.04–0.07°; 2° leaves a wide margin yet is far below the 90° between
    symmetric poses)."""
    m = coloured_cube()
    model = visual.mesh_surface_model(m, voxel=0.006, seed=0)
    truth = random_truth(seed)
    scene = visual.mesh_surface_model(m, voxel=0.006, seed=100 + seed).transformed(truth)
    est = gd.estimate_pose(model, scene, seed=seed)
    assert np.degrees(rotation_error(est.pose[3:], truth[3:])) < 2.0
    assert np.linalg.norm(est.pose[:3] - truth[:3]) < 0.002
    blind = gd.estimate_pose(model.with_appearance(None), scene.with_appearance(None), seed=seed)
    sym = min(rotation_error(blind.pose[3:], qmul(truth[3:], g)) for g in cube_group())
    assert np.degrees(sym) < 2.0
