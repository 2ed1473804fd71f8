"""Edges along the epipolar lines: 3-D segments from the corners they run between.

A rectified rig (horizontal baseline) cannot triangulate an image edge that runs along the rows:
every pixel of it matches every pixel of its partner in the other image, and the disparity is
undefined (:mod:`.reconstruct` matches edges down to ``min_line_slant`` = 2° from the rows, on
the straight line through their run). Yet such edges are common — a box seen face-on from the
front shows its top and bottom edges within a degree of the rows — and without them a view may
keep only a few short vertical edges, which fit several poses.

Such an edge usually ends where it meets edges that *are* triangulated: the corners of the face
it bounds. So each *flat* left-image run (straight, connected pixels within ``max_slant`` of the
rows, at least ``min_pixels`` long) is lifted to 3-D through its two ends ``e``: among the
reconstructed segments whose projected line passes within ``join`` pixels of ``e``, with ``e`` at
most ``reach`` pixels beyond the segment's ends (edges fade within a few pixels of a corner, and
segments are cut into cells), and that share a side colour with the run (RGB distance below
``max_colour``: a corner joins edges of a common face), the nearest in the image gives the
depth — the point of the camera ray through ``e`` closest to that segment's 3-D line. A run
gets a segment only when both its ends are joined.

What may go wrong: at a T-junction (the edge passes behind an occluder) the occluder's
silhouette may share a colour and give the wrong depth; the shared-colour test and the
requirement that both ends be joined keep this rare; errors of the joined segments carry over
(``docs/views.md``).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

from .edges import EdgeMap, straightened

__all__ = ["flat_runs", "join_flat_runs"]


def flat_runs(edges: EdgeMap, *, max_slant: float, radius: float = 12.0, min_pixels: int = 15):
    """Straight runs of ``edges`` within ``max_slant`` (radians) of the image rows.

    Returns ``(ends (k, 2, 2), colours (k, 6), pixels (k,))``: each run's end points ``(u, v)``
    on its total-least-squares line, its median side colours ``[plus, minus]`` (bright side
    first, as :class:`.edges.EdgeMap`) and its pixel count. Pixels are flat by the direction of
    their straightened run (:func:`.edges.straightened`, ``radius`` pixels); runs are the
    8-connected groups of flat pixels, so flat stretches of one outline separated by steeper
    edges are separate runs.
    """
    if len(edges) == 0:
        return np.zeros((0, 2, 2)), np.zeros((0, 6)), np.zeros(0, dtype=np.int64)
    line = straightened(edges, radius=radius)
    flat = np.abs(line.tangent[:, 1]) < np.sin(max_slant)
    px = edges.pixel[flat]
    if len(px) == 0:
        return np.zeros((0, 2, 2)), np.zeros((0, 6)), np.zeros(0, dtype=np.int64)
    shape = (int(px[:, 1].max()) + 1, int(px[:, 0].max()) + 1)
    mask = np.zeros(shape, dtype=bool)
    mask[px[:, 1], px[:, 0]] = True
    labels, _ = ndimage.label(mask, structure=np.ones((3, 3)))
    label = labels[px[:, 1], px[:, 0]]
    pos, plus, minus = edges.position[flat], edges.colour_plus[flat], edges.colour_minus[flat]
    order = np.argsort(label, kind="stable")
    bounds = np.flatnonzero(np.diff(label[order])) + 1
    ends, colours, count = [], [], []
    for group in np.split(order, bounds):
        if len(group) < min_pixels:
            continue
        p = pos[group]
        c = p.mean(axis=0)
        _, _, vt = np.linalg.svd(p - c, full_matrices=False)
        t = vt[0]
        resid = np.abs((p - c) @ vt[1])
        if np.median(resid) > 0.5:  # not a straight run
            continue
        s = (p - c) @ t
        ends.append([c + s.min() * t, c + s.max() * t])
        colours.append(np.concatenate([np.median(plus[group], axis=0), np.median(minus[group], axis=0)]))
        count.append(len(group))
    return (np.asarray(ends, dtype=np.float64).reshape(-1, 2, 2), np.asarray(colours, dtype=np.float64).reshape(-1, 6),
            np.asarray(count, dtype=np.int64))


def _project(points: NDArray[np.float64], focal: float, cx: float, cy: float) -> NDArray[np.float64]:
    return np.column_stack([focal * points[:, 0] / points[:, 2] + cx, focal * points[:, 1] / points[:, 2] + cy])


def _line_gap(e: NDArray[np.float64], a: NDArray[np.float64], b: NDArray[np.float64]):
    """For image point ``e`` and each image segment ``a[i] b[i]``: the distance of ``e`` across
    the segment's line, and how far beyond the segment's ends ``e`` lies along it (0 within)."""
    ab = b - a
    length = np.maximum(np.linalg.norm(ab, axis=1), 1e-12)
    t = ab / length[:, None]
    s = ((e - a) * t).sum(axis=1)
    across = np.abs((e - a)[:, 0] * t[:, 1] - (e - a)[:, 1] * t[:, 0])
    return across, np.maximum(0.0, np.maximum(-s, s - length))


def _ray_point_nearest_line(ray: NDArray[np.float64], p: NDArray[np.float64], d: NDArray[np.float64]):
    """The point ``λ ray`` (camera ray through the origin) closest to the 3-D line ``p + μ d``,
    or ``None`` when they are (nearly) parallel or it lies behind the camera."""
    # Minimise |λ r − p − μ d|²: normal equations of (λ, μ).
    a = np.array([[ray @ ray, -(ray @ d)], [ray @ d, -(d @ d)]])
    if abs(np.linalg.det(a)) < 1e-9 * (ray @ ray) * (d @ d):
        return None
    lam, _ = np.linalg.solve(a, np.array([ray @ p, d @ p]))
    return lam * ray if lam > 0 else None


def join_flat_runs(ends, run_colours, segments, colours, *, focal: float, cx: float, cy: float,
                   join: float = 3.0, reach: float = 16.0, max_colour: float = 0.1):
    """3-D segments of flat runs (:func:`flat_runs`) through the reconstructed ``segments``
    ``(m, 2, 3)`` (left camera frame) with ``colours`` ``(m, 6)`` at their ends (module
    docstring). Returns ``(segments (k, 2, 3), colours (k, 6), run index (k,))``."""
    ends = np.asarray(ends, dtype=np.float64).reshape(-1, 2, 2)
    if len(ends) == 0 or len(segments) == 0:
        return np.zeros((0, 2, 3)), np.zeros((0, 6)), np.zeros(0, dtype=np.int64)
    seg = np.asarray(segments, dtype=np.float64)
    a, b = _project(seg[:, 0], focal, cx, cy), _project(seg[:, 1], focal, cx, cy)
    direction = seg[:, 1] - seg[:, 0]
    sides = np.asarray(colours, dtype=np.float64).reshape(-1, 2, 3)
    out, out_colours, which = [], [], []
    for k, (run_ends, rc) in enumerate(zip(ends, np.asarray(run_colours).reshape(-1, 2, 3))):
        # A shared face: some side colour of the run close to some side colour of the segment.
        shared = (np.linalg.norm(sides[:, :, None, :] - rc[None, None, :, :], axis=-1) < max_colour).any(axis=(1, 2))
        points = []
        for e in run_ends:
            across, beyond = _line_gap(e, a, b)
            near = np.flatnonzero(shared & (across <= join) & (beyond <= reach))
            if len(near) == 0:
                break
            j = near[np.argmin(across[near] + beyond[near])]
            ray = np.array([(e[0] - cx) / focal, (e[1] - cy) / focal, 1.0])
            point = _ray_point_nearest_line(ray, seg[j, 0], direction[j])
            if point is None:
                break
            points.append(point)
        if len(points) == 2:
            out.append(points)
            out_colours.append(rc.ravel())
            which.append(k)
    return (np.asarray(out, dtype=np.float64).reshape(-1, 2, 3),
            np.asarray(out_colours, dtype=np.float64).reshape(-1, 6), np.asarray(which, dtype=np.int64))
