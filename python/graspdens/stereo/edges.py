"""Image edges with sub-pixel position, 2-D orientation and the colours on both sides.

Colour gradient (Di Zenzo): after Gaussian smoothing (``sigma`` pixels) each RGB channel ``c``
has Sobel derivatives ``(∂x c, ∂y c)``; the structure tensor ``S = Σ_c ∇c ∇cᵀ`` has largest
eigenvalue ``λ`` with eigenvector ``g`` — the direction across the edge, magnitude ``√λ``
(RGB units per pixel). An edge of contrast ``Δ`` (RGB distance between the two sides) has
peak magnitude ``≈ Δ / (σ √(2π))`` for a step edge, so thresholds are given as contrasts.

Edge pixels are local maxima of ``√λ`` along ``g`` (non-maximum suppression, bilinear
samples at ±1 px), kept by hysteresis (``low`` and ``high`` contrasts: a connected run of
pixels above ``low`` survives if one of them exceeds ``high``). The sub-pixel position is the
vertex of the parabola through the three samples along ``g``. ``g`` is signed to point from the
darker to the brighter side (luminance ``0.299 R + 0.587 G + 0.114 B``), so the same edge gets
the same sign in both images of a stereo pair; ``colour_plus`` / ``colour_minus`` are the image
colours ``side`` pixels beyond the edge along ``+g`` / ``−g`` (bilinear, unsmoothed image).
The tangent is ``g`` turned by 90°.

:func:`straightened` replaces each pixel's position and tangent by those of the straight line
fitted to its stretch of edge run: what matching needs on edges near the epipolar direction,
where a pixel's own tangent and sub-pixel offset are too noisy (:mod:`.reconstruct`).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import ndimage

__all__ = ["EdgeMap", "detect_edges", "straightened"]

_LUMA = np.array([0.299, 0.587, 0.114])


@dataclass(frozen=True)
class EdgeMap:
    """Edge pixels of one image, ``n`` rows each: ``position`` ``(n, 2)`` sub-pixel ``(u, v)``;
    ``pixel`` ``(n, 2)`` int; ``normal`` ``(n, 2)`` unit ``g`` (dark → bright); ``tangent``
    ``(n, 2)``; ``strength`` ``(n,)`` gradient magnitude; ``colour_plus``, ``colour_minus``
    ``(n, 3)`` RGB floats in [0, 1]; ``component`` ``(n,)`` label of the connected edge run."""

    position: NDArray[np.float64]
    pixel: NDArray[np.int64]
    normal: NDArray[np.float64]
    tangent: NDArray[np.float64]
    strength: NDArray[np.float64]
    colour_plus: NDArray[np.float64]
    colour_minus: NDArray[np.float64]
    component: NDArray[np.int64]

    def __len__(self) -> int:
        return len(self.position)


def _image(rgb) -> NDArray[np.float64]:
    a = np.asarray(rgb)
    if a.ndim != 3 or a.shape[2] != 3:
        raise ValueError(f"an image must have shape (h, w, 3) RGB, got {a.shape}")
    if a.shape[0] < 8 or a.shape[1] < 8:
        raise ValueError(f"an image must be at least 8 x 8 pixels, got {a.shape[1]} x {a.shape[0]}")
    if a.dtype == np.uint8:
        return a.astype(np.float64) / 255.0
    if not np.issubdtype(a.dtype, np.floating):
        raise TypeError(f"an image must be uint8 or float RGB in [0, 1], got dtype {a.dtype}")
    a = a.astype(np.float64)
    if not np.isfinite(a).all() or a.min() < 0 or a.max() > 1:
        raise ValueError("a float image must hold finite RGB values in [0, 1]")
    return a


def _sample(img, u, v):
    """Bilinear samples of an ``(h, w)`` or ``(h, w, c)`` image at ``(u, v)`` (edge-clamped)."""
    coords = np.vstack([v, u])
    if img.ndim == 2:
        return ndimage.map_coordinates(img, coords, order=1, mode="nearest")
    return np.stack([ndimage.map_coordinates(img[..., c], coords, order=1, mode="nearest")
                     for c in range(img.shape[2])], axis=1)


def detect_edges(image, *, sigma: float = 1.0, low: float = 0.04, high: float = 0.1,
                 side: float = 3.0, border: int = 4) -> EdgeMap:
    """Edges of an RGB image (``(h, w, 3)`` uint8, or floats in [0, 1]); module docstring.

    ``low``, ``high``: hysteresis thresholds as step contrasts (RGB distance between the sides);
    ``side``: how far (pixels) from the edge its side colours are read; pixels within
    ``border`` of the image frame are ignored.
    """
    img = _image(image)
    if not (sigma > 0 and 0 < low <= high and side > 0):
        raise ValueError(f"need sigma > 0, 0 < low <= high and side > 0; got sigma={sigma}, low={low}, "
                         f"high={high}, side={side}")
    smooth = ndimage.gaussian_filter(img, sigma=(sigma, sigma, 0))
    gx = np.stack([ndimage.sobel(smooth[..., c], axis=1) for c in range(3)], axis=-1) / 8.0
    gy = np.stack([ndimage.sobel(smooth[..., c], axis=0) for c in range(3)], axis=-1) / 8.0
    sxx, syy, sxy = (gx * gx).sum(-1), (gy * gy).sum(-1), (gx * gy).sum(-1)
    lam = 0.5 * (sxx + syy + np.sqrt((sxx - syy) ** 2 + 4 * sxy ** 2))
    mag = np.sqrt(lam)
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)
    # Contrast Δ of a step gives a peak of Δ / (σ √(2π)) after smoothing (Sobel/8 is a unit
    # central difference): thresholds in the same units.
    scale = 1.0 / (sigma * np.sqrt(2 * np.pi))
    lo_thr, hi_thr = low * scale, high * scale

    h, w = mag.shape
    cand = mag > lo_thr
    cand[:border], cand[-border:], cand[:, :border], cand[:, -border:] = False, False, False, False
    v, u = np.nonzero(cand)
    gu, gv = np.cos(theta[v, u]), np.sin(theta[v, u])
    m0 = mag[v, u]
    mp = _sample(mag, u + gu, v + gv)
    mm = _sample(mag, u - gu, v - gv)
    peak = (m0 >= mp) & (m0 > mm)
    keep = np.zeros((h, w), dtype=bool)
    keep[v[peak], u[peak]] = True
    labels, count = ndimage.label(keep, structure=np.ones((3, 3)))
    strong = np.zeros(count + 1, dtype=bool)
    strong[np.unique(labels[keep & (mag > hi_thr)])] = True
    strong[0] = False
    sel = peak & strong[labels[v, u]]
    v, u, gu, gv, m0, mp, mm = v[sel], u[sel], gu[sel], gv[sel], m0[sel], mp[sel], mm[sel]
    denom = mp - 2 * m0 + mm
    offset = np.where(denom < 0, 0.5 * (mm - mp) / np.where(denom < 0, denom, -1.0), 0.0)
    offset = np.clip(offset, -0.5, 0.5)
    pu, pv = u + offset * gu, v + offset * gv
    # Sign g from dark to bright.
    luma = img @ _LUMA
    flip = _sample(luma, pu + side * gu, pv + side * gv) < _sample(luma, pu - side * gu, pv - side * gv)
    gu, gv = np.where(flip, -gu, gu), np.where(flip, -gv, gv)
    plus = np.clip(_sample(img, pu + side * gu, pv + side * gv), 0, 1)
    minus = np.clip(_sample(img, pu - side * gu, pv - side * gv), 0, 1)
    normal = np.column_stack([gu, gv])
    return EdgeMap(position=np.column_stack([pu, pv]), pixel=np.column_stack([u, v]).astype(np.int64),
                   normal=normal, tangent=np.column_stack([-gv, gu]), strength=m0,
                   colour_plus=plus, colour_minus=minus, component=labels[v, u].astype(np.int64))


def straightened(edges: EdgeMap, *, radius: float = 8.0, max_turn: float = np.radians(15.0)) -> EdgeMap:
    """``edges`` with each pixel's ``position`` moved onto, and ``tangent`` / ``normal`` turned
    along, the total-least-squares line through its neighbours: the pixels of the same edge run
    (``component``) within ``radius`` pixels whose tangents lie within ``max_turn`` of its own
    (so that a line does not bend round a corner). With centroid ``c`` and scatter matrix
    ``M = Σ (p − c)(p − c)ᵀ`` of the neighbours, the line runs through ``c`` along ``M``'s major
    eigenvector ``t``; the pixel moves to ``c + ((p − c)·t) t``. The normal keeps its dark →
    bright sign. Pixels with fewer than 3 neighbours (themselves included) are left as they are.

    The line's offset across the edge averages the neighbours' sub-pixel errors (≈ 1/√n of a
    single pixel's), and its direction is exact for a straight edge — a pixel's own tangent
    errs by a degree or more, which becomes ``cot θ`` times larger along the row on an edge at
    ``θ`` from the rows.
    """
    from scipy.spatial import cKDTree

    if not (radius > 0 and 0 < max_turn < np.pi / 2):
        raise ValueError(f"need radius > 0 pixels and max_turn in (0, pi/2); got {radius}, {max_turn}")
    n = len(edges)
    if n == 0:
        return edges
    p = edges.position
    pairs = cKDTree(p).query_pairs(float(radius), output_type="ndarray")
    i = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(n)])
    j = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(n)])
    same = (edges.component[i] == edges.component[j]) \
        & (np.abs((edges.tangent[i] * edges.tangent[j]).sum(axis=1)) >= np.cos(max_turn))
    i, j = i[same], j[same]
    count = np.bincount(i, minlength=n).astype(np.float64)
    centre = np.column_stack([np.bincount(i, weights=p[j, k], minlength=n) for k in range(2)]) / count[:, None]
    q = p[j] - centre[i]
    sxx = np.bincount(i, weights=q[:, 0] * q[:, 0], minlength=n)
    syy = np.bincount(i, weights=q[:, 1] * q[:, 1], minlength=n)
    sxy = np.bincount(i, weights=q[:, 0] * q[:, 1], minlength=n)
    theta = 0.5 * np.arctan2(2 * sxy, sxx - syy)  # major axis of the 2 × 2 scatter matrix
    t = np.column_stack([np.cos(theta), np.sin(theta)])
    # Keep the old tangent's sense, so that the normal (t turned by -90°) keeps its sign.
    t *= np.where((t * edges.tangent).sum(axis=1) < 0, -1.0, 1.0)[:, None]
    ok = count >= 3
    moved = centre + ((p - centre) * t).sum(axis=1)[:, None] * t
    tangent = np.where(ok[:, None], t, edges.tangent)
    position = np.where(ok[:, None], moved, p)
    normal = np.column_stack([tangent[:, 1], -tangent[:, 0]])
    return EdgeMap(position=position, pixel=edges.pixel, normal=normal, tangent=tangent, strength=edges.strength,
                   colour_plus=edges.colour_plus, colour_minus=edges.colour_minus, component=edges.component)
