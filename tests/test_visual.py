"""Visual models (graspdens.visual): normals against analytic surfaces, voxel grids, mesh and
edge models, input validation. Every random draw is seeded."""
from __future__ import annotations

import math

import numpy as np
import pytest

import graspdens as gd
from graspdens import visual

trimesh = pytest.importorskip("trimesh")


def axial_error(n, ref):
    """Angle (radians) between axial directions: arccos |n · ref|."""
    return np.arccos(np.clip(np.abs(np.einsum("ij,ij->i", n, ref)), 0.0, 1.0))


def sphere_points(n, r, rng):
    v = rng.normal(size=(n, 3))
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    return r * v, v


# ----------------------------------------------------------------------------- normals

def test_normals_of_a_noise_free_plane_are_exact():
    rng = np.random.default_rng(0)
    p = np.column_stack([rng.uniform(-0.1, 0.1, (2000, 2)), np.zeros(2000)])
    n = visual.estimate_normals(p, k=16)
    assert np.abs(n[:, 2]).min() > 1 - 1e-9
    assert np.allclose(np.linalg.norm(n, axis=1), 1.0)


def test_normals_of_a_sphere_and_cylinder_are_radial():
    rng = np.random.default_rng(1)
    p, truth = sphere_points(4000, 0.05, rng)
    err = axial_error(visual.estimate_normals(p, k=16), truth)
    # A random k-NN patch (radius R ≈ 6 mm on a 5 cm sphere) is lopsided: its centroid sits off
    # the query point by ~R/√k, where the true normal differs by ~R/(r√k) ≈ 1.7°.
    assert np.degrees(np.median(err)) < 1.5 and np.degrees(err.max()) < 6.0

    theta, z = rng.uniform(0, 2 * np.pi, 4000), rng.uniform(-0.05, 0.05, 4000)
    radial = np.column_stack([np.cos(theta), np.sin(theta), np.zeros_like(theta)])
    p = np.column_stack([0.03 * radial[:, :2], z])
    err = axial_error(visual.estimate_normals(p, k=16), radial)
    assert np.degrees(np.median(err)) < 1.0
    # Points at the rims see a one-sided neighbourhood, still within a few degrees.
    assert np.degrees(np.percentile(err, 99)) < 5.0


def test_normal_noise_matches_least_squares_theory():
    """Plane with Gaussian noise σ along z: a least-squares plane through k points uniform on a
    disc of radius R has slope errors of std 2σ/(R√k) per axis (E[x²] = R²/4), so the tilt is
    Rayleigh with median 1.177 · 2σ/(R√k); R from the k-NN disc area πR²ρ = k."""
    rng = np.random.default_rng(2)
    n_pts, side, k = 20000, 0.2, 16
    rho = n_pts / side**2
    radius = math.sqrt(k / (math.pi * rho))
    medians, predicted = [], []
    for sigma in (0.0002, 0.0005, 0.001):
        p = np.column_stack([rng.uniform(0, side, (n_pts, 2)), rng.normal(0, sigma, n_pts)])
        n = visual.estimate_normals(p, k=k)
        inner = np.all((p[:, :2] > 2 * radius) & (p[:, :2] < side - 2 * radius), axis=1)
        medians.append(np.median(axial_error(n[inner], np.tile([0, 0, 1.0], (inner.sum(), 1)))))
        predicted.append(1.177 * 2 * sigma / (radius * math.sqrt(k)))
    medians, predicted = np.array(medians), np.array(predicted)
    assert np.all(np.diff(medians) > 0), "error must grow with noise"
    # The noise also moves the centroid and points cross the k-NN boundary: ±40 % on the model.
    assert np.all(np.abs(medians / predicted - 1) < 0.4), (medians, predicted)


def test_viewpoint_orients_normals_and_curvature():
    rng = np.random.default_rng(3)
    p, _ = sphere_points(2000, 0.05, rng)
    n, curv = visual.estimate_normals(p, viewpoint=[0, 0, 0], return_curvature=True)
    assert np.all(np.einsum("ij,ij->i", n, -p) > 0)  # all face the centre
    assert curv.shape == (2000,) and np.all((curv >= 0) & (curv < 0.05))
    n = visual.estimate_normals(p, viewpoint=[0, 0, 1.0])
    assert np.all(np.einsum("ij,ij->i", n, [0, 0, 1.0] - p) >= 0)


# ----------------------------------------------------------------------------- voxel grid

def test_voxel_downsample_is_the_cell_centroid():
    rng = np.random.default_rng(4)
    p = rng.uniform(-0.05, 0.05, (5000, 3))
    v = 0.01
    out = visual.voxel_downsample(p, v)
    # Independent grouping by cell key (grid anchored at the origin).
    keys = np.floor(p / v).astype(np.int64)
    uniq, inv = np.unique(keys, axis=0, return_inverse=True)
    expect = np.stack([np.bincount(inv.ravel(), p[:, c]) for c in range(3)], 1) / np.bincount(inv.ravel())[:, None]
    assert len(out) == len(uniq)
    order = np.lexsort(np.floor(out / v).astype(np.int64).T[::-1])
    assert np.allclose(out[order], expect, atol=1e-15)
    # A centroid stays in its (convex) cell, so down-sampling again changes nothing.
    assert np.allclose(visual.voxel_downsample(out, v), out, atol=0)


def test_voxel_normals_are_axial_means():
    rng = np.random.default_rng(5)
    p = np.column_stack([rng.uniform(0, 0.1, (4000, 2)), np.zeros(4000)])
    tilt = np.column_stack([rng.normal(0, 0.05, (4000, 2)), np.ones(4000)])
    tilt /= np.linalg.norm(tilt, axis=1, keepdims=True)
    signs = np.where(rng.random(4000) < 0.3, -1.0, 1.0)  # 30 % flipped: axial data
    pts, nrm = visual.voxel_downsample(p, 0.02, tilt * signs[:, None])
    # The plain mean of signed normals would shrink and wander; the axial mean stays on +z
    # (the majority sign) within the spread of ~160 tilts of 0.05 rad per cell.
    assert np.all(nrm[:, 2] > np.cos(0.03))
    assert np.allclose(np.linalg.norm(nrm, axis=1), 1.0)


def test_segment_plane_finds_the_table_under_clutter():
    rng = np.random.default_rng(7)
    normal = np.array([0.1, -0.2, 1.0]) / np.linalg.norm([0.1, -0.2, 1.0])
    u = np.cross(normal, [1.0, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    ab = rng.uniform(-0.3, 0.3, (3000, 2))
    table = ab[:, :1] * u + ab[:, 1:] * v + 0.05 * normal + rng.normal(0, 0.0005, (3000, 1)) * normal
    blob, _ = sphere_points(2000, 0.05, rng)  # 40 % of the points off the plane
    pts = np.vstack([table, blob + 0.12 * normal])
    n, d, inliers = visual.segment_plane(pts, 0.002, seed=1)
    assert abs(abs(n @ normal) - 1) < 1e-4 and abs(abs(d) - 0.05) < 1e-4
    # The threshold is 4σ of the noise: every table point in; the blob floats 2 cm above, all out.
    assert inliers[:3000].all() and not inliers[3000:].any()


# ----------------------------------------------------------------------------- models

def test_surface_model_defaults_scale_with_the_object():
    rng = np.random.default_rng(6)
    p, _ = sphere_points(20000, 0.05, rng)
    m = visual.surface_model(p)
    voxel = 0.1 / 40  # diameter 0.1 m
    assert isinstance(m, gd.R3S2Density)
    assert m.position_bandwidth == pytest.approx(voxel, rel=1e-3)
    assert m.orientation_bandwidth == visual.DEFAULT_ORIENTATION_BANDWIDTH
    parts = m.particles
    assert np.abs(np.linalg.norm(parts[:, :3], axis=1) - 0.05).max() < voxel
    # Occupied voxels on a sphere ≈ area / v² (within 2× for cells cut by the surface).
    assert 0.5 < len(m) / (4 * np.pi * 0.05**2 / voxel**2) < 2.5
    radial = parts[:, :3] / np.linalg.norm(parts[:, :3], axis=1, keepdims=True)
    assert np.degrees(np.median(axial_error(parts[:, 3:], radial))) < 2
    full = visual.surface_model(gd.io.PointCloud(p, normals=p / 0.05), voxel=0)
    assert len(full) == 20000


def test_mesh_surface_model_is_seeded_and_on_the_surface():
    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.05)
    a = visual.mesh_surface_model(sphere, seed=1)
    b = visual.mesh_surface_model(sphere, seed=1)
    assert np.array_equal(a.particles, b.particles)
    r = np.linalg.norm(a.particles[:, :3], axis=1)
    assert np.abs(r - 0.05).max() < 0.1 / 40
    radial = a.particles[:, :3] / r[:, None]
    assert np.degrees(axial_error(a.particles[:, 3:], radial).max()) < 8


def test_edge_model_of_a_cube():
    side, spacing = 0.1, 0.005
    m = visual.edge_model(trimesh.creation.box(extents=[side] * 3), spacing=spacing)
    parts = m.particles
    assert len(m) == 12 * round(side / spacing)
    on_edge = np.isclose(np.abs(parts[:, :3]), side / 2)
    assert np.all(on_edge.sum(axis=1) == 2)  # two coordinates on faces: a cube edge
    free = np.argmin(on_edge, axis=1)       # the coordinate along the edge
    assert np.allclose(np.abs(parts[np.arange(len(m)), 3 + free]), 1.0)
    # 12 edges × 20 particles, 4 edges along each axis.
    assert np.array_equal(np.bincount(free), [80, 80, 80])
    assert np.allclose(m.weights, 1 / len(m))


def test_feature_edges_of_open_and_smooth_meshes():
    square = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0.0]], [[0, 1, 2], [0, 2, 3]])
    assert len(visual.feature_edges(square)) == 4  # the boundary; the diagonal is flat
    with pytest.raises(ValueError, match="no edges sharper"):
        visual.edge_model(square, boundary=False)
    with pytest.raises(ValueError, match="no edges sharper"):
        visual.edge_model(trimesh.creation.icosphere(subdivisions=3))


# ----------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("call, err, match", [
    (lambda: visual.estimate_normals(np.zeros((10, 2))), ValueError, r"shape \(n, 3\)"),
    (lambda: visual.estimate_normals([[0, 0, np.nan]] * 5), ValueError, "NaN"),
    (lambda: visual.estimate_normals(np.eye(3), k=2), ValueError, r"k must be an integer in \[3, "),
    (lambda: visual.estimate_normals(np.eye(3), k=4), ValueError, "at least 4 points"),
    (lambda: visual.estimate_normals(np.eye(3), k=3.0), TypeError, "k must be an int"),
    (lambda: visual.estimate_normals("cloud.pcd"), TypeError, "path"),
    (lambda: visual.estimate_normals(np.eye(3), k=3, viewpoint=[0, 0]), ValueError, "viewpoint"),
    (lambda: visual.voxel_downsample(np.eye(3), 0.0), ValueError, "voxel"),
    (lambda: visual.voxel_downsample(np.eye(3), "1"), TypeError, "voxel"),
    (lambda: visual.voxel_downsample(np.eye(3), 1.0, normals=np.ones((2, 3))), ValueError, r"\(3, 3\)"),
    (lambda: visual.voxel_downsample(np.eye(3), 1.0, normals=np.zeros((3, 3))), ValueError, "zero-length"),
    (lambda: visual.surface_model(np.eye(3), normals=np.eye(3), orientation_bandwidth=4.0), ValueError, "radians"),
    (lambda: visual.surface_model(np.eye(3), normals=np.eye(3), position_bandwidth=-1), ValueError,
     "position_bandwidth"),
    (lambda: visual.scene_model(np.eye(3), voxel=None), TypeError, "voxel"),
    (lambda: visual.segment_plane(np.eye(3), -1.0), ValueError, "threshold"),
    (lambda: visual.segment_plane([[0, 0, 0], [1, 1, 1], [2, 2, 2.0]], 0.1), ValueError, "collinear"),
    (lambda: visual.mesh_surface_model(np.eye(3)), TypeError, "trimesh"),
    (lambda: visual.mesh_surface_model(trimesh.creation.box(), n_points=0), ValueError, "n_points"),
    (lambda: visual.edge_model(trimesh.creation.box(), feature_angle=4.0), ValueError, "feature_angle"),
])
def test_bad_input(call, err, match):
    with pytest.raises(err, match=match):
        call()


# ---------------------------------------------------------------- hostile inputs (issue 11)

def _grid(n=10):
    x, y = np.meshgrid(np.linspace(0, 0.1, n), np.linspace(0, 0.1, n))
    return np.c_[x.ravel(), y.ravel(), np.zeros(n * n)]


@pytest.mark.parametrize("bad", [_grid().astype(complex), _grid().astype(str), _grid().astype(object).astype(str)])
def test_non_real_points_are_type_errors(bad):
    with pytest.raises(TypeError, match="must be an array of real numbers"):
        visual.surface_model(bad)
    with pytest.raises(TypeError, match="must be an array of real numbers"):
        visual.estimate_normals(bad)


def test_too_small_a_spacing_or_voxel_is_refused_before_allocating():
    seg = np.array([[[0, 0, 0], [1.0, 0, 0]]])
    with pytest.raises(ValueError, match=r"spacing = 1e-12 m would place 1e\+12 particles"):
        visual.segment_model(seg, spacing=1e-12)
    box = trimesh.creation.box((0.1, 0.1, 0.1))
    with pytest.raises(ValueError, match="use a larger voxel"):
        visual.mesh_surface_model(box, voxel=1e-7)
    with pytest.raises(ValueError, match=r"iterations must be an integer in \[1, 1000000\]"):
        visual.segment_plane(_grid(), 0.01, iterations=10**12)


def test_a_model_bandwidth_outside_the_exact_range_is_refused():
    with pytest.raises(ValueError, match=r"orientation_bandwidth must lie in \["):
        visual.surface_model(_grid(), voxel=0.02, orientation_bandwidth=1e-9)
    with pytest.raises(TypeError, match="position_bandwidth must be a real number"):
        visual.surface_model(_grid(), voxel=0.02, position_bandwidth="0.01")
