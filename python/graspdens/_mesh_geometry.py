"""Mesh geometry for scene generation: surface sampling, diameter, resting poses on a plane.

Units are the mesh's (metres in this package); rotations are 3 × 3 matrices.
"""

from __future__ import annotations

import numpy as np

__all__ = ["mesh_diameter", "resting_poses", "rotation_between", "sample_surface", "yaw_matrix"]


def sample_surface(mesh, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``n`` area-weighted uniform samples of a mesh surface: (points, face indices)."""
    tri = mesh.triangles
    area = mesh.area_faces
    face = rng.choice(len(area), size=n, p=area / area.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0  # fold the unit square onto the triangle
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    a, b, c = tri[face, 0], tri[face, 1], tri[face, 2]
    return a + u[:, None] * (b - a) + v[:, None] * (c - a), face


def mesh_diameter(mesh) -> float:
    """Largest distance between two points of the mesh (over its convex-hull vertices)."""
    v = np.asarray(mesh.convex_hull.vertices, dtype=np.float64)
    best = 0.0
    for i in range(0, len(v), 1024):  # blocks keep memory at 1024 × |hull| distances
        d = np.linalg.norm(v[i:i + 1024, None, :] - v[None, :, :], axis=-1)
        best = max(best, float(d.max()))
    return best


def resting_poses(mesh) -> tuple[np.ndarray, np.ndarray]:
    """Stable resting rotations on a horizontal plane, with approximate probabilities.

    A facet of the convex hull is stable when the centre of mass projects inside it. Its
    probability is taken as the solid angle it subtends at the centre of mass (the chance
    that a random drop direction lands on it, toppling between faces ignored).
    Returns ``(k, 3, 3)`` rotations taking the facet's outward normal to −z, and weights.
    """
    hull = mesh.convex_hull
    com = mesh.center_mass if mesh.is_volume else hull.center_mass
    tri = hull.triangles - com
    normals = hull.face_normals
    offsets = np.einsum("ij,ij->i", normals, tri[:, 0])
    # Qhull triangulates planar facets: group coplanar triangles by rounded plane equation.
    key = np.round(np.column_stack([normals, offsets / max(hull.scale, 1e-12)]), 5)
    _, group = np.unique(key, axis=0, return_inverse=True)
    group = group.ravel()
    # Solid angle of each triangle seen from the COM (Van Oosterom & Strackee).
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
    num = np.abs(np.einsum("ij,ij->i", a, np.cross(b, c)))
    den = la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb \
        + np.einsum("ij,ij->i", b, c) * la
    omega = 2.0 * np.arctan2(num, den)
    # COM projected on each triangle's plane, inside the triangle (barycentric test)?
    proj = -offsets[:, None] * normals  # foot of the perpendicular from the COM (origin)
    inside = _in_triangle(proj, a, b, c)
    rots, weights = [], []
    for g in np.unique(group):
        members = group == g
        if not inside[members].any():
            continue
        rots.append(rotation_between(normals[members][0], np.array([0.0, 0.0, -1.0])))
        weights.append(omega[members].sum())
    if not rots:  # numerically degenerate hull: rest on the lowest facet of the input frame
        rots, weights = [np.eye(3)], [1.0]
    w = np.asarray(weights)
    return np.array(rots), w / w.sum()


def _in_triangle(p, a, b, c, eps=1e-9) -> np.ndarray:
    v0, v1, v2 = b - a, c - a, p - a
    d00 = np.einsum("ij,ij->i", v0, v0)
    d01 = np.einsum("ij,ij->i", v0, v1)
    d11 = np.einsum("ij,ij->i", v1, v1)
    d20 = np.einsum("ij,ij->i", v2, v0)
    d21 = np.einsum("ij,ij->i", v2, v1)
    den = d00 * d11 - d01 * d01
    with np.errstate(divide="ignore", invalid="ignore"):
        v = (d11 * d20 - d01 * d21) / den
        w = (d00 * d21 - d01 * d20) / den
    return (v >= -eps) & (w >= -eps) & (v + w <= 1 + eps)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation taking unit vector ``a`` to unit vector ``b``."""
    v, c = np.cross(a, b), float(np.dot(a, b))
    if c < -1 + 1e-12:  # opposite: half turn about any axis orthogonal to a
        axis = np.cross(a, [1.0, 0, 0]) if abs(a[0]) < 0.9 else np.cross(a, [0, 1.0, 0])
        axis /= np.linalg.norm(axis)
        return 2 * np.outer(axis, axis) - np.eye(3)
    vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + vx + vx @ vx / (1 + c)


def yaw_matrix(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
