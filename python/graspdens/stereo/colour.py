"""One-sided colour edges: what makes colour usable for pose estimation on stereo edges.

An edge particle carries the colours of its two sides ``(c₁, c₂)``, and the appearance kernel
(:mod:`graspdens.density`, ``docs/vision.md``) compares both sides at once. A mesh edge between
two faces has both face colours; but a *silhouette* seen by a camera has the object on one side
and whatever lies behind on the other — the table, another object. Compared as a pair, the
background side makes every silhouette particle disagree with the model (its factor
``exp(−|c_B − c_background|² / 2σ_c²)`` is ≈ 0), so only interior edges count, and on the test
cube the search then fails (measured: ADD ≈ 100 mm with colour, ≈ 1 mm colour-blind).

:func:`one_sided` splits every particle into two, one per side, each carrying its side's colour
twice ``(c₁, c₁)``, ``(c₂, c₂)``, at half the weight. Applied to model *and* scene, a pair of
particles agrees when they share a side colour: an interior edge supports both halves of the
model particle, a silhouette supports the half of the face it bounds, and a background colour
supports nothing (unless it happens to be an object colour). Geometry is unchanged; the cost
is twice the particles.
"""
from __future__ import annotations

import numpy as np

from ..density import R3S2Density

__all__ = ["one_sided"]


def one_sided(density: R3S2Density) -> R3S2Density:
    """The one-sided colour version of an edge density with colour pairs (module docstring)."""
    if not isinstance(density, R3S2Density):
        raise TypeError(f"one_sided needs an R3S2Density, got {type(density).__name__}")
    a = density.appearance
    if a is None:
        raise ValueError("one_sided needs a density with colours (appearance); this one has none")
    p, w = density.particles, density.weights
    sides = np.vstack([np.hstack([a[:, :3], a[:, :3]]), np.hstack([a[:, 3:], a[:, 3:]])])
    return R3S2Density(np.vstack([p, p]), np.concatenate([w, w]) / 2,
                       position_bandwidth=density.position_bandwidth,
                       orientation_bandwidth=density.orientation_bandwidth,
                       appearance=sides, appearance_bandwidth=density.appearance_bandwidth)
