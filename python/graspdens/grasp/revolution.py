"""Convex decomposition of a solid of revolution that keeps its symmetry.

A general-purpose decomposition (CoACD) cuts a goblet into parts that are not symmetric about
its axis and that bulge beyond its surface (the built-in goblet's 32 CoACD hulls held 41 % more
volume than the solid). A robot cannot observe the yaw of an object of revolution, so a grasp
that works at one yaw must work at every yaw: the simulated collision geometry has to respect
the symmetry, or the yaw that pose estimation returns at random decides grasps that reality
would not.

This module decomposes exactly. The solid is the revolution about ``z`` of a closed ``(r, z)``
profile polygon (the wall's cross-section, running from the axis back to the axis):

1. **Profile pieces.** The region is cut at the height of every vertex into horizontal slabs;
   in each slab the region is a set of intervals ``[r_left(z), r_right(z)]`` whose ends are
   linear in ``z`` — convex trapezoids. Trapezoids stacked on each other are merged upwards
   while the convex hull of the merged stack stays within ``tolerance`` (m) of it (the hull's
   farthest boundary point from the stack), so a curved wall becomes a few nearly convex bands.
2. **Revolution.** A piece that touches the axis along its whole height revolves into one
   convex solid (``r ≤ R(z)`` with ``R`` concave); it becomes one part, its hull over
   ``segments`` angles. Any other piece is swept over ``sectors`` equal sectors; each part is
   the hull of the piece's vertices at ``arc_samples + 1`` angles across its sector.

The parts are invariant under turns by ``2π / sectors`` and lie within ``tolerance`` plus the
chord sagitta ``r (1 − cos(π / (sectors · arc_samples)))`` outside the faceted solid on its outer
side and ``r (1 − cos(π / sectors))`` on a concave inner side (0.54 mm at r = 28 mm with the
defaults; 0.02 mm on the outer side). With ``sectors · arc_samples`` equal to the visual mesh's facets around the axis,
the outer hull vertices are the visual mesh's own vertices.
"""

from __future__ import annotations

import numpy as np

#: Sectors of a part swept about the axis (symmetry under turns by 2π/16 = 22.5°). Measured on
#: the wine glass (600 trials of a learned density): 32 sectors held 3.1 % more volume than the
#: solid and ran 100 trials/s, 16 sectors 6.8 % and 134 trials/s, its 32 CoACD parts 31 % and
#: 160 trials/s.
SECTORS = 16
#: Angles per sector beyond the first: hull vertices every 2π/(16·4), as the visual mesh's 64.
ARC_SAMPLES = 4

#: Per built-in object ``(sectors, arc_samples)``, both giving outer hull vertices every 2π/64
#: (the visual mesh's own). Why the wine glass has 64 sectors: MuJoCo reports one contact per
#: (finger link, convex part) pair, so a finger pressing on a wall made of few wide sectors
#: gets 1–3 contacts depending on whether it straddles a seam — the yaw modulo 22.5° then
#: decides ε, and the wine glass' learned grasps have ε within 0.01 of the 0.05 threshold.
#: With 64 sectors a finger (≈ 25 mm across at r ≈ 31 mm, ≈ 46°) spans ≈ 8 parts at every
#: yaw: replaying five learned grasps over 30 yaws across one 22.5° period, 16 sectors
#: succeeded 0 / 27 / 23 / 28 / 30 of 30, 64 sectors 0 / 30 / 30 / 30 / 30 (docs/grasp.md).
#: The cost: trials ≈ 2× slower (more contacts in ε), 455 parts instead of 119. The goblet
#: keeps 16 sectors: it meets the robot scenario's target with them (docs/robot.md).
OBJECT_SECTORS = {"goblet": (16, 4), "wine_glass": (64, 1)}
#: Hull excess allowed when merging profile slabs into one band (m).
TOLERANCE = 2e-4
#: Facets of the convex parts that contain the axis.
AXIS_SEGMENTS = 64

_EPS = 1e-12


def _closed_profile(profile) -> np.ndarray:
    prof = np.asarray(profile, dtype=np.float64)
    if prof.ndim != 2 or prof.shape[1] != 2 or len(prof) < 3:
        raise ValueError(f"profile must be an (n, 2) array of (r, z) with n >= 3, got shape {prof.shape}")
    if not np.all(np.isfinite(prof)):
        raise ValueError("profile has non-finite (r, z) values")
    if np.any(prof[:, 0] < 0):
        raise ValueError("profile radii must be >= 0 (r is the distance to the axis)")
    if prof[0, 0] != 0 or prof[-1, 0] != 0:
        raise ValueError("profile must start and end on the axis (r = 0)")
    return prof


def _slab_trapezoids(prof: np.ndarray) -> list[list[np.ndarray]]:
    """Per slab between consecutive vertex heights, the region's trapezoids, left to right.

    Each trapezoid is ``[[r_l0, r_r0], [r_l1, r_r1], z0, z1]`` packed as a (6,) array:
    ``(z0, z1, r_left(z0), r_right(z0), r_left(z1), r_right(z1))``. The polygon is the profile
    closed along the axis; the even–odd rule on the edges crossing a slab gives its intervals.
    """
    poly = np.vstack([prof, prof[:1]])               # closing edge runs along the axis
    edges = np.stack([poly[:-1], poly[1:]], axis=1)  # (m, 2, 2)
    zs = np.unique(prof[:, 1])
    slabs: list[list[np.ndarray]] = []
    for z0, z1 in zip(zs[:-1], zs[1:]):
        zm = 0.5 * (z0 + z1)
        crossing = []
        for (a, b) in edges:
            lo, hi = min(a[1], b[1]), max(a[1], b[1])
            if lo <= z0 + _EPS and hi >= z1 - _EPS and hi - lo > _EPS:
                def r_at(z, a=a, b=b):
                    return a[0] + (z - a[1]) * (b[0] - a[0]) / (b[1] - a[1])
                crossing.append((r_at(zm), r_at(z0), r_at(z1)))
        crossing.sort()
        if len(crossing) % 2:
            raise ValueError("profile is not a simple closed polygon (odd edge count in a slab)")
        slabs.append([np.array([z0, z1, crossing[i][1], crossing[i + 1][1],
                                crossing[i][2], crossing[i + 1][2]])
                      for i in range(0, len(crossing), 2)])
    return slabs


def _corners(t: np.ndarray) -> np.ndarray:
    z0, z1, l0, r0, l1, r1 = t
    return np.array([[l0, z0], [r0, z0], [r1, z1], [l1, z1]])


def _hull2d(points: np.ndarray) -> np.ndarray:
    """Convex hull (counter-clockwise) of 2-D points, monotone chain."""
    pts = np.unique(np.round(points, 12), axis=0)
    if len(pts) < 3:
        return pts

    def cross(o, a, b):
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower, upper = [], []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    for p in pts[::-1]:
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def _distance_to_trapezoid(p: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Distance of points ``p`` (k, 2) to the convex quadrilateral ``t`` (0 inside)."""
    c = _corners(t)
    d = np.full(len(p), np.inf)
    inside = np.ones(len(p), dtype=bool)
    for i in range(4):
        a, b = c[i], c[(i + 1) % 4]
        ab = b - a
        L2 = float(ab @ ab)
        if L2 <= _EPS ** 2:
            seg = np.linalg.norm(p - a, axis=1)
        else:
            u = np.clip(((p - a) @ ab) / L2, 0.0, 1.0)
            seg = np.linalg.norm(p - (a + u[:, None] * ab), axis=1)
            inside &= (ab[0] * (p[:, 1] - a[1]) - ab[1] * (p[:, 0] - a[0])) >= -1e-12
        d = np.minimum(d, seg)
    return np.where(inside, 0.0, d)


def hull_excess(trapezoids: list[np.ndarray], samples_per_edge: int = 16) -> float:
    """How far (m) the convex hull of a stack of trapezoids reaches outside the stack."""
    hull = _hull2d(np.vstack([_corners(t) for t in trapezoids]))
    if len(hull) < 3:
        return 0.0
    u = np.linspace(0.0, 1.0, samples_per_edge, endpoint=False)
    pts = np.vstack([a + u[:, None] * (b - a) for a, b in zip(hull, np.roll(hull, -1, axis=0))])
    d = np.min([_distance_to_trapezoid(pts, t) for t in trapezoids], axis=0)
    return float(d.max())


def profile_pieces(profile, tolerance: float = TOLERANCE) -> list[np.ndarray]:
    """Nearly convex pieces of a closed ``(r, z)`` profile: each a stack of slab trapezoids,
    returned as its 2-D convex hull (k, 2). See the module doc string."""
    if not np.isfinite(tolerance) or tolerance < 0:
        raise ValueError(f"tolerance must be a finite length >= 0 (m), got {tolerance!r}")
    prof = _closed_profile(profile)
    slabs = _slab_trapezoids(prof)
    used = [np.zeros(len(s), dtype=bool) for s in slabs]
    pieces = []
    for k, slab in enumerate(slabs):
        for i, t in enumerate(slab):
            if used[k][i]:
                continue
            used[k][i] = True
            stack = [t]
            kk = k
            while kk + 1 < len(slabs):
                top = stack[-1]
                # The continuation: the unused trapezoid of the next slab whose bottom is this top.
                nxt = [j for j, u in enumerate(slabs[kk + 1])
                       if not used[kk + 1][j] and abs(u[2] - top[4]) < 1e-9 and abs(u[3] - top[5]) < 1e-9]
                if len(nxt) != 1 or hull_excess(stack + [slabs[kk + 1][nxt[0]]]) > tolerance:
                    break
                used[kk + 1][nxt[0]] = True
                stack.append(slabs[kk + 1][nxt[0]])
                kk += 1
            pieces.append(_hull2d(np.vstack([_corners(t) for t in stack])))
    return pieces


def _hull_part(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    from scipy.spatial import ConvexHull
    hull = ConvexHull(points)
    keep = np.unique(hull.simplices)
    remap = -np.ones(len(points), dtype=np.int64)
    remap[keep] = np.arange(len(keep))
    faces = remap[hull.simplices]
    verts = points[keep]
    # Outward winding: the face normal points away from the hull's centroid.
    c = verts.mean(axis=0)
    a, b, d = verts[faces[:, 0]], verts[faces[:, 1]], verts[faces[:, 2]]
    flip = np.einsum("ij,ij->i", np.cross(b - a, d - a), a - c) < 0
    faces[flip] = faces[flip][:, ::-1]
    return verts, faces


def revolved_convex_parts(profile, *, sectors: int = SECTORS, arc_samples: int = ARC_SAMPLES,
                          tolerance: float = TOLERANCE, axis_segments: int = AXIS_SEGMENTS,
                          ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Convex parts ``[(vertices (k, 3), faces (f, 3)), ...]`` of the solid of revolution about
    ``z`` of a closed ``(r, z)`` profile (metres), symmetric under turns by ``2π / sectors``.

    See the module doc string for the construction and its error bound.
    """
    for name, value, low in (("sectors", sectors, 3), ("arc_samples", arc_samples, 1),
                             ("axis_segments", axis_segments, 3)):
        if not isinstance(value, (int, np.integer)) or value < low:
            raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    parts = []
    full = 2 * np.pi * np.arange(axis_segments) / axis_segments
    for piece in profile_pieces(profile, tolerance):
        if np.sum(piece[:, 0] <= 1e-12) >= 2:     # an edge on the axis: one convex solid
            rim = piece[piece[:, 0] > 1e-12]
            on_axis = piece[piece[:, 0] <= 1e-12]
            pts = [np.column_stack([np.zeros(len(on_axis)), np.zeros(len(on_axis)), on_axis[:, 1]])]
            pts += [np.column_stack([r * np.cos(full), r * np.sin(full), np.full(axis_segments, z)])
                    for r, z in rim]
            parts.append(_hull_part(np.vstack(pts)))
            continue
        step = 2 * np.pi / sectors
        for j in range(sectors):
            th = j * step + step * np.arange(arc_samples + 1) / arc_samples
            pts = np.vstack([np.column_stack([r * np.cos(th), r * np.sin(th), np.full(len(th), z)])
                             for r, z in piece])
            parts.append(_hull_part(np.unique(np.round(pts, 12), axis=0)))
    return parts
