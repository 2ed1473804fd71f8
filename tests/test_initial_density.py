"""Vision-based initial densities (graspdens.learning.initial*): geometry of the grasps, where
samples start, a small trial-based check, demonstrations' bandwidths, and bad input."""
from __future__ import annotations

import math

import numpy as np
import pytest
import trimesh
from scipy import stats

import graspdens as gd
from graspdens.conventions import matrix_from_quat
from graspdens.learning.initial import (DEFAULT_STANDOFF, object_initial_density, orient_outward,
                                        vision_density)
from graspdens.learning.initial_demos import demonstration_density, loo_bandwidths
from graspdens.learning.initial_edges import edge_density, mesh_edge_sides, object_edge_density

RADIUS = 0.05


def sphere_model(n: int = 2000, seed: int = 0, signs: bool = False) -> gd.R3S2Density:
    """Points on a sphere of radius RADIUS about the origin with outward (or random-sign) normals."""
    rng = np.random.default_rng(seed)
    nrm = rng.normal(size=(n, 3))
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    directions = nrm * rng.choice([-1.0, 1.0], size=(n, 1)) if signs else nrm
    return gd.R3S2Density(np.hstack([RADIUS * nrm, directions]), position_bandwidth=0.003,
                          orientation_bandwidth=0.3)


def spin_angles(rot: np.ndarray) -> np.ndarray:
    """Angle of each hand's x axis about its z axis, from a reference built from z alone."""
    z, x = rot[:, :, 2], rot[:, :, 0]
    helper = np.where(np.abs(z[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(helper, z)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(z, e1)
    return np.arctan2(np.einsum("ij,ij->i", x, e2), np.einsum("ij,ij->i", x, e1))


def rayleigh_bound(n: int, alpha: float = 1e-6) -> float:
    """Mean resultant length that uniform angles exceed with probability ≈ alpha: 2n R̄² ~ χ²₂."""
    return math.sqrt(-math.log(alpha) / n)


def winding_number(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """Generalised winding number (Jacobson et al. 2013): 1 inside a closed mesh, 0 outside."""
    out = np.zeros(len(points))
    tri = mesh.triangles
    for i in range(0, len(points), 256):
        a, b, c = (tri[None, :, k] - points[i:i + 256, None] for k in range(3))
        la, lb, lc = (np.linalg.norm(v, axis=-1) for v in (a, b, c))
        num = np.einsum("pfi,pfi->pf", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("pfi,pfi->pf", a, b) * lc + np.einsum("pfi,pfi->pf", b, c) * la
               + np.einsum("pfi,pfi->pf", c, a) * lb)
        out[i:i + 256] = np.arctan2(num, den).sum(axis=1) / (2 * np.pi)
    return out


# ----------------------------------------------------------------------------- surface grasps

def test_particles_approach_along_inward_normal_at_the_standoff():
    lo, hi = 0.001, 0.004
    d = vision_density(sphere_model(), n=3000, standoff=(lo, hi), seed=3)
    x = d.particles
    rot = matrix_from_quat(x[:, 3:])
    r = np.linalg.norm(x[:, :3], axis=1)
    # On a sphere the inward normal at the palm's foot points at the centre.
    np.testing.assert_allclose(np.einsum("ij,ij->i", rot[:, :, 2], -x[:, :3] / r[:, None]), 1.0, atol=1e-9)
    s = r - RADIUS
    assert s.min() >= lo - 1e-12 and s.max() <= hi + 1e-12
    # Stand-off uniform on [lo, hi]: Kolmogorov–Smirnov, seeded, false-alarm level 1e-4.
    assert stats.kstest((s - lo) / (hi - lo), "uniform").pvalue > 1e-4


def test_spin_about_the_approach_axis_is_uniform():
    d = vision_density(sphere_model(), n=4000, seed=5)
    phi = spin_angles(matrix_from_quat(d.particles[:, 3:]))
    bound = rayleigh_bound(len(phi))
    # First and second harmonics: a preferred spin, or a preferred axis (φ vs φ + π), would show.
    assert abs(np.mean(np.exp(1j * phi))) < bound
    assert abs(np.mean(np.exp(2j * phi))) < bound
    # Kuiper-like: the largest deviation of the empirical CDF on the circle (KS as a proxy).
    assert stats.kstest((phi + np.pi) / (2 * np.pi), "uniform").pvalue > 1e-4


def test_samples_stay_within_the_kernel_of_a_particle():
    d = vision_density(sphere_model(), n=2000, seed=1)
    s = d.sample(2000, seed=2)
    z = matrix_from_quat(s[:, 3:])[:, :, 2]
    # Tilt of the sample's approach from the inward normal under its palm. Small-angle model:
    # the orientation kernel's rotation vector has per-axis sd 2/√κ (≈ σ_r/√2), and the
    # position kernel moves the palm tangentially by σ_t per axis, turning the sphere's normal
    # by σ_t/R; the tilt is then Rayleigh with scale √((2/√κ)² + (σ_t/R)²), median 1.177·scale.
    tilt = np.arccos(np.clip(np.einsum("ij,ij->i", z, -s[:, :3] / np.linalg.norm(s[:, :3], axis=1)[:, None]),
                             -1, 1))
    scale = math.hypot(2 / math.sqrt(d.kappa), d.position_bandwidth / RADIUS)
    assert np.median(tilt) == pytest.approx(math.sqrt(2 * math.log(2)) * scale, rel=0.1)
    depth = np.linalg.norm(s[:, :3], axis=1) - RADIUS
    lo, hi = DEFAULT_STANDOFF
    # Along the normal: U[lo, hi] + N(0, σ_t²) — inside the sphere with probability p0.
    st = d.position_bandwidth
    u = np.linspace(lo, hi, 2001)
    p0 = float(np.mean(stats.norm.cdf(-u / st)))
    frac = float(np.mean(depth < 0))
    assert abs(frac - p0) < 5 * math.sqrt(p0 * (1 - p0) / len(s)) + 0.005


def test_outward_orientation_of_axial_normals():
    model = sphere_model(signs=True)
    p, n = model.particles[:, :3], model.particles[:, 3:]
    out = orient_outward(p, n, "centroid")
    assert np.all(np.einsum("ij,ij->i", out, p) > 0)
    view = np.array([0.0, 0.0, 1.0])  # far above: only the upper half faces it
    towards = orient_outward(p, n, view)
    assert np.all(np.einsum("ij,ij->i", towards, view - p) >= 0)
    assert orient_outward(p, n, None) is n
    d = vision_density(model, n=500, outward="centroid", seed=0)
    assert np.all(np.linalg.norm(d.particles[:, :3], axis=1) > RADIUS)


def test_seeded_and_deterministic():
    model = sphere_model()
    a = vision_density(model, n=300, seed=7).particles
    np.testing.assert_array_equal(a, vision_density(model, n=300, seed=7).particles)
    assert not np.array_equal(a, vision_density(model, n=300, seed=8).particles)


@pytest.fixture(scope="module")
def mug_density():
    return object_initial_density("mug", seed=0)


def test_samples_start_outside_the_mug(mug_density):
    mesh = gd.grasp.objects.load_object("mug").trimesh()
    s = mug_density.sample(600, seed=11)
    inside = winding_number(mesh, s[:, :3]) > 0.5
    # Flat-surface rate of U[1, 4] mm + N(0, 1 mm) below zero: ≈ 2.8 %; measured on this seed
    # 2.0 %. Curved and thin parts (rims, the handle) add a little: allow 5 % + 3 standard errors.
    p = 0.05
    assert inside.mean() <= p + 3 * math.sqrt(p * (1 - p) / len(s))
    # The particles themselves (palm centres) are all outside.
    assert not np.any(winding_number(mesh, mug_density.particles[:400, :3]) > 0.5)


def test_sampled_grasps_succeed_on_the_mug(mug_density):
    sim = gd.grasp.GraspSimulator("mug")
    results = sim.trials(mug_density.sample(300, seed=4), workers=1, progress=False)
    # Measured success of samples ≈ 5 % (2000 trials): P(no success in 300) ≈ 2e-7 at that rate.
    assert sum(r.success for r in results) > 0


# ----------------------------------------------------------------------------- edge grasps

def test_edge_grasps_of_a_box_are_across_the_edge_and_inside_its_dihedral():
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.08))
    model, sides = mesh_edge_sides(box)
    assert len(sides) == len(model) > 0
    d = edge_density(model, n=2000, sides=sides, seed=2)
    x = d.particles
    rot = matrix_from_quat(x[:, 3:])
    # Each grasp's edge particle: the model particle nearest to the palm (stand-off ≤ 4 mm,
    # particles ≈ 2.7 mm apart along an edge, so the nearest one lies on the grasp's edge).
    pm = model.particles
    dist = np.linalg.norm(x[:, None, :3] - pm[None, :, :3], axis=-1)
    nearest = dist.argmin(axis=1)
    t = pm[nearest, 3:]
    np.testing.assert_allclose(np.abs(np.einsum("ij,ij->i", rot[:, :, 0], t)), 1.0, atol=1e-9)  # x = ±t
    np.testing.assert_allclose(np.einsum("ij,ij->i", rot[:, :, 1], t), 0.0, atol=1e-9)  # closing ⊥ edge
    np.testing.assert_allclose(np.einsum("ij,ij->i", rot[:, :, 2], t), 0.0, atol=1e-9)  # approach ⊥ edge
    # Box edges are 90° convex: the palm direction u = −z lies on the quarter arc between the
    # two outward face normals, so it has non-negative components along both.
    u = -rot[:, :, 2]
    n1, n2 = sides[nearest, 0], sides[nearest, 1]
    assert np.all(np.einsum("ij,ij->i", u, n1) >= -1e-9) and np.all(np.einsum("ij,ij->i", u, n2) >= -1e-9)
    # Uniform along the arc: the angle from n1 is U[0, π/2].
    ang = np.arccos(np.clip(np.einsum("ij,ij->i", u, n1), -1, 1))
    assert stats.kstest(ang / (np.pi / 2), "uniform").pvalue > 1e-4
    # Palms start outside the box (their foot is on the edge, stand-off along u).
    assert np.all(np.any(np.abs(x[:, :3]) > box.extents / 2, axis=1))


def test_edge_grasps_without_sides_go_around_the_edge():
    t = np.tile([[0.0, 0, 1]], (500, 1))
    p = np.column_stack([np.zeros(500), np.zeros(500), np.linspace(0, 0.05, 500)])
    model = gd.R3S2Density(np.hstack([p + [0.03, 0, 0], t]), position_bandwidth=0.002, orientation_bandwidth=0.2)
    around = edge_density(model, n=3000, seed=1)
    z = matrix_from_quat(around.particles[:, 3:])[:, :, 2]
    np.testing.assert_allclose(z[:, 2], 0.0, atol=1e-9)
    phi = np.arctan2(z[:, 1], z[:, 0])
    assert abs(np.mean(np.exp(1j * phi))) < rayleigh_bound(len(phi))
    # With outward="centroid" on an edge ring around the z axis, palms face away from the axis.
    ang = np.linspace(0, 2 * np.pi, 400, endpoint=False)
    ring = np.column_stack([0.03 * np.cos(ang), 0.03 * np.sin(ang), np.zeros(400),
                            -np.sin(ang), np.cos(ang), np.zeros(400)])
    half = edge_density(gd.R3S2Density(ring, position_bandwidth=0.002, orientation_bandwidth=0.2),
                        n=1000, outward="centroid", seed=0)
    u = -matrix_from_quat(half.particles[:, 3:])[:, :, 2]
    radial = half.particles[:, :3] / np.linalg.norm(half.particles[:, :3], axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", u[:, :2], radial[:, :2]) >= -1e-9)


def test_object_edge_density_builds_for_a_builtin():
    d = object_edge_density("wine_glass", n=200, seed=0)
    assert len(d) == 200 and np.all(np.isfinite(d.particles))


# ----------------------------------------------------------------------------- demonstrations

def demo_poses(n: int = 40, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = rng.normal(0, 0.01, (n, 3)) + [0, 0, 0.05]
    axis = rng.normal(size=(n, 3))
    axis /= np.linalg.norm(axis, axis=1, keepdims=True)
    q = gd.conventions.quat_from_axis_angle(axis, np.abs(rng.normal(0, 0.1, n)))
    return np.hstack([t, q])


def test_leave_one_out_table_matches_an_independent_computation():
    x = demo_poses()
    grid_t, grid_r = np.array([0.003, 0.01]), np.array([0.05, 0.2])
    st, sr, table = loo_bandwidths(x, position_grid=grid_t, orientation_grid=grid_r)
    for a, s_t in enumerate(grid_t):
        for b, s_r in enumerate(grid_r):
            direct = sum(np.log(gd.SE3Density(np.delete(x, i, 0), position_bandwidth=s_t, orientation_bandwidth=s_r)
                                .evaluate(x[i:i + 1], normalized=True, method="linear")[0]) for i in range(len(x)))
            assert table[a, b] == pytest.approx(direct, rel=1e-9, abs=1e-6)
    a, b = np.unravel_index(np.argmax(table), table.shape)
    assert (st, sr) == (grid_t[a], grid_r[b])


def test_demonstration_density_bandwidths_follow_the_data_spread():
    tight = demonstration_density(demo_poses(60) * [0.3, 0.3, 0.3, 1, 1, 1, 1] + [0, 0, 0.035, 0, 0, 0, 0])
    wide = demonstration_density(demo_poses(60))
    assert tight.position_bandwidth < wide.position_bandwidth
    # Leave-one-out choices for a 1 cm Gaussian cloud of 60 points: a few mm, below the spread.
    assert 0.001 < wide.position_bandwidth < 0.01
    fixed = demonstration_density(demo_poses(), position_bandwidth=0.02, orientation_bandwidth=0.3)
    assert (fixed.position_bandwidth, fixed.orientation_bandwidth) == (0.02, 0.3)


# ----------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("kwargs, error", [
    (dict(n=0), ValueError), (dict(n=10**9), ValueError), (dict(n=2.5), TypeError), (dict(n=True), TypeError),
    (dict(standoff=(-0.001, 0.002)), ValueError), (dict(standoff=(0.004, 0.001)), ValueError),
    (dict(standoff=(0.0, math.nan)), ValueError), (dict(standoff="far"), TypeError),
    (dict(standoff=(0.001, 0.002, 0.003)), TypeError), (dict(standoff=0.5), ValueError),
    (dict(position_bandwidth=0.0), ValueError), (dict(position_bandwidth=math.inf), ValueError),
    (dict(orientation_bandwidth=4.0), ValueError), (dict(orientation_bandwidth=math.nan), ValueError),
    (dict(outward="inward"), ValueError), (dict(outward=[0.0, 1.0]), ValueError),
    (dict(outward=[0.0, math.nan, 1.0]), ValueError), (dict(seed=-1), ValueError), (dict(seed=1.5), TypeError),
])
def test_vision_density_rejects_bad_input(kwargs, error):
    with pytest.raises(error):
        vision_density(sphere_model(200), **kwargs)


def test_bad_models_sides_and_demonstrations():
    with pytest.raises(TypeError, match="R3S2Density"):
        vision_density(np.zeros((10, 6)))
    with pytest.raises(TypeError, match="R3S2Density"):
        edge_density(gd.SE3Density(demo_poses(5), position_bandwidth=0.01, orientation_bandwidth=0.1))
    model = sphere_model(50)
    with pytest.raises(ValueError, match="shape"):
        edge_density(model, sides=np.zeros((49, 2, 3)))
    with pytest.raises(ValueError, match="unit"):
        edge_density(model, sides=np.zeros((50, 2, 3)))
    with pytest.raises(ValueError, match="either"):
        edge_density(model, sides=np.tile([[[1.0, 0, 0], [0, 1.0, 0]]], (50, 1, 1)), outward="centroid")
    with pytest.raises(ValueError, match="at least 2"):
        demonstration_density(demo_poses(1))
    bad = demo_poses(5)
    bad[2, 3:] *= 2
    with pytest.raises(ValueError, match="unit"):
        demonstration_density(bad)
    with pytest.raises(ValueError, match="weights"):
        demonstration_density(demo_poses(5), np.array([1.0, -1, 1, 1, 1]))
    with pytest.raises(ValueError, match="edges"):
        mesh_edge_sides(trimesh.creation.icosphere(subdivisions=3))
