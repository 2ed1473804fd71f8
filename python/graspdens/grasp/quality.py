"""Ferrari–Canny ε grasp quality (L1 grasp wrench space).

Ferrari & Canny (1992), as used by GraspIt! and by the thesis (Section 5.4.2, SPEC §6).

For contact ``i`` at position ``p_i`` with inward unit normal ``n_i`` (pointing from the
contact *into* the object, i.e. the direction the hand pushes) and Coulomb friction ``μ_i``,
the friction cone is linearised by ``m`` edges

    f_ij = n_i + μ_i (cos φ_j t_i1 + sin φ_j t_i2),   φ_j = 2π j / m,

(unit normal component, GraspIt's convention) with the tangent basis
``t_i1 = n_i × e_k / |n_i × e_k|`` (``e_k`` the world axis least aligned with ``n_i``, lowest
index on ties) and ``t_i2 = n_i × t_i1``. The 8-edge pyramid approximates the circular cone from
inside, so ε depends slightly on this orientation; fixing it makes ε reproducible. Each edge yields the 6-D wrench

    w_ij = [f_ij, (p_i − c) × f_ij / ρ]

where ``c`` is the torque reference (the object's centre of mass) and ``ρ`` the object's
maximum radius from ``c`` (so torques and forces have the same unit). The L1 grasp wrench
space is the convex hull ``W = conv{w_ij}`` (the set of wrenches reachable with total normal
force ≤ 1). ε is the signed distance from the origin to the boundary of ``W``:

* origin inside ``W`` (force closure): ε = min_k (−b_k) > 0 over the facets
  ``a_k · w + b_k ≤ 0`` (‖a_k‖ = 1) — Ferrari & Canny's largest origin-centred ball in ``W``,
  by the expanding polytope algorithm (:func:`.hull.depth`; qhull as fallback);
* origin outside: ε = −dist(0, W) < 0, the distance of the origin to the hull (Wolfe's
  minimum-norm-point algorithm, exact and far cheaper than building the 6-D hull);
* a hull that is not full-dimensional has no interior (e.g. two antipodal contacts cannot
  resist torque about their common axis): ε = −dist(0, W) ≤ 0, so 0 when the origin is in it.

Both branches meet continuously at ε = 0, so ε ≤ 0 exactly when there is no force closure.

Ranges (refused with ``ValueError`` outside them): ``0 ≤ μ ≤`` :data:`MAX_FRICTION` ``= 10`` and
``3 ≤ edges ≤`` :data:`MAX_EDGES` ``= 64``. Physical friction coefficients stay below ~2 (rubber
on dry rough surfaces), and 10 — a cone of half-angle 84° — is far beyond; for larger μ the unit
normal component of every edge shrinks below the hulls' relative tolerances (``1e-9`` of the
largest wrench coordinate from μ ≈ 1e8 on), the cones flatten numerically into discs and the
hull algorithms lose their meaning. 64 edges approximate the circular cone within
``1 − cos(π/64) = 1.2e-3`` of its radius (8 edges: 7.6e-2), while the hull's cost grows steeply
with the number of wrenches (1000 edges took more than 30 s).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import ConvexHull, QhullError

from ..conventions import real_array, real_scalar
from .hull import depth, nearest_point

__all__ = ["MAX_EDGES", "MAX_FRICTION", "ferrari_canny", "contact_wrenches", "min_norm_point"]

#: Largest Coulomb friction coefficient accepted (see the module doc for why).
MAX_FRICTION = 10.0
#: Most friction-cone edges per contact.
MAX_EDGES = 64
# Farthest a contact may lie from the centre, in radii.
_MAX_REACH = 1e6


def _as_points(name: str, a) -> np.ndarray:
    arr = real_array(a, name)
    if arr.ndim == 1 and arr.shape[0] == 3:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _tangent_basis(n: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal ``t1, t2`` perpendicular to each unit row of ``n`` (right-handed)."""
    # Cross with the world axis least aligned with n: well conditioned for every n.
    helper = np.zeros_like(n)
    helper[np.arange(len(n)), np.argmin(np.abs(n), axis=1)] = 1.0
    t1 = np.cross(n, helper)
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    t2 = np.cross(n, t1)
    return t1, t2


def contact_wrenches(points, normals, *, friction, center, radius, edges: int = 8) -> np.ndarray:
    """Friction-cone edge wrenches ``(n·edges, 6)`` ``[f, τ/ρ]`` (see module doc).

    ``friction`` is a scalar or one coefficient per contact; ``normals`` are normalised here.
    """
    p = _as_points("points", points)
    n = _as_points("normals", normals)
    if len(p) != len(n):
        raise ValueError(f"points and normals differ in length: {len(p)} vs {len(n)}")
    if len(p) == 0:
        raise ValueError("no contacts: points and normals are empty")
    if isinstance(edges, bool) or not isinstance(edges, (int, np.integer)):
        raise TypeError(f"edges must be an int, got {type(edges).__name__}")
    if not 3 <= edges <= MAX_EDGES:
        raise ValueError(f"edges must be an integer in [3, {MAX_EDGES}] (3 spans a friction cone; "
                         f"{MAX_EDGES} approximates it within 1.2e-3), got {edges}")
    mu = real_array(friction, "friction")
    if mu.ndim == 0:
        mu = np.full(len(p), float(mu))
    if mu.shape != (len(p),):
        raise ValueError(f"friction must be a scalar or shape ({len(p)},), got {mu.shape}")
    if not np.all((mu >= 0) & (mu <= MAX_FRICTION)):
        bad = mu[~((mu >= 0) & (mu <= MAX_FRICTION))][0]
        raise ValueError(f"friction coefficients must lie in [0, {MAX_FRICTION:g}] (physical values "
                         f"are below ~2; see graspdens.grasp.quality), got {bad}")
    c = _as_points("center", center)
    if len(c) != 1:
        raise ValueError("center must be a single 3-vector")
    rho = real_scalar(radius, "radius")
    if not np.isfinite(rho) or rho <= 0:
        raise ValueError(f"radius must be a finite positive length (m), got {radius!r}")
    norms = np.linalg.norm(n, axis=1, keepdims=True)
    if np.any(norms < 1e-12):
        raise ValueError("normals contains a zero vector")
    n = n / norms

    # Contacts on the object lie within about one radius of the centre; far beyond it the unit
    # normal forces vanish against the torques, as with a huge μ (and may overflow).
    with np.errstate(over="ignore"):
        reach = float(np.max(np.linalg.norm((p - c) / rho, axis=1)))
    if not reach <= _MAX_REACH:
        raise ValueError(f"a contact lies {reach:.3g} radii from center (at most {_MAX_REACH:g}): radius "
                         "must be the object's maximum distance from center, in the same unit as points")

    t1, t2 = _tangent_basis(n)
    phi = 2.0 * np.pi * np.arange(edges) / edges
    # (n, edges, 3): f_ij = n_i + mu_i (cos phi_j t1_i + sin phi_j t2_i)
    f = (n[:, None, :]
         + mu[:, None, None] * (np.cos(phi)[None, :, None] * t1[:, None, :]
                                + np.sin(phi)[None, :, None] * t2[:, None, :]))
    r = (p - c)[:, None, :]
    tau = np.cross(np.broadcast_to(r, f.shape), f) / rho
    return np.concatenate([f, tau], axis=2).reshape(-1, 6)


def ferrari_canny(points, normals, *, friction, center, radius, edges: int = 8) -> float:
    """Ferrari–Canny ε of a grasp (L1 wrench space); dimensionless, ε > 0 ⇔ force closure.

    Parameters
    ----------
    points : (n, 3) contact positions (m), any frame shared with ``normals`` and ``center``.
    normals : (n, 3) contact normals pointing from the contact **into** the object.
    friction : Coulomb coefficient, scalar or (n,).
    center : (3,) torque reference, the object's centre of mass (m).
    radius : the object's maximum distance from ``center`` (m); torques are divided by it.
    edges : friction-cone edges per contact (default 8, as GraspIt!).
    """
    w = contact_wrenches(points, normals, friction=friction, center=center,
                         radius=radius, edges=edges)
    # Most grasps in exploration are not force closure: the nearest point decides that
    # (and gives ε there) in well under a millisecond. Inside, EPA builds only the facets
    # near the origin; qhull's full 6-D hull (thousands of facets) is the fallback.
    scale = float(np.max(np.abs(w)))
    x, simplex = nearest_point(w)
    d_out = float(np.linalg.norm(x))
    if d_out > 1e-10 * scale:
        return -d_out
    if len(w) < 7 or np.linalg.matrix_rank(w - w.mean(axis=0), tol=1e-9 * scale) < 6:
        return 0.0   # flat hull containing the origin: no interior
    eps = depth(w, simplex)
    if eps is None:
        eps = _qhull_depth(w)
    return float(eps)


def _qhull_depth(w: np.ndarray) -> float:
    """Distance from the (interior) origin to the nearest facet of qhull's hull of ``w``."""
    # Nearly coplanar cone edges can trip qhull's merging: allow wide merges next, and as a
    # last resort joggle the input (perturbs ε by ~1e-11 relative).
    for opts in (None, "Qbb Qc Qz Qx Q12", "QJ"):
        try:
            hull = ConvexHull(w, qhull_options=opts)
        except QhullError:
            continue
        # Facets: unit normal · x + offset <= 0 inside, so -offset is the distance.
        return max(float(np.min(-hull.equations[:, -1])), 0.0)
    raise RuntimeError("qhull failed on the grasp wrench space")


def min_norm_point(points) -> np.ndarray:
    """Point of ``conv(points)`` nearest the origin (Wolfe's algorithm, see :mod:`.hull`)."""
    return nearest_point(np.asarray(points, dtype=np.float64))[0]
