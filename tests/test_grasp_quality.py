"""Ferrari–Canny ε against independent derivations (analytic values, brute-force facet
enumeration of the 6-D hull, and a generic QP for the distance to the hull)."""

import itertools

import numpy as np
import pytest
from scipy.optimize import minimize

from graspdens.grasp import contact_wrenches, ferrari_canny
from graspdens.grasp.quality import min_norm_point


# ----------------------------------------------------------------- independent references

def cone_wrenches(points, normals, mu, center, radius, edges):
    """Friction-cone edge wrenches written out from the documented definition, one contact and
    one edge at a time: t1 = n × e_k / |n × e_k| with e_k the axis least aligned with n."""
    out = []
    for p, n, m in zip(points, normals, np.broadcast_to(mu, (len(points),))):
        n = np.asarray(n, float) / np.linalg.norm(n)
        e = np.eye(3)[int(np.argmin(np.abs(n)))]
        t1 = np.cross(n, e)
        t1 /= np.linalg.norm(t1)
        t2 = np.cross(n, t1)
        for j in range(edges):
            phi = 2 * np.pi * j / edges
            f = n + m * (np.cos(phi) * t1 + np.sin(phi) * t2)
            out.append(np.concatenate([f, np.cross(np.asarray(p) - center, f) / radius]))
    return np.array(out)


def eps_by_facet_enumeration(W, tol=1e-9):
    """ε for an origin inside conv(W): min distance to the supporting hyperplanes spanned by
    every 6 affinely independent points (each such hyperplane is a facet's)."""
    combos = np.array(list(itertools.combinations(range(len(W)), 6)))
    P = W[combos]
    D = P[:, 1:, :] - P[:, :1, :]
    _, s, vt = np.linalg.svd(D)
    ok = s[:, -1] > 1e-7                      # rank 5: the 6 points span a hyperplane
    n = vt[ok, -1, :]
    b = -np.einsum("kj,kj->k", n, P[ok, 0, :])
    vals = W @ n.T + b                        # (m, k)
    flip = vals.max(axis=0) > tol
    n[flip], b[flip], vals[:, flip] = -n[flip], -b[flip], -vals[:, flip]
    support = vals.max(axis=0) <= tol
    assert support.any()
    dist = -b[support]                        # origin's distance (positive = inner side)
    assert np.all(dist > -tol), "origin outside: use dist_to_hull instead"
    return float(dist.min())


def dist_to_hull(W):
    """Distance of the origin to conv(W) by a generic constrained QP (SLSQP)."""
    m = len(W)
    res = minimize(lambda lam: np.sum((lam @ W) ** 2), np.full(m, 1.0 / m),
                   jac=lambda lam: 2 * W @ (lam @ W), bounds=[(0, None)] * m,
                   constraints=[{"type": "eq", "fun": lambda lam: lam.sum() - 1}],
                   method="SLSQP", options=dict(ftol=1e-16, maxiter=2000))
    return float(np.sqrt(max(res.fun, 0.0)))


def sphere_points(dirs, r=0.04):
    d = np.asarray(dirs, float)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    return r * d, -d          # contacts on the sphere, normals pointing to its centre


# ----------------------------------------------------------------------------- wrenches

def test_wrenches_match_definition():
    rng = np.random.default_rng(0)
    p = rng.normal(size=(4, 3)) * 0.05
    n = rng.normal(size=(4, 3))
    c = np.array([0.01, -0.02, 0.03])
    W = contact_wrenches(p, n, friction=0.4, center=c, radius=0.07, edges=8)
    ref = cone_wrenches(p, n, 0.4, c, 0.07, 8)
    assert W.shape == (32, 6)
    np.testing.assert_allclose(W, ref, atol=1e-12)
    un = n / np.linalg.norm(n, axis=1, keepdims=True)
    for i in range(4):
        f = W[8 * i:8 * i + 8, :3]
        np.testing.assert_allclose(f @ un[i], 1.0, atol=1e-12)   # unit normal component
        np.testing.assert_allclose(np.linalg.norm(f - un[i], axis=1), 0.4, atol=1e-12)


# ------------------------------------------------------------------------ analytic cases

@pytest.mark.parametrize("mu", [0.0, 0.3, 1.0])
def test_two_antipodal_contacts_cannot_resist_axial_torque(mu):
    # All wrenches have zero torque about the contact axis: the hull is flat, ε = 0.
    p, n = sphere_points([[1, 0, 0], [-1, 0, 0]])
    eps = ferrari_canny(p, n, friction=mu, center=np.zeros(3), radius=0.04)
    assert abs(eps) <= 1e-6
    assert eps <= 0


def test_single_frictionless_contact_is_unit_distance_away():
    # μ = 0: every cone edge is the same wrench (n, 0) with |n| = 1, so ε = −1 exactly.
    p, n = sphere_points([[0, 0, 1]])
    assert abs(ferrari_canny(p, n, friction=0.0, center=np.zeros(3), radius=0.04) + 1.0) <= 1e-9


def test_single_frictionless_contact_with_lever_arm():
    # Contact at (ρ, 0, 0) pushing along +y: w = (0, 1, 0, 0, 0, 1): ε = −√2.
    eps = ferrari_canny([[0.05, 0, 0]], [[0, 1, 0]], friction=0.0, center=np.zeros(3), radius=0.05)
    assert abs(eps + np.sqrt(2)) <= 1e-9


def test_one_sided_grasp_is_not_force_closure():
    # Three contacts on the top cap pushing down with little friction: nothing pushes up.
    p, n = sphere_points([[0.1, 0, 1], [-0.05, 0.09, 1], [-0.05, -0.09, 1]])
    eps = ferrari_canny(p, n, friction=0.2, center=np.zeros(3), radius=0.04)
    W = cone_wrenches(p, n, 0.2, np.zeros(3), 0.04, 8)
    assert eps < 0
    assert abs(eps + dist_to_hull(W)) <= 1e-6


# ------------------------------------------------------------ facet enumeration (inside)

def test_three_contacts_on_equator():
    a = 2 * np.pi * np.arange(3) / 3
    p, n = sphere_points(np.stack([np.cos(a), np.sin(a), np.zeros(3)], 1))
    eps = ferrari_canny(p, n, friction=0.5, center=np.zeros(3), radius=0.04)
    ref = eps_by_facet_enumeration(cone_wrenches(p, n, 0.5, np.zeros(3), 0.04, 8))
    assert ref > 0
    assert abs(eps - ref) <= 1e-6


def test_tetrahedral_contacts_four_edges():
    dirs = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]])
    p, n = sphere_points(dirs, r=0.05)
    eps = ferrari_canny(p, n, friction=0.4, center=np.zeros(3), radius=0.05, edges=4)
    ref = eps_by_facet_enumeration(cone_wrenches(p, n, 0.4, np.zeros(3), 0.05, 4))
    assert ref > 0
    assert abs(eps - ref) <= 1e-6


def test_random_configurations_against_independent_references():
    rng = np.random.default_rng(42)
    seen_inside = seen_outside = 0
    for _ in range(12):
        dirs = rng.normal(size=(3, 3))
        p, n = sphere_points(dirs, r=0.03)
        # Perturb normals so that they no longer pass through the centre (torques from
        # normal forces too), and move the torque reference off the sphere centre.
        n = n + 0.3 * rng.normal(size=(3, 3))
        mu = rng.uniform(0.2, 1.0, size=3)
        c = rng.normal(size=3) * 0.005
        rho = 0.035
        eps = ferrari_canny(p, n, friction=mu, center=c, radius=rho, edges=6)
        W = cone_wrenches(p, n, mu, c, rho, 6)
        d_out = dist_to_hull(W)
        if d_out > 1e-5:
            seen_outside += 1
            assert abs(eps + d_out) <= 1e-6
        else:
            seen_inside += 1
            assert abs(eps - eps_by_facet_enumeration(W)) <= 1e-6
    assert seen_inside and seen_outside    # both branches exercised


def test_min_norm_point_matches_qp():
    rng = np.random.default_rng(7)
    for _ in range(10):
        P = rng.normal(size=(30, 6)) + rng.normal(size=6) * 1.5
        assert abs(np.linalg.norm(min_norm_point(P)) - dist_to_hull(P)) <= 1e-7


# ----------------------------------------------------------------------------- invariants

def _random_grasp(seed):
    rng = np.random.default_rng(seed)
    a = 2 * np.pi * np.arange(4) / 4 + rng.normal(size=4) * 0.2
    p, n = sphere_points(np.stack([np.cos(a), np.sin(a), rng.normal(size=4) * 0.3], 1))
    return p, n


def test_rigid_motion_and_scale_invariance():
    # The 8-edge pyramids are aligned with the world axes (documented tangent convention),
    # so ε is exactly invariant under rotations that permute the axes (up to sign): the edge
    # set maps onto itself. Translations and a common scale never matter.
    p, n = _random_grasp(3)
    base = ferrari_canny(p, n, friction=0.3, center=np.zeros(3), radius=0.04)
    R = np.array([[0.0, -1, 0], [0, 0, -1], [1, 0, 0]])
    t = np.array([0.2, -0.1, 0.5])
    moved = ferrari_canny(p @ R.T + t, n @ R.T, friction=0.3, center=t, radius=0.04)
    scaled = ferrari_canny(3 * p, n, friction=0.3, center=np.zeros(3), radius=0.12)
    assert base > 0
    assert abs(moved - base) <= 1e-9
    assert abs(scaled - base) <= 1e-9


def test_more_friction_never_lowers_epsilon():
    # With an even number of edges the μ₁ cone lies in the hull of the μ₂ > μ₁ cone.
    p, n = _random_grasp(5)
    eps = [ferrari_canny(p, n, friction=mu, center=np.zeros(3), radius=0.04)
           for mu in (0.1, 0.2, 0.4, 0.8)]
    assert all(b >= a - 1e-12 for a, b in zip(eps, eps[1:]))


# --------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("kwargs, exc, match", [
    (dict(points=[[0, 0, np.nan]], normals=[[0, 0, 1]]), ValueError, "NaN"),
    (dict(points=np.zeros((2, 3)), normals=np.ones((3, 3))), ValueError, "differ"),
    (dict(points=np.zeros((0, 3)), normals=np.zeros((0, 3))), ValueError, "no contacts"),
    (dict(points=np.zeros((1, 2)), normals=np.ones((1, 2))), ValueError, "shape"),
    (dict(points=[[0, 0, 0]], normals=[[0, 0, 0]]), ValueError, "zero"),
    (dict(points=[[0, 0, 0]], normals=[[0, 0, 1]], friction=-1), ValueError, "friction"),
    (dict(points=[[0, 0, 0]], normals=[[0, 0, 1]], radius=0), ValueError, "radius"),
    (dict(points=[[0, 0, 0]], normals=[[0, 0, 1]], edges=2), ValueError, "edges"),
    (dict(points=[[0, 0, 0]], normals=[[0, 0, 1]], edges=4.0), TypeError, "edges"),
    (dict(points="abc", normals=[[0, 0, 1]]), TypeError, "points"),
])
def test_bad_input(kwargs, exc, match):
    args = dict(friction=0.3, center=np.zeros(3), radius=0.05)
    args.update(kwargs)
    with pytest.raises(exc, match=match):
        ferrari_canny(args.pop("points"), args.pop("normals"), **args)


def test_epa_depth_matches_full_hull():
    # The expanding polytope builds only facets near the origin; it must find the same
    # nearest facet as qhull's complete hull.
    from scipy.spatial import ConvexHull

    from graspdens.grasp.hull import depth, nearest_point
    rng = np.random.default_rng(3)
    for m in (12, 30, 60, 120):
        P = rng.normal(size=(m, 6)) + rng.normal(size=6) * 0.2
        x, simplex = nearest_point(P)
        assert np.linalg.norm(x) < 1e-9            # origin inside
        ref = float(np.min(-ConvexHull(P).equations[:, -1]))
        assert abs(depth(P, simplex) - ref) <= 1e-9


# --------------------------------------------------------------------------- ranges (issue 11)

@pytest.mark.parametrize("mu", [10.000001, 1e8, 1e100, 1e200, np.inf, np.nan, -1e-300])
def test_friction_outside_its_range_is_refused(mu):
    from graspdens.grasp.quality import MAX_FRICTION

    with pytest.raises(ValueError, match=rf"friction coefficients must lie in \[0, {MAX_FRICTION:g}\]"):
        ferrari_canny([[0.05, 0, 0], [-0.05, 0, 0]], [[-1, 0, 0], [1, 0, 0]], friction=mu,
                      center=np.zeros(3), radius=0.05)
    with pytest.raises(ValueError, match="friction"):
        ferrari_canny([[0.05, 0, 0], [-0.05, 0, 0]], [[-1, 0, 0], [1, 0, 0]], friction=[0.3, mu],
                      center=np.zeros(3), radius=0.05)


@pytest.mark.parametrize("edges", [65, 1000, 2**70])
def test_too_many_cone_edges_are_refused(edges):
    from graspdens.grasp.quality import MAX_EDGES

    with pytest.raises(ValueError, match=rf"edges must be an integer in \[3, {MAX_EDGES}\]"):
        ferrari_canny([[0.05, 0, 0]], [[-1, 0, 0]], friction=0.3, center=np.zeros(3), radius=0.05, edges=edges)


@pytest.mark.parametrize("bad, exc", [("0.3", TypeError), (0.3 + 0j, TypeError), ([0.3j, 0.3], TypeError)])
def test_non_real_friction_is_a_type_error(bad, exc):
    with pytest.raises(exc, match="friction"):
        ferrari_canny([[0.05, 0, 0], [-0.05, 0, 0]], [[-1, 0, 0], [1, 0, 0]], friction=bad,
                      center=np.zeros(3), radius=0.05)


def test_contacts_far_beyond_the_radius_are_refused():
    with pytest.raises(ValueError, match="radii from center"):
        ferrari_canny([[1e300, 0, 0]], [[-1, 0, 0]], friction=0.3, center=np.zeros(3), radius=1e-300)


@pytest.mark.parametrize("mu", [0.0, 2.0, 10.0])
def test_extreme_accepted_friction_and_edges_agree_with_qhull(mu):
    """At the ends of the accepted ranges (μ up to 10, up to 64 edges) ε is still the exact
    depth — EPA equals qhull's full hull (compared at 16 edges, where qhull is quick) — and the
    hull code raises nothing."""
    from graspdens.grasp.quality import MAX_EDGES, _qhull_depth

    rng = np.random.default_rng(11)
    for _ in range(3):
        n = rng.normal(size=(4, 3))
        n /= np.linalg.norm(n, axis=1, keepdims=True)
        p = -0.05 * n
        eps = ferrari_canny(p, n, friction=mu, center=np.zeros(3), radius=0.05, edges=16)
        if eps > 1e-9:
            w = contact_wrenches(p, n, friction=mu, center=np.zeros(3), radius=0.05, edges=16)
            assert eps == pytest.approx(_qhull_depth(w), abs=1e-9)
        fine = ferrari_canny(p, n, friction=mu, center=np.zeros(3), radius=0.05, edges=MAX_EDGES)
        # A finer inscribed pyramid only grows the wrench space: ε never drops below the coarse one's.
        assert np.isfinite(fine) and fine >= eps - 1e-9
