"""What a range view says about a hypothesised surface: seen, hidden, or contradicted.

A scene captured from a viewpoint ``c`` tells more than where surfaces are: along every ray the
space in front of the first return is empty. :class:`RangeView` bins the scene's points by
direction on a perspective grid about the mean viewing direction and keeps the nearest return
per cell (the NumPy twin of the core's free-space grid, ``crates/core/src/visibility.rs``). A
point ``x`` at range ``d = |x − c|`` in a cell whose nearest return lies at ``s`` is

* **free** when ``d < s − τ``: the sensor saw through it — a model surface there contradicts the
  data, however well the rest of it fits;
* **surface** when ``|d − s| ≤ τ``: at the first return;
* **occluded** when ``d > s + τ``: hidden behind something nearer;
* **unknown** when its cell has no return or lies outside the view.

Defaults as in the core: cells of ``2.5 σ_t / r_med`` (tangent units, ``r_med`` the scene's median
range, so a cell spans 2.5 position bandwidths at the scene's typical depth) and ``τ = 3 σ_t``.
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from ..conventions import matrix_from_quat

__all__ = ["FREE", "OCCLUDED", "SURFACE", "UNKNOWN", "RangeView"]

UNKNOWN, FREE, SURFACE, OCCLUDED = 0, 1, 2, 3
#: Grid side limit (cells), bounding memory for very wide or very fine views.
MAX_SIDE = 4096


class RangeView:
    """Nearest-return depth grid of ``points`` ``(n, 3)`` seen from ``viewpoint`` ``(3,)``.

    ``cell``: angular cell size in tangent units (default ``2.5 σ / r_med``), ``tolerance``:
    depth tolerance ``τ`` in metres (default ``3 σ``), with ``σ = position_bandwidth``.
    """

    def __init__(self, points, viewpoint, position_bandwidth: float, *, cell: float | None = None,
                 tolerance: float | None = None):
        p = np.asarray(points, dtype=np.float64)
        c = np.asarray(viewpoint, dtype=np.float64)
        if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
            raise ValueError(f"points must be a non-empty (n, 3) array, got shape {p.shape}")
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise ValueError(f"viewpoint must be a finite (3,) point, got {viewpoint!r}")
        if not np.all(np.isfinite(p)):
            raise ValueError("points contain NaN or infinite coordinates")
        if not (np.isfinite(position_bandwidth) and position_bandwidth > 0):
            raise ValueError(f"position_bandwidth must be a finite number > 0, got {position_bandwidth!r}")
        rel = p - c
        ranges = np.linalg.norm(rel, axis=1)
        if not np.any(ranges > 0):
            raise ValueError("every point lies at the viewpoint: no viewing direction")
        axis = (rel[ranges > 0] / ranges[ranges > 0, None]).sum(axis=0)
        if np.linalg.norm(axis) == 0:
            raise ValueError("the points surround the viewpoint: no mean viewing direction")
        axis /= np.linalg.norm(axis)
        self.viewpoint = c
        self.rotation = _rotation_onto_z(axis)  # world direction → view frame (+z = mean direction)
        median = max(float(np.median(ranges)), 1e-6)
        self.tolerance = 3.0 * position_bandwidth if tolerance is None else float(tolerance)
        cell = 2.5 * position_bandwidth / median if cell is None else float(cell)
        u, v, d, ok = self._project(p)
        u, v, d = u[ok], v[ok], d[ok]
        if len(u) == 0:
            raise ValueError("no point lies in front of the viewpoint")
        self.u0, self.v0 = float(u.min()), float(v.min())
        self.cell = max(cell, (u.max() - self.u0) / MAX_SIDE, (v.max() - self.v0) / MAX_SIDE, 1e-9)
        self.width = int((u.max() - self.u0) / self.cell) + 1
        self.height = int((v.max() - self.v0) / self.cell) + 1
        depth = np.full(self.width * self.height, np.inf)
        np.minimum.at(depth, self._cells(u, v), d)
        self.depth = depth

    def _project(self, x):
        w = (x - self.viewpoint) @ self.rotation.T
        ok = w[:, 2] > 1e-6
        z = np.where(ok, w[:, 2], 1.0)
        return w[:, 0] / z, w[:, 1] / z, np.linalg.norm(w, axis=1), ok

    def _cells(self, u, v):
        iu = np.clip(((u - self.u0) / self.cell).astype(np.int64), 0, self.width - 1)
        iv = np.clip(((v - self.v0) / self.cell).astype(np.int64), 0, self.height - 1)
        return iv * self.width + iu

    def classify(self, x) -> NDArray[np.int8]:
        """Class of each point ``(n, 3)``: :data:`UNKNOWN`, :data:`FREE`, :data:`SURFACE` or
        :data:`OCCLUDED` (module docstring)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        u, v, d, ok = self._project(x)
        fu, fv = (u - self.u0) / self.cell, (v - self.v0) / self.cell
        ok &= (fu >= 0) & (fv >= 0) & (fu < self.width) & (fv < self.height)
        seen = np.full(len(x), np.inf)
        seen[ok] = self.depth[self._cells(u[ok], v[ok])]
        out = np.full(len(x), UNKNOWN, dtype=np.int8)
        known = np.isfinite(seen)
        out[known & (d < seen - self.tolerance)] = FREE
        out[known & (np.abs(d - seen) <= self.tolerance)] = SURFACE
        out[known & (d > seen + self.tolerance)] = OCCLUDED
        return out

    def self_visible(self, x) -> NDArray[np.bool_]:
        """Which of the points ``(n, 3)`` (one surface, already placed in the scene) face the
        sensor unhidden by the others: within ``τ`` of the nearest of them in their cell (a
        z-buffer of the points themselves on the view's grid; cells outside the grid count as
        their nearest border cell)."""
        x = np.asarray(x, dtype=np.float64).reshape(-1, 3)
        u, v, d, ok = self._project(x)
        cells = self._cells(u, v)
        nearest = np.full(self.width * self.height, np.inf)
        np.minimum.at(nearest, cells[ok], d[ok])
        return ok & (d <= nearest[cells] + self.tolerance)

    def predicted_visible(self, x) -> NDArray[np.bool_]:
        """Which of the points ``(n, 3)`` of one placed surface the sensor should have seen:
        :meth:`self_visible` and not behind a return (:data:`FREE` or :data:`SURFACE`)."""
        c = self.classify(x)
        return self.self_visible(x) & ((c == FREE) | (c == SURFACE))

    def free_fraction(self, points, poses, *, chunk: int = 200_000) -> NDArray[np.float64]:
        """For each pose ``(m, 7)``, the fraction of the model ``points`` ``(n, 3)`` (object
        frame) that the pose puts in space the sensor saw empty (vectorised over the poses,
        ``chunk`` moved points at a time)."""
        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
        out = np.empty(len(poses))
        per = max(1, chunk // max(len(pts), 1))
        for a in range(0, len(poses), per):
            x = poses[a:a + per]
            moved = np.einsum("mij,nj->mni", _matrices(x[:, 3:]), pts) + x[:, None, :3]
            free = (self.classify(moved.reshape(-1, 3)) == FREE).reshape(len(x), len(pts))
            out[a:a + per] = free.mean(axis=1)
        return out


def _matrices(q):
    """Rotation matrices ``(m, 3, 3)`` of unit quaternions ``(m, 4)`` (scalar first)."""
    w, x, y, z = q.T
    return np.stack([
        np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], axis=-1),
        np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], axis=-1),
        np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=-1)], axis=1)


def _rotation_onto_z(axis):
    """Rotation matrix taking the unit vector ``axis`` onto +z."""
    z = np.array([0.0, 0.0, 1.0])
    cross = np.cross(axis, z)
    s, c = np.linalg.norm(cross), float(axis @ z)
    if s < 1e-12:
        return np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])
    k = cross / s
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * kx + (1 - c) * kx @ kx

