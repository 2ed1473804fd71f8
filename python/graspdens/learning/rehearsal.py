"""Rehearsing the most likely grasps on the believed scene before executing one.

The robot believes the object is at ``object_pose`` on its table; the truth differs by the
pose estimate's error, which on a table is a small planar motion (the support prior fixes the
height and the tilt; measured on the wine glass: 0.35 mm median in x–y, an arbitrary yaw for a
solid of revolution). A grasp density learned to a success criterion (Ferrari–Canny ε ≥ the
threshold) holds grasps whose ε sits just above it, and a sub-millimetre error tips some of
them below (measured on the wine glass: the estimated-pose grasp that failed had ε 0.043
against 0.059 at the true pose).

Rehearsal asks the simulator, on the robot's *belief* — the object at the estimated pose, the
believed table — how each of the ``k`` best candidates fares under ``m`` draws of that planar
error: ``E_j = T(c + s_j) · R_n(θ_j) · T(−c)`` in the world, ``c`` the believed object position,
``n`` the table normal, ``s_j ~ N(0, σ_t² I₂)`` in the table plane, ``θ_j ~ N(0, σ_r²)`` (the
first draw is the identity). The believed object is then at ``E_j ∘ object_pose`` and the grasp,
in its frame, at ``(E_j ∘ object_pose)⁻¹ ∘ g``; a planar motion leaves the table plane where it
is, so one simulator with the believed table serves every draw. The executed grasp is the
candidate with the most rehearsed successes, ties broken by the mean ε, then by rank.

This goes beyond the thesis (its robot executed the maximum-likelihood grasp): it uses only
what the robot has — its object model, its pose estimate and its table — never the truth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..conventions import compose_poses, invert_pose, matrix_from_quat, quat_from_axis_angle

__all__ = ["REHEARSAL_ERROR", "REHEARSAL_ERROR_REVOLUTION", "REHEARSAL_DRAWS", "Rehearsal", "planar_errors", "rehearse",
           "check_rehearsal", "check_error_pair"]

#: Planar pose error rehearsed: σ_t 1 mm per in-plane axis, σ_r 0.02 rad (1.1°) of yaw —
#: about three times the median error of the tabletop estimates (docs/robot.md).
REHEARSAL_ERROR = (0.001, 0.02)
#: The same for an upright solid of revolution, whose estimated yaw is arbitrary: σ_r = π, a
#: wrapped normal within 1 % of uniform on the circle (circular variance 1 − e^(−π²/2) = 0.993).
#: The simulated parts are symmetric only under turns by 22.5° (:mod:`graspdens.grasp.revolution`)
#: and their facet normals, which decide ε, differ in between.
REHEARSAL_ERROR_REVOLUTION = (0.001, math.pi)
#: Error draws per rehearsed candidate (the first is the estimate itself).
REHEARSAL_DRAWS = 16


@dataclass(frozen=True)
class Rehearsal:
    """What the rehearsal found: per rehearsed candidate (rank order), its successes out of
    ``draws`` and its mean ε; ``chosen`` the index (into that order) that was executed."""

    successes: np.ndarray
    mean_epsilon: np.ndarray
    draws: int
    chosen: int


def check_rehearsal(rehearse, error) -> tuple[int, tuple[float, float]]:
    """``(k, (σ_t, σ_r))`` checked: ``k`` an int in [0, 1000] (0: no rehearsal), the error a pair
    of finite numbers ≥ 0 (metres, radians ≤ π)."""
    if isinstance(rehearse, bool) or not isinstance(rehearse, (int, np.integer)) or not 0 <= rehearse <= 1000:
        raise ValueError(f"rehearse must be an int within [0, 1000] (candidates rehearsed; 0: none), "
                         f"got {rehearse!r}")
    return int(rehearse), check_error_pair(error, "rehearsal_error")


def check_error_pair(value, name: str, expected: str = "a pair (metres, radians)") -> tuple[float, float]:
    """``(σ_t m, σ_r rad)`` of finite numbers ≥ 0 with σ_r ≤ π; TypeError / ValueError naming
    ``name`` otherwise (``expected`` describes the accepted values in the TypeError)."""
    try:
        st, sr = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be {expected}, got {value!r}") from None
    if not (math.isfinite(st) and math.isfinite(sr) and st >= 0 and 0 <= sr <= math.pi):
        raise ValueError(f"{name} must be (σ_t ≥ 0 m, 0 ≤ σ_r ≤ π rad), got ({st}, {sr})")
    return st, sr


def planar_errors(object_pose, table_world, error, draws: int, seed: int) -> np.ndarray:
    """``(draws, 7)`` world-frame planar motions ``E_j`` (module doc); ``E_0`` is the identity."""
    rng = np.random.default_rng(seed)
    rt = matrix_from_quat(np.asarray(table_world[3:], dtype=np.float64))
    ex, ey, n = rt[:, 0], rt[:, 1], rt[:, 2]
    c = np.asarray(object_pose[:3], dtype=np.float64)
    s = rng.normal(0.0, error[0], (draws, 2))
    th = rng.normal(0.0, error[1], draws)
    s[0], th[0] = 0.0, 0.0
    q = quat_from_axis_angle(np.broadcast_to(n, (draws, 3)), th)
    # E = T(c + s) R T(−c): translation c + s − R c.
    t = c[None, :] + s[:, :1] * ex + s[:, 1:] * ey - np.einsum("kij,j->ki", matrix_from_quat(q), c)
    return np.column_stack([t, q])


def rehearse(simulator, grasps_world, object_pose, table_world, *, error=REHEARSAL_ERROR,
             draws: int = REHEARSAL_DRAWS, seed: int = 0) -> Rehearsal:
    """Simulate each of ``grasps_world`` ``(k, 7)`` (rank order) under ``draws`` planar errors
    of the believed ``object_pose``; ``simulator`` holds the believed table in the object frame."""
    g = np.asarray(grasps_world, dtype=np.float64).reshape(-1, 7)
    k = len(g)
    if k == 0:
        raise ValueError("rehearse needs at least one grasp, got an empty set")
    if isinstance(draws, bool) or not isinstance(draws, (int, np.integer)) or not 1 <= draws <= 10_000:
        raise ValueError(f"draws must be an int within [1, 10000], got {draws!r}")
    error = check_error_pair(error, "error")
    errors = planar_errors(object_pose, table_world, error, draws, seed)
    believed = compose_poses(errors, np.broadcast_to(np.asarray(object_pose, np.float64), (draws, 7)))
    inv = invert_pose(believed)                                       # (draws, 7)
    local = compose_poses(np.repeat(inv, k, axis=0), np.tile(g, (draws, 1)))  # draw-major
    results = simulator.trials(local, workers=1, progress=False)
    ok = np.array([r.success for r in results], dtype=bool).reshape(draws, k)
    eps = np.array([r.epsilon for r in results], dtype=np.float64).reshape(draws, k)
    successes, mean_eps = ok.sum(axis=0), eps.mean(axis=0)
    # Lexicographic: most successes, then highest mean ε, then the better rank (lower index).
    order = np.lexsort((np.arange(k), -mean_eps, -successes))
    return Rehearsal(successes, mean_eps, int(draws), int(order[0]))
