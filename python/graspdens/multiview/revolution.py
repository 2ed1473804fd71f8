"""The axis of a near-revolution surface from oriented points (Pottmann's line-complex fit).

Every surface normal of a surface of revolution meets its axis. With Plücker coordinates — a
normal line through ``p`` with direction ``n`` has moment ``m = p × n``; the axis has direction
``a`` (unit) and moment ``ā`` — two lines meet exactly when ``a · m + ā · n = 0``. The axis is
therefore the least-squares solution of

    min over (a, ā)   Σ_i (a · m_i + ā · n_i)²     subject to  |a| = 1,

a 6 × 6 quadratic form: eliminating ``ā`` (``ā = −M_nn⁻¹ M_nm a``) leaves the smallest
eigenvector of the 3 × 3 Schur complement for ``a``. A residual ``a · m + ā · n`` is the
distance between the normal line and the axis times the sine of their angle (metres). A trimmed
refit (the 70 % best-fitting normals, twice) ignores parts that are not of revolution (a
mug's handle, a teapot's spout). Points are centred first so that moments stay well scaled.

Used by :mod:`.pairwise` and :mod:`.reseat` to enumerate the placements a near-symmetric body
leaves open (:func:`turn_probes`: turns about its axis, flips across it).
"""
from __future__ import annotations

from dataclasses import dataclass

import math

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

__all__ = ["Axis", "fit_revolution_axis", "about_line", "turn_probes"]


@dataclass(frozen=True)
class Axis:
    """``point`` on the axis (the foot of the perpendicular from the points' centroid) and unit
    ``direction``; ``rms``: RMS residual of the kept normals (metres)."""

    point: NDArray[np.float64]
    direction: NDArray[np.float64]
    rms: float


def _solve(m, n, w):
    rows = np.hstack([m, n]) * np.sqrt(w)[:, None]
    q = rows.T @ rows
    q_mm, q_mn, q_nn = q[:3, :3], q[:3, 3:], q[3:, 3:]
    # Normals of a cylinder all lie in one plane (q_nn is singular along the axis): a tiny ridge
    # term fixes the free component of ā, which is removed below anyway.
    ridge = 1e-9 * max(np.trace(q_nn), 1e-300) * np.eye(3)
    elim = np.linalg.solve(q_nn + ridge, q_mn.T)
    schur = q_mm - q_mn @ elim
    vals, vecs = np.linalg.eigh((schur + schur.T) / 2)
    a = vecs[:, 0]
    a_bar = -elim @ a
    a_bar -= a * (a @ a_bar)   # a real line's moment is perpendicular to its direction
    return a, a_bar


def fit_revolution_axis(points: NDArray[np.float64], normals: NDArray[np.float64], *,
                        keep: float = 0.7, rounds: int = 2) -> Axis:
    """Axis of revolution best met by the normal lines of ``points`` ``(n, 3)`` with unit
    ``normals`` ``(n, 3)``; ``keep``: fraction of normals kept by each trimmed refit."""
    points = np.asarray(points, dtype=np.float64)
    normals = np.asarray(normals, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3 or normals.shape != points.shape:
        raise ValueError(f"points and normals must both have shape (n, 3), got {points.shape} and {normals.shape}")
    if len(points) < 6:
        raise ValueError(f"an axis fit needs at least 6 oriented points, got {len(points)}")
    if not 0.0 < keep <= 1.0:
        raise ValueError(f"keep must lie in (0, 1], got {keep}")
    centre = points.mean(axis=0)
    p = points - centre
    m = np.cross(p, normals)
    w = np.ones(len(p))
    a, a_bar = _solve(m, normals, w)
    for _ in range(rounds):
        res = np.abs(m @ a + normals @ a_bar)
        w = (res <= np.quantile(res, keep)).astype(np.float64)
        a, a_bar = _solve(m, normals, w)
    res = m @ a + normals @ a_bar
    rms = float(np.sqrt(np.sum(w * res ** 2) / w.sum()))
    return Axis(point=centre + np.cross(a, a_bar), direction=a, rms=rms)


def about_line(point, direction, angle) -> NDArray[np.float64]:
    """4 × 4 rotation by ``angle`` (radians) about the line through ``point`` along unit
    ``direction``."""
    m = np.eye(4)
    m[:3, :3] = Rotation.from_rotvec(np.asarray(direction) * angle).as_matrix()
    m[:3, 3] = point - m[:3, :3] @ point
    return m


def turn_probes(placed: NDArray[np.float64], axis: Axis, start, turns: int) -> list[NDArray[np.float64]]:
    """``start`` (4 × 4 placement of a view whose points land at ``placed``) turned about
    ``axis`` by every ``360° / turns`` step, each also flipped across the axis; ``start``
    itself is not among them (``2 · turns − 1`` placements).

    The half turn across the axis is about the line through the foot of the placed points'
    centroid, perpendicular to the axis and pointing at that centroid: it maps a patch of a
    cylinder onto itself upside down."""
    centre = placed.mean(axis=0)
    foot = axis.point + axis.direction * ((centre - axis.point) @ axis.direction)
    across = centre - foot
    across -= axis.direction * (across @ axis.direction)
    if np.linalg.norm(across) < 1e-9:
        across = np.cross(axis.direction, [1.0, 0.0, 0.0])
        if np.linalg.norm(across) < 1e-6:
            across = np.cross(axis.direction, [0.0, 1.0, 0.0])
    flip = about_line(foot, across / np.linalg.norm(across), math.pi)
    out = []
    for k in range(turns):
        turn = about_line(axis.point, axis.direction, 2.0 * math.pi * k / turns)
        if k:
            out.append(turn @ start)
        out.append(turn @ flip @ start)
    return out
