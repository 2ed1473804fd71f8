"""Convex parts of solids of revolution (graspdens.grasp.revolution): symmetric, tight, complete."""

import numpy as np
import pytest
from scipy.spatial import ConvexHull

from graspdens.grasp import assets_dir, load_object
from graspdens.grasp.revolution import OBJECT_SECTORS, hull_excess, profile_pieces, revolved_convex_parts

# A stemware-like closed (r, z) profile (m): foot, stem, a thin curved bowl wall, back to the axis.
_u = np.linspace(0.0, 1.0, 25)
_outer = np.column_stack([0.004 + 0.026 * np.sin(_u * np.pi / 2), 0.05 + 0.05 * _u])
_inner = np.column_stack([_outer[:, 0] - 0.003, _outer[:, 1] + 0.001])[::-1]
PROFILE = np.vstack([[[0, 0], [0.03, 0], [0.03, 0.004], [0.004, 0.006]], _outer, _inner,
                     [[0, 0.051 + 0.002]]])


def profile_area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def revolved_volume(p):
    """Pappus: V = 2π Σ over the polygon's signed triangle fan of area × centroid radius."""
    v = 0.0
    for a, b in zip(p, np.roll(p, -1, axis=0)):
        cross = a[0] * b[1] - b[0] * a[1]           # twice the signed area of (0, a, b)
        v += cross * (a[0] + b[0]) / 6.0            # area · r̄ with r̄ = (0 + a_r + b_r) / 3
    return abs(2 * np.pi * v)


def test_pieces_cover_the_profile_and_stay_within_the_tolerance():
    tol = 2e-4
    pieces = profile_pieces(PROFILE, tolerance=tol)
    # Pieces partition the region up to their hull excess: areas add up, above and near it.
    total = sum(profile_area(h) for h in pieces)
    area = profile_area(PROFILE)
    assert area <= total * (1 + 1e-9)
    perimeter = sum(np.sum(np.linalg.norm(np.diff(np.vstack([h, h[:1]]), axis=0), axis=1)) for h in pieces)
    assert total - area <= tol * perimeter
    # A curved wall needs several bands; a zero tolerance needs more (exact trapezoids).
    exact = profile_pieces(PROFILE, tolerance=0.0)
    assert 1 < len(pieces) < len(exact)


def test_hull_excess_of_an_l_shape_is_its_notch_depth():
    # Two stacked rectangles: [0, 2] x [0, 1] and [0, 1] x [1, 2]; their hull adds the triangle
    # (1, 1)-(2, 1)-(1, 2). Its farthest point from the L is the chord's middle (1.5, 1.5),
    # 0.5 from both arms (the corner (1, 1) is farther, 0.71, but it belongs to the L).
    lo = np.array([0.0, 1.0, 0.0, 2.0, 0.0, 2.0])    # (z0, z1, r_l0, r_r0, r_l1, r_r1)
    hi = np.array([1.0, 2.0, 0.0, 1.0, 0.0, 1.0])
    assert hull_excess([lo, hi], samples_per_edge=64) == pytest.approx(0.5, abs=1e-9)
    assert hull_excess([lo]) == 0.0


def inside_parts(parts, pts, tol):
    inside = np.zeros(len(pts), bool)
    for v, _ in parts:
        eq = ConvexHull(v).equations
        inside |= np.all(pts @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)
    return inside


def test_parts_are_symmetric_under_a_sector_turn():
    # The union of the parts is the same solid after a turn by one sector: a point strictly
    # inside stays inside (within 1e-9 m) when turned, both ways.
    sectors = 8
    parts = revolved_convex_parts(PROFILE, sectors=sectors, arc_samples=2)
    a = 2 * np.pi / sectors
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    rng = np.random.default_rng(3)
    pts = rng.uniform([-0.032, -0.032, 0.0], [0.032, 0.032, 0.102], size=(20000, 3))
    strict = inside_parts(parts, pts, -1e-9)
    assert 0.02 < strict.mean() < 0.5                       # the sample does probe the solid
    assert np.all(inside_parts(parts, pts[strict] @ R.T, 1e-9))
    assert np.all(inside_parts(parts, pts[strict] @ R, 1e-9))
    # A turn by half a sector is not a symmetry of the faceting, but moves the surface by less
    # than the chord sagitta r (1 − cos(π / sectors)) ≤ 2.3 mm here (r ≤ 30 mm).
    half = np.array([[np.cos(a / 2), -np.sin(a / 2), 0], [np.sin(a / 2), np.cos(a / 2), 0], [0, 0, 1]])
    sag = 0.030 * (1 - np.cos(np.pi / sectors))
    assert np.all(inside_parts(parts, pts[strict] @ half.T, sag))


def test_parts_volume_matches_pappus_within_the_chord_and_tolerance_bounds():
    parts = revolved_convex_parts(PROFILE)
    vol = sum(ConvexHull(v).volume for v, _ in parts)
    exact = revolved_volume(PROFILE)
    assert exact < vol < exact * 1.12


def test_parts_are_outward_wound_convex_hulls():
    for v, f in revolved_convex_parts(PROFILE, sectors=6)[:20]:
        c = v.mean(axis=0)
        n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
        assert np.all(np.einsum("ij,ij->i", n, v[f[:, 0]] - c) > 0)


@pytest.mark.parametrize("name", ["goblet", "wine_glass"])
def test_builtin_stemware_parts_are_tight(name):
    obj = load_object(name)
    mesh = obj.trimesh()
    vol = sum(ConvexHull(v).volume for v, _ in obj.parts)
    assert mesh.volume < vol < 1.10 * mesh.volume      # CoACD's parts held 31–41 % more


@pytest.mark.parametrize("name", ["goblet", "wine_glass"])
def test_builtin_stemware_is_built_with_its_sectors_and_keeps_their_symmetry(name):
    import json
    meta = json.loads((assets_dir() / "objects" / name / "meta.json").read_text())
    sectors, arc_samples = OBJECT_SECTORS[name]
    assert meta["decomposition"]["sectors"] == sectors
    assert meta["decomposition"]["arc_samples"] == arc_samples
    # Every part vertex turned by one sector lies in the union of the parts (the file holds
    # 6 decimals: within 2 µm), and the part count is a multiple of the sectors plus the few
    # parts on the axis (one per band that touches it).
    obj = load_object(name)
    v = np.unique(np.vstack([p for p, _ in obj.parts]), axis=0)
    v = v[np.random.default_rng(0).choice(len(v), size=min(len(v), 300), replace=False)]
    a = 2 * np.pi / sectors
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    assert np.all(inside_parts(obj.parts, v @ R.T, 2e-6))
    assert len(obj.parts) % sectors < 16


@pytest.mark.parametrize("bad, match", [
    (np.zeros((2, 2)), "n >= 3"),
    (np.array([[0, 0], [1, np.nan], [0, 1]]), "non-finite"),
    (np.array([[0, 0], [-1, 0.5], [0, 1]]), ">= 0"),
    (np.array([[0.1, 0], [1, 0.5], [0, 1]]), "on the axis"),
])
def test_bad_profiles_are_named(bad, match):
    with pytest.raises(ValueError, match=match):
        revolved_convex_parts(bad)


def test_bad_settings_are_named():
    with pytest.raises(ValueError, match="sectors"):
        revolved_convex_parts(PROFILE, sectors=2)
    with pytest.raises(ValueError, match="tolerance"):
        profile_pieces(PROFILE, tolerance=-1.0)
