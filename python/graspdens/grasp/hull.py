"""Distances between the origin and the convex hull of a point set in R^d (here d = 6).

* :func:`nearest_point` — the point of ``conv(P)`` nearest the origin (Wolfe 1976), for an
  origin outside the hull; also returns the active simplex, which contains the origin when the
  origin is inside.
* :func:`depth` — distance from an interior origin to the hull's boundary by the expanding
  polytope algorithm (EPA): grow an inner polytope from that simplex, always refining the facet
  nearest the origin with the hull's support point in its normal direction, until that facet is
  itself a supporting hyperplane of the hull. Only the facets near the origin are ever built,
  far fewer than the thousands of a full 6-D hull.

Both return ``None`` when numerical degeneracy makes the answer unreliable, so callers can fall
back to a full hull (qhull).
"""

from __future__ import annotations

import numpy as np

__all__ = ["nearest_point", "depth"]


def nearest_point(P: np.ndarray, *, tol: float = 1e-12, max_iter: int = 1000):
    """``(x, S)``: the point ``x`` of ``conv(P)`` nearest the origin and the indices ``S`` of
    the points whose convex combination (all weights > 0) it is.

    Each major cycle adds the point most opposed to ``x``; minor cycles project the origin
    onto the affine hull of the active set, stepping back into the simplex when the
    projection leaves it (Wolfe's minimum-norm-point algorithm).
    """
    sq = np.einsum("ij,ij->i", P, P)
    scale = float(np.max(sq))
    S = [int(np.argmin(sq))]
    lam = np.array([1.0])
    x = P[S[0]].copy()
    for _ in range(max_iter):
        dots = P @ x
        j = int(np.argmin(dots))
        # Optimality: no point lies beyond the plane through x normal to x.
        if x @ x - dots[j] <= tol * scale or j in S:
            return x, S
        S.append(j)
        lam = np.append(lam, 0.0)
        while True:
            Q = P[S]
            k = len(S)
            # Affine minimiser: min |Q^T a|^2 s.t. sum a = 1 (KKT system).
            A = np.zeros((k + 1, k + 1))
            A[:k, :k] = Q @ Q.T
            A[:k, k] = A[k, :k] = 1.0
            rhs = np.zeros(k + 1)
            rhs[k] = 1.0
            a = np.linalg.lstsq(A, rhs, rcond=None)[0][:k]
            if np.all(a > tol):
                lam = a
                x = a @ Q
                break
            # Move from lam towards a until the first weight hits zero, drop it.
            mask = a <= tol
            theta = np.min(lam[mask] / (lam[mask] - a[mask]))
            lam = lam + theta * (a - lam)
            keep = lam > tol
            S = [s for s, kp in zip(S, keep) if kp]
            lam = lam[keep]
            lam /= lam.sum()
            x = lam @ P[S]
    return x, S


# _DROP[d][i] = column indices of a facet's d vertices without vertex i (its i-th ridge).
_DROP = {d: np.array([[j for j in range(d) if j != i] for i in range(d)]) for d in range(2, 10)}


def _planes(P, verts, inner, eps):
    """Unit outward normals and offsets of the hyperplanes through each row of ``verts``.

    In coordinates centred on the interior point ``inner`` a facet's hyperplane is
    ``c · y = 1`` with ``c`` solving ``V c = 1`` (it never passes through ``inner``); the unit
    normal ``c / |c|`` then points outwards by construction.
    """
    V = P[verts] - inner                           # (f, d, d)
    try:
        c = np.linalg.solve(V, np.ones(V.shape[:2] + (1,)))[..., 0]
    except np.linalg.LinAlgError:
        return None                                # a flat facet
    if not np.all(np.isfinite(c)):
        return None
    norm = np.linalg.norm(c, axis=1)
    # Reject near-flat facets: the solution must reproduce every vertex on the plane.
    if np.max(np.abs(np.einsum("fij,fj->fi", V, c) - 1.0)) > 1e-9 or np.any(1.0 / norm <= eps):
        return None
    a = c / norm[:, None]
    return a, 1.0 / norm + a @ inner


def depth(P: np.ndarray, simplex, *, tol: float = 1e-12, max_iter: int = 2000):
    """Distance from the origin (inside ``conv(P)``) to the hull's boundary, or ``None``.

    ``simplex``: indices of points whose hull contains the origin (e.g. from
    :func:`nearest_point`); completed here to d + 1 affinely independent points.
    """
    m, d = P.shape
    scale = float(np.max(np.abs(P)))
    eps = 1e-9 * scale
    S = list(dict.fromkeys(int(i) for i in simplex))
    # Complete the simplex with the points farthest from its affine hull.
    while len(S) < d + 1:
        base = P[S[0]]
        B = (P[S[1:]] - base).T if len(S) > 1 else np.zeros((d, 0))
        R = P - base
        if B.shape[1]:
            R = R - (B @ np.linalg.lstsq(B, R.T, rcond=None)[0]).T
        far = np.linalg.norm(R, axis=1)
        far[S] = -1.0
        k = int(np.argmax(far))
        if far[k] <= eps:
            return None                            # the points are not full-dimensional
        S.append(k)
    inner = P[S].mean(axis=0)                      # stays inside as the polytope grows
    verts = np.array([[S[j] for j in range(d + 1) if j != i] for i in range(d + 1)])
    planes = _planes(P, verts, inner, eps)
    if planes is None:
        return None
    normals, offsets = planes
    used = set(S)
    for _ in range(max_iter):
        f = int(np.argmin(offsets))
        a, b = normals[f], offsets[f]
        h = P @ a
        k = int(np.argmax(h))
        if h[k] - b <= tol * scale:
            return max(float(b), 0.0)
        if k in used:
            return None                            # support point already a vertex: numerics
        used.add(k)
        visible = normals @ P[k] - offsets > tol * scale
        # Horizon: ridges (facets minus one vertex) of exactly one visible facet.
        vf = verts[visible]
        ridges = np.sort(vf[:, _DROP[d]].reshape(-1, d - 1), axis=1)
        uniq, counts = np.unique(ridges, axis=0, return_counts=True)
        horizon = uniq[counts == 1]
        new = np.hstack([horizon, np.full((len(horizon), 1), k)])
        planes = _planes(P, new, inner, eps)
        if planes is None:
            return None
        keep = ~visible
        verts = np.concatenate([verts[keep], new])
        normals = np.concatenate([normals[keep], planes[0]])
        offsets = np.concatenate([offsets[keep], planes[1]])
    return None
