"""Which grasps the arm can execute: the reach model of the robot scenario (SPEC §10).

A grasp ``g`` (hand → world, table top ``z = 0``) is *achievable* when

1. **approach cone** — the approach direction ``a = R(g)·e_z`` (hand +z) is within
   ``max_tilt`` of straight down: ``a · (0, 0, −1) ≥ cos(max_tilt)``. A 7-DOF arm mounted
   beside the table reaches a tabletop object from above and from the side, never upwards
   from below (the wrist would have to pass under the table top). The default, 90°, admits
   horizontal side approaches: they are the successful grasps of an upright mug (the
   initial density's particles approaching within 65° of straight down all fail with the
   table present, measured on an upright drop), and a narrower cone would exclude them;
2. **workspace** — the palm centre lies in the spherical shell ``min_reach ≤ |p − base| ≤
   max_reach`` around the shoulder ``base`` (default base 0.45 m from the table centre at
   table height, reach 0.15–0.85 m: a KUKA LWR-class arm with its hand);
3. **no initial collision** — the open hand at ``g`` penetrates neither the table nor the
   object at its *estimated* pose (:meth:`GraspSimulator.initial_collision` with the table).

Rejections are counted under the first failing reason, in this order (cheapest first).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..conventions import compose_poses, invert_pose, matrix_from_quat

__all__ = ["ReachModel", "REJECTIONS", "feasible_grasps"]

#: Rejection reasons, in the order they are tested.
REJECTIONS = ("approach cone", "workspace", "initial collision")


@dataclass(frozen=True)
class ReachModel:
    """Approach cone and workspace of the arm (module doc). Angles rad, lengths m, world frame."""

    max_tilt: float = math.radians(90.0)
    base: tuple = (0.0, -0.45, 0.0)
    min_reach: float = 0.15
    max_reach: float = 0.85

    def __post_init__(self) -> None:
        if not (isinstance(self.max_tilt, (int, float)) and 0.0 <= self.max_tilt <= math.pi):
            raise ValueError(f"max_tilt must be an angle within [0, π] rad, got {self.max_tilt!r}")
        b = np.asarray(self.base, dtype=np.float64)
        if b.shape != (3,) or not np.all(np.isfinite(b)):
            raise ValueError(f"base must be a finite point (x, y, z) in metres, got {self.base!r}")
        lo, hi = self.min_reach, self.max_reach
        if not (isinstance(lo, (int, float)) and isinstance(hi, (int, float))
                and 0.0 <= lo < hi and math.isfinite(hi)):
            raise ValueError(f"need 0 <= min_reach < max_reach < inf (m), got {lo!r}, {hi!r}")

    def approach_ok(self, grasps_world: np.ndarray) -> np.ndarray:
        """(n,) bool: approach within ``max_tilt`` of straight down."""
        a = matrix_from_quat(grasps_world[:, 3:])[..., :, 2]     # hand +z in the world
        return -a[:, 2] >= math.cos(self.max_tilt) - 1e-12

    def workspace_ok(self, grasps_world: np.ndarray) -> np.ndarray:
        """(n,) bool: palm centre within the reach shell around ``base``."""
        r = np.linalg.norm(grasps_world[:, :3] - np.asarray(self.base), axis=1)
        return (r >= self.min_reach) & (r <= self.max_reach)


def feasible_grasps(grasps_world, reach: ReachModel, simulator, object_pose) -> tuple[np.ndarray, dict]:
    """Feasibility of grasps ``(n, 7)`` (hand → world): ``(mask (n,), rejections per reason)``.

    ``simulator`` is a :class:`~graspdens.grasp.GraspSimulator` of the object whose table is
    the believed table in the object frame at its believed pose ``object_pose`` (object →
    world); grasps are moved into that frame, ``inv(object_pose) ∘ g``, for the collision test.
    """
    g = np.asarray(grasps_world, dtype=np.float64).reshape(-1, 7)
    ok = np.ones(len(g), dtype=bool)
    counts = {}
    for reason in REJECTIONS:
        idx = np.flatnonzero(ok)
        if reason == "approach cone":
            bad = ~reach.approach_ok(g[idx])
        elif reason == "workspace":
            bad = ~reach.workspace_ok(g[idx])
        else:
            local = compose_poses(invert_pose(object_pose)[None, :], g[idx])
            bad = simulator.initial_collision(local) if len(local) else np.zeros(0, dtype=bool)
        ok[idx[bad]] = False
        counts[reason] = int(bad.sum())
    return ok, counts
