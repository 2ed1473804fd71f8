"""Settle transferred grasps along their approach onto a visual model (beyond the thesis).

A physically motivated pre-grasp approach: a robot that brings the open hand towards an object
along its approach axis stops when the palm is a few millimetres from the surface it sees. A
grasp moved by a part's alignment (Eq. 5.4, 5.7) keeps its orientation but may start a few
millimetres inside the novel object (initial collision) or beyond the simulated approach's 5 mm
reach (no contact) — the part's surface and the novel one differ by that much (radii,
thickness). ``settle_grasps`` moves each grasp along its own approach axis ``z`` only (no
rotation, no sideways motion) until the palm face is ``s`` from the nearest surface point in
front of it:

1. the *footprint*: the model's points whose distance from the approach line through the palm
   centre is at most ``palm_radius`` and that lie at most ``palm_depth`` behind the palm face
   (the palm cylinder and the space the hand sweeps ahead of it);
2. ``gap`` = the smallest axial offset ``(p − c)·z`` over the footprint — the first surface the
   palm meets (negative: the palm is already inside the surface);
3. the palm centre moves by ``(gap − s)·z``, ``s ~ U[standoff]`` (seeded, one draw per grasp;
   default 1–4 mm, the vision-based densities' stand-off). A grasp with no footprint point, or
   one that would move more than ``max_travel``, is left where it is (nothing it was aimed at).

The fingers are not modelled (they sit outside the palm's footprint at spread 0 until they
close); the default palm is the simulated Barrett's (radius 44.5 mm, depth 60 mm).
"""
from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from ..conventions import matrix_from_quat
from ..density import R3S2Density, SE3Density
from .initial import DEFAULT_STANDOFF, check_positive, check_seed, check_standoff, check_visual_model

__all__ = ["DEFAULT_MAX_TRAVEL", "settle_grasps", "settled_density"]

#: Largest move along the approach (m): a transferred grasp is a few millimetres off a surface
#: it was aimed at; one farther away was aimed at nothing this settle should find.
DEFAULT_MAX_TRAVEL = 0.02


def _palm() -> tuple[float, float]:
    from ..grasp.hand import BARRETT

    return BARRETT.palm_radius, BARRETT.palm_depth


def settle_grasps(grasps: ArrayLike, visual_model: R3S2Density, *,
                  standoff: tuple[float, float] = DEFAULT_STANDOFF, max_travel: float = DEFAULT_MAX_TRAVEL,
                  palm_radius: float | None = None, palm_depth: float | None = None,
                  seed: int = 0) -> NDArray[np.float64]:
    """Grasps ``(n, 7)`` (hand → object, metres) moved along their approach axes so that each
    palm face is ``s ~ U[standoff]`` from ``visual_model``'s first surface point in front of it
    (module docstring); ``(n, 7)``, orientations unchanged."""
    model = check_visual_model(visual_model)
    lo, hi = check_standoff(standoff)
    travel = check_positive(max_travel, "max_travel (m)", hi=1.0)
    r_def, d_def = _palm()
    radius = r_def if palm_radius is None else check_positive(palm_radius, "palm_radius (m)", hi=1.0)
    depth = d_def if palm_depth is None else check_positive(palm_depth, "palm_depth (m)", hi=1.0)
    x = np.array(grasps, dtype=np.float64, ndmin=2)
    if x.ndim != 2 or x.shape[1] != 7 or len(x) == 0:
        raise ValueError(f"grasps must have shape (n >= 1, 7), got {np.shape(grasps)}")
    if not np.all(np.isfinite(x)):
        raise ValueError("grasps must be finite")
    bad = np.flatnonzero(np.abs(np.linalg.norm(x[:, 3:], axis=1) - 1.0) > 1e-6)
    if len(bad):
        raise ValueError(f"grasps[{bad[0]}] has a non-unit quaternion (norm "
                         f"{np.linalg.norm(x[bad[0], 3:]):.6g}); poses are [x y z qw qx qy qz]")
    rng = np.random.default_rng(check_seed(seed))
    s = rng.uniform(lo, hi, size=len(x))
    z = matrix_from_quat(x[:, 3:])[:, :, 2]
    points = model.positions
    tree = cKDTree(points)
    # Every footprint point within max_travel ahead lies within this ball of the palm centre.
    reach = float(np.hypot(radius, max(depth, travel + hi)))
    for i, near in enumerate(tree.query_ball_point(x[:, :3], reach)):
        if not near:
            continue
        d = points[near] - x[i, :3]
        axial = d @ z[i]
        lateral2 = np.einsum("ij,ij->i", d, d) - axial * axial
        inside = (lateral2 <= radius * radius) & (axial >= -depth)
        if not inside.any():
            continue
        move = float(axial[inside].min()) - s[i]
        if abs(move) <= travel:
            x[i, :3] += move * z[i]
    return x


def settled_density(density: SE3Density, visual_model: R3S2Density, *, seed: int = 0, **options) -> SE3Density:
    """``density``'s particles settled on ``visual_model`` (:func:`settle_grasps`, ``options``),
    same weights and kernels."""
    if not isinstance(density, SE3Density):
        raise TypeError(f"density must be an SE3Density, got {type(density).__name__}")
    return SE3Density(settle_grasps(density.particles, visual_model, seed=seed, **options), density.weights,
                      position_bandwidth=density.position_bandwidth,
                      orientation_bandwidth=density.orientation_bandwidth, kernel=density.kernel,
                      cutoff=density.cutoff)
