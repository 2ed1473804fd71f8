"""First-hit ray casting against posed triangle meshes and a support box, with MuJoCo.

Why MuJoCo: ``mj_multiRay`` casts a fan of rays from one point (a camera centre) against
every geom, meshes through their BVH, and returns hit distances, geom ids and surface
normals; 640 × 480 rays against the 69 k-triangle bunny take ≈ 20–80 ms on one core, and
MuJoCo is already a dependency (grasp simulation). See docs/io.md for the alternatives.
Poses are 4 × 4 object → world matrices; the support box's top face is the plane z = 0.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from .conventions import pose_from_matrix

__all__ = ["MISS", "SUPPORT", "RayCaster"]

#: Label of a ray that hits nothing, and of the support box.
MISS, SUPPORT = -2, -1


class RayCaster:
    """A MuJoCo model of the support box and posed meshes; first hits of rays from a point."""

    def __init__(self, meshes: Sequence, table_half: float, table_thickness: float = 0.02):
        import mujoco

        self._mj = mujoco
        spec = mujoco.MjSpec()
        spec.worldbody.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, name="support",
                                size=[table_half, table_half, table_thickness / 2],
                                pos=[0, 0, -table_thickness / 2], contype=0, conaffinity=0)
        for i, mesh in enumerate(meshes):
            m = spec.add_mesh(name=f"mesh{i}")
            m.uservert = np.asarray(mesh.vertices, dtype=np.float32).ravel()
            m.userface = np.asarray(mesh.faces, dtype=np.int32).ravel()
            # Shell inertia: scanned meshes are not watertight, and inertia is irrelevant here.
            m.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            body = spec.worldbody.add_body(name=f"body{i}")
            body.add_freejoint()
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"mesh{i}", name=f"geom{i}",
                          contype=0, conaffinity=0)
        self.model = spec.compile()
        self.data = mujoco.MjData(self.model)
        # geom id → label (SUPPORT, object i → i); the extra last entry serves geom id −1 (miss)
        self.label_of_geom = np.full(self.model.ngeom + 1, MISS, dtype=np.int32)
        self.label_of_geom[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, "support")] = SUPPORT
        for i in range(len(meshes)):
            self.label_of_geom[mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_GEOM, f"geom{i}")] = i

    def set_poses(self, poses: Sequence[np.ndarray]) -> None:
        """Place object ``i`` at the 4 × 4 object → world transform ``poses[i]``."""
        for i, m in enumerate(poses):
            self.data.qpos[7 * i:7 * i + 7] = pose_from_matrix(m)
        self._mj.mj_kinematics(self.model, self.data)

    def cast(self, origin: np.ndarray, dirs: np.ndarray, normals: bool = False):
        """First hits of rays ``origin + s · dirs[i]`` (unit ``dirs``, world frame).

        Returns (labels, distances, world normals or None); a miss has label MISS, distance −1.
        """
        n = len(dirs)
        geom = np.empty(n, dtype=np.int32)
        dist = np.empty(n, dtype=np.float64)
        nrm = np.empty(3 * n, dtype=np.float64) if normals else None
        self._mj.mj_multiRay(self.model, self.data, np.asarray(origin, dtype=np.float64),
                             np.ascontiguousarray(dirs, dtype=np.float64).ravel(), None, True, -1,
                             geom, dist, nrm, n, 1e6)
        labels = self.label_of_geom[geom]
        return labels, dist, (nrm.reshape(n, 3) if normals else None)
