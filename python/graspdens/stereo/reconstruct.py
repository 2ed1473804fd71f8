"""3-D edge segments from a rectified stereo pair: matching along rows, triangulation, fitting.

**Matching.** The pair is rectified (:mod:`.render`): a left edge pixel at ``(u, v)`` matches a
right edge crossing the same row ``v``. Each right edge pixel ``(u', v')`` with tangent
``(t_u, t_v)`` is extended along its tangent to the left pixel's row, crossing it at
``u' + (v − v') t_u / t_v`` — exact sub-pixel disparity also on slanted edges. Candidates come
from rows ``v − 1 … v + 1``, with disparity in ``[d_min, d_max]`` pixels, tangents within
``max_angle`` of each other. A pixel at least ``min_slant`` (20°) from the rows uses its own
position and tangent; one between ``min_line_slant`` (2°) and ``min_slant`` those of the
straight line through its run (:func:`.edges.straightened`, ``line_radius`` pixels), and may be
extended along it that far: on an edge at ``θ`` from the rows, position errors grow by
``1 / sin θ`` along the row and tangent errors by ``1 / sin² θ``, which single pixels cannot
afford. Edges closer still to the rows have no defined disparity (:mod:`.flat` lifts them
through their corners instead). The cost of a candidate is the RGB distance
between the two edges' side colours (the same dark → bright sign in both images,
:mod:`.edges`); the cheapest wins if its cost is below ``max_colour`` and the runner-up (at
another disparity) costs clearly more (``uniqueness``). A left-right check keeps only matches
that the right pixel would choose too.

**Triangulation.** Disparity ``d = u_L − u_R`` gives depth ``Z = f b / d`` and the left-camera
point ``((u − c_x) Z / f, (v − c_y) Z / f, Z)``. Depth error grows as ``σ_Z = Z² σ_d / (f b)``.

**Segments.** Matched points are grouped by their edge run (connected component) and by image
cells of ``cell`` pixels; in each group the dominant 2-D orientation is kept (points within
12° of the orientation with most such points), and a 3-D line is fitted by PCA with a 3-MAD
outlier pass. A segment spans the central 90 % of its points' projections on the line; its
colours are the median side colours. Segments of edges along the rows (:mod:`.flat`) follow.
Output in the left camera frame (OpenCV axes, metres).
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .._atomic import atomic_write
from .edges import EdgeMap, detect_edges, straightened
from .flat import flat_runs, join_flat_runs

__all__ = ["MIN_LINE_SLANT", "EdgeSegments", "match_edges", "pair_edges", "reconstruct_edges", "write_segments"]

#: Edges closer than this to the image rows (radians) are not matched along the rows.
MIN_LINE_SLANT = np.radians(2.0)


@dataclass(frozen=True)
class EdgeSegments:
    """``segments`` ``(k, 2, 3)`` end points (metres, left camera frame); ``colours`` ``(k, 6)``
    ``[r₁ g₁ b₁ r₂ g₂ b₂]`` in [0, 1] (bright side first); ``support`` ``(k,)`` matched edge
    pixels behind each segment; ``points`` ``(m, 3)`` every triangulated edge pixel."""

    segments: NDArray[np.float64]
    colours: NDArray[np.float64]
    support: NDArray[np.int64]
    points: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.segments)

    def transformed(self, matrix) -> "EdgeSegments":
        """The same segments in another frame (4 × 4 left camera → that frame)."""
        m = np.asarray(matrix, dtype=np.float64)
        seg = self.segments @ m[:3, :3].T + m[:3, 3]
        return EdgeSegments(seg, self.colours, self.support, self.points @ m[:3, :3].T + m[:3, 3])


def _for_matching(edges: EdgeMap, min_slant: float, min_line_slant: float, line_radius: float):
    """The positions and tangents matching uses, and how far (pixels) along its tangent each edge
    pixel may be extended to another row: a pixel's own for edges at least ``min_slant`` from the
    rows (reach 1.5 px); for shallower ones, down to ``min_line_slant``, those of the straight line
    through their run (:func:`.edges.straightened`; reach ``line_radius``, the line's extent)."""
    line = straightened(edges, radius=line_radius)
    steep = np.abs(edges.tangent[:, 1]) >= np.sin(min_slant)
    shallow = ~steep & (np.abs(line.tangent[:, 1]) >= np.sin(min_line_slant))
    position = np.where(steep[:, None], edges.position, line.position)
    tangent = np.where(steep[:, None], edges.tangent, line.tangent)
    reach = np.where(steep, 1.5, np.where(shallow, line_radius, np.nan))
    return position, tangent, reach


def _best_matches(a: EdgeMap, a_geo, b: EdgeMap, b_geo, sign: float, d_min, d_max, max_angle, max_colour,
                  uniqueness):
    """For each edge of ``a``, the index into ``b`` of its match (−1 if none) and the sub-pixel
    position in ``b`` on ``a``'s row. ``*_geo``: :func:`_for_matching` of each map (pixels with
    NaN reach are not matched). ``sign``: +1 for a = left (disparity u_a − u_b), −1 for a = right."""
    cos_max = np.cos(max_angle)
    (pos_a, tan_a, reach_a), (pos_b, tan_b, reach_b) = a_geo, b_geo
    rows_b: dict[int, NDArray[np.int64]] = {}
    for idx in np.flatnonzero(np.isfinite(reach_b)):
        rows_b.setdefault(int(b.pixel[idx, 1]), []).append(idx)
    rows_b = {k: np.asarray(v) for k, v in rows_b.items()}
    match = np.full(len(a), -1, dtype=np.int64)
    where = np.full(len(a), np.nan)
    for i in np.flatnonzero(np.isfinite(reach_a)):
        v = int(a.pixel[i, 1])
        cand = [rows_b[r] for r in (v - 1, v, v + 1) if r in rows_b]
        if not cand:
            continue
        c = np.concatenate(cand)
        row = pos_a[i, 1]
        u_b = pos_b[c, 0] + (row - pos_b[c, 1]) * tan_b[c, 0] / tan_b[c, 1]
        d = sign * (pos_a[i, 0] - u_b)
        keep = (d >= d_min) & (d <= d_max) & (np.abs(tan_b[c] @ tan_a[i]) >= cos_max) \
            & (np.abs(u_b - pos_b[c, 0]) <= reach_b[c])
        if not keep.any():
            continue
        c, u_b, d = c[keep], u_b[keep], d[keep]
        cost = np.sqrt(((b.colour_plus[c] - a.colour_plus[i]) ** 2).sum(1)
                       + ((b.colour_minus[c] - a.colour_minus[i]) ** 2).sum(1))
        # Same polarity expected: gradients should agree in sign, not only as axes.
        cost = np.where(b.normal[c] @ a.normal[i] > 0, cost, np.inf)
        # Ties between pixels of one edge run on adjacent rows go to the nearest row.
        cost = cost + 0.005 * np.abs(pos_b[c, 1] - row)
        order = np.argsort(cost)
        best = order[0]
        if not cost[best] <= max_colour:
            continue
        # A runner-up at another disparity that is about as good makes the match ambiguous.
        others = order[1:][np.abs(d[order[1:]] - d[best]) > 1.0]
        if len(others) and cost[others[0]] < uniqueness * cost[best] + 0.02:
            continue
        match[i], where[i] = c[best], u_b[best]
    return match, where


def match_edges(left: EdgeMap, right: EdgeMap, *, d_min: float = 1.0, d_max: float = 400.0,
                max_angle: float = np.radians(20.0), min_slant: float = np.radians(20.0),
                min_line_slant: float = MIN_LINE_SLANT, line_radius: float = 12.0,
                max_colour: float = 0.25, uniqueness: float = 1.5):
    """Matches of left edges in the right image (module docstring), mutual best matches only:
    ``(left indices (m,), disparities (m,), left positions (m, 2))`` — the positions are the
    pixels' own, or on their run's line for edges shallower than ``min_slant``."""
    if not (0 <= min_line_slant <= min_slant < np.pi / 2 and line_radius > 0):
        raise ValueError(f"need 0 <= min_line_slant <= min_slant < pi/2 and line_radius > 0, got "
                         f"{min_line_slant}, {min_slant}, {line_radius}")
    geo_l = _for_matching(left, min_slant, min_line_slant, line_radius)
    geo_r = _for_matching(right, min_slant, min_line_slant, line_radius)
    args = (d_min, d_max, max_angle, max_colour, uniqueness)
    lr, u_r = _best_matches(left, geo_l, right, geo_r, 1.0, *args)
    rl, _ = _best_matches(right, geo_r, left, geo_l, -1.0, *args)
    i = np.flatnonzero(lr >= 0)
    mutual = rl[lr[i]]
    # The right pixel's own best left match must be this left pixel or a neighbour on its run.
    close = np.zeros(len(i), dtype=bool)
    ok = mutual >= 0
    close[ok] = np.abs(left.position[mutual[ok]] - left.position[i[ok]]).max(axis=1) <= 2.0
    i = i[close]
    uv = geo_l[0][i]
    return i, uv[:, 0] - u_r[i], uv


def _dominant(t: NDArray[np.float64], tol: float) -> NDArray[np.bool_]:
    cos = np.abs(t @ t.T)
    support = (cos >= np.cos(tol)).sum(axis=1)
    return cos[int(np.argmax(support))] >= np.cos(tol)


def _fit_line(p: NDArray[np.float64]):
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)
    return c, vt[0], s


def reconstruct_edges(left_image, right_image, *, focal: float, cx: float, cy: float, baseline: float,
                      cell: int = 10, min_support: int = 5, edges: dict | None = None,
                      matching: dict | None = None, flat_join: float | None = 3.0) -> EdgeSegments:
    """3-D edge segments from a rectified pair (module docstring). ``focal`` (pixels), principal
    point ``(cx, cy)`` (pixels), ``baseline`` (metres; the right camera at ``+baseline`` along
    the left camera's x axis). ``edges`` / ``matching``: keyword settings of
    :func:`detect_edges` / :func:`match_edges`. ``flat_join``: how far (pixels) the end of an
    edge along the rows may lie from reconstructed segments to be lifted through them
    (:mod:`.flat`); ``None``: such edges are left out."""
    for name, val in (("focal", focal), ("baseline", baseline)):
        if not (np.isfinite(val) and val > 0):
            raise ValueError(f"{name} must be a finite number > 0, got {val}")
    if not (np.isfinite(cx) and np.isfinite(cy)):
        raise ValueError(f"the principal point must be finite, got ({cx}, {cy})")
    if np.shape(left_image) != np.shape(right_image):
        raise ValueError(f"the images differ in size: {np.shape(left_image)} and {np.shape(right_image)}")
    if flat_join is not None and not (np.isfinite(flat_join) and flat_join > 0):
        raise ValueError(f"flat_join must be a number of pixels > 0 or None, got {flat_join}")
    if not (isinstance(cell, (int, np.integer)) and cell >= 2 and isinstance(min_support, (int, np.integer))
            and min_support >= 3):
        raise ValueError(f"cell must be an int >= 2 pixels and min_support an int >= 3, got {cell}, {min_support}")
    el = detect_edges(left_image, **(edges or {}))
    er = detect_edges(right_image, **(edges or {}))
    idx, disparity, uv = match_edges(el, er, **(matching or {}))
    z = focal * baseline / disparity
    pts = np.column_stack([(uv[:, 0] - cx) * z / focal, (uv[:, 1] - cy) * z / focal, z])

    key = el.component[idx] * 10_000_000 + (el.pixel[idx, 1] // cell) * 100_000 + el.pixel[idx, 0] // cell
    order = np.argsort(key, kind="stable")
    bounds = np.flatnonzero(np.diff(key[order])) + 1
    segments, colours, support = [], [], []
    for group in np.split(order, bounds):
        if len(group) < min_support:
            continue
        group = group[_dominant(el.tangent[idx[group]], np.radians(12.0))]
        if len(group) < min_support:
            continue
        p = pts[group]
        c, direction, _ = _fit_line(p)
        resid = np.linalg.norm(np.cross(p - c, direction), axis=1)
        mad = np.median(resid) + 1e-12
        inl = resid <= 3.0 * 1.4826 * mad + 1e-4
        if inl.sum() < min_support:
            continue
        group, p = group[inl], p[inl]
        c, direction, _ = _fit_line(p)
        s = (p - c) @ direction
        lo, hi = np.percentile(s, [5, 95])
        if hi - lo <= 0:
            continue
        segments.append([c + lo * direction, c + hi * direction])
        e = idx[group]
        colours.append(np.concatenate([np.median(el.colour_plus[e], axis=0), np.median(el.colour_minus[e], axis=0)]))
        support.append(len(group))
    seg = np.asarray(segments, dtype=np.float64).reshape(-1, 2, 3)
    col = np.asarray(colours, dtype=np.float64).reshape(-1, 6)
    sup = np.asarray(support, dtype=np.int64)
    if flat_join is not None:
        # Edges too close to the rows to match: lifted through the corners they run between.
        slant = (matching or {}).get("min_line_slant", MIN_LINE_SLANT)
        ends, run_colours, pixels = flat_runs(el, max_slant=slant)
        f_seg, f_col, run = join_flat_runs(ends, run_colours, seg, col, focal=focal, cx=cx, cy=cy, join=flat_join)
        seg, col, sup = np.concatenate([seg, f_seg]), np.concatenate([col, f_col]), np.concatenate([sup, pixels[run]])
    return EdgeSegments(seg, col, sup, pts)


def pair_edges(pair, **kw) -> EdgeSegments:
    """:func:`reconstruct_edges` of a rendered :class:`graspdens.stereo.StereoPair` (its rig's
    intrinsics and baseline), segments in the left camera frame."""
    k = pair.rig.intrinsics
    return reconstruct_edges(pair.left, pair.right, focal=k.fx, cx=k.cx, cy=k.cy, baseline=pair.rig.baseline, **kw)


def write_segments(path, segments, colours=None) -> Path:
    """Write segments ``(k, 2, 3)`` (metres) and optional colours ``(k, 6)`` in [0, 1] as the
    text format of :func:`graspdens.io.read_segments` (``x1 y1 z1 x2 y2 z2 [r1 g1 b1 r2 g2 b2]``,
    colours as floats), atomically."""

    seg = np.asarray(segments, dtype=np.float64)
    if seg.ndim != 3 or seg.shape[1:] != (2, 3) or not np.isfinite(seg).all():
        raise ValueError(f"segments must be a finite (k, 2, 3) array, got shape {seg.shape}")
    table = seg.reshape(-1, 6)
    header = "x1 y1 z1 x2 y2 z2 (metres)"
    if colours is not None:
        col = np.asarray(colours, dtype=np.float64)
        if col.shape != (len(seg), 6) or not np.isfinite(col).all() or col.min() < 0 or col.max() > 1:
            raise ValueError(f"colours must be ({len(seg)}, 6) RGB floats in [0, 1], got shape {col.shape}")
        table = np.hstack([table, col])
        header += " r1 g1 b1 r2 g2 b2 (0-1)"
    out = Path(path)
    # No colour exceeds 1, so read_segments takes the block as 0-1 floats.
    atomic_write(out, lambda f: np.savetxt(f, table, fmt="%.9g", header=f"graspdens edge segments: {header}"))
    return out
