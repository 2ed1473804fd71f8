"""Rectified stereo pairs of a scene of coloured meshes, rendered offscreen with MuJoCo.

A :class:`StereoRig` is two identical pinhole cameras (square pixels, principal point at the
image centre) with parallel optical axes, the right camera displaced by ``baseline`` metres
along the left camera's x axis: the pair is *rectified* — a scene point projects to the same
row in both images, at disparity ``d = u_left − u_right = f · baseline / Z`` pixels (``Z`` its
depth). Camera frames follow OpenCV (x right, y down, z forward, SPEC §1); MuJoCo's cameras look
along −z with y up, hence the fixed rotation ``diag(1, −1, −1)`` between the two.

MuJoCo renders a vertical field of view ``fovy`` over ``height`` pixels with pixel edges at the
frustum's borders, so ``f = (height / 2) / tan(fovy / 2)`` and pixel centres lie at integers
with ``c = (size − 1) / 2``. Colours: each mesh is split into one geom per face colour (MuJoCo
colours a geom uniformly). ``ambient`` sets the headlight's ambient share (1: every face shows
its own colour exactly; below 1 the rest is diffuse light from the camera, shading faces by
their slant); there are no other lights, shadows or reflections.
"""
from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from ..conventions import matrix_from_pose, pose_from_matrix
from ..scenes import CameraIntrinsics

__all__ = ["StereoPair", "StereoRig", "render_stereo_pair", "look_at"]

_CV_TO_MJ = np.diag([1.0, -1.0, -1.0])


@dataclass(frozen=True)
class StereoRig:
    """Rectified stereo rig: image size, vertical field of view (radians), ``baseline``
    (metres) and ``pose`` ``(7,)`` of the left camera (OpenCV axes) → world."""

    width: int
    height: int
    fovy: float
    baseline: float
    pose: NDArray[np.float64]

    def __post_init__(self) -> None:
        if self.width < 8 or self.height < 8:
            raise ValueError(f"image size must be at least 8 x 8 pixels, got {self.width} x {self.height}")
        if not 0 < self.fovy < np.pi:
            raise ValueError(f"fovy must be an angle in (0, pi) radians, got {self.fovy}")
        if not (np.isfinite(self.baseline) and self.baseline > 0):
            raise ValueError(f"baseline must be a finite length > 0 metres, got {self.baseline}")

    @property
    def focal(self) -> float:
        """Focal length in pixels (both axes)."""
        return (self.height / 2) / np.tan(self.fovy / 2)

    @property
    def intrinsics(self) -> CameraIntrinsics:
        f = self.focal
        return CameraIntrinsics(self.width, self.height, f, f, (self.width - 1) / 2, (self.height - 1) / 2)

    def camera_matrices(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """4 × 4 camera → world of the left and right cameras (OpenCV axes)."""
        left = matrix_from_pose(self.pose)
        right = left.copy()
        right[:3, 3] += self.baseline * left[:3, 0]
        return left, right


@dataclass(frozen=True)
class StereoPair:
    """``left``, ``right``: ``(h, w, 3)`` uint8 images; ``depth_left``: ``(h, w)`` depth along
    the left optical axis (metres; the far clipping distance where nothing was hit);
    ``rig``: the :class:`StereoRig` that took them."""

    left: NDArray[np.uint8]
    right: NDArray[np.uint8]
    depth_left: NDArray[np.float32]
    rig: StereoRig


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> NDArray[np.float64]:
    """Pose ``(7,)`` of an OpenCV camera at ``eye`` looking at ``target``, image y along −``up``."""
    eye, target = np.asarray(eye, dtype=np.float64), np.asarray(target, dtype=np.float64)
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: the view direction is parallel to `up`; pass another up vector")
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    m[:3, 3] = eye
    return pose_from_matrix(m)


def _face_colour_groups(mesh):
    """[(faces, rgba floats)] — one group per distinct face colour (grey if the mesh has none)."""
    from ..visual import mesh_face_colours

    colours = mesh_face_colours(mesh)
    if colours is None:
        return [(np.arange(len(mesh.faces)), np.array([0.7, 0.7, 0.7, 1.0]))]
    keys, inverse = np.unique(np.round(colours * 255).astype(np.int64), axis=0, return_inverse=True)
    return [(np.flatnonzero(inverse.ravel() == i), np.append(k / 255.0, 1.0)) for i, k in enumerate(keys)]


def _model(objects, rig: StereoRig, ambient: float, background, supersample: int = 1):
    import mujoco

    spec = mujoco.MjSpec()
    spec.visual.global_.offwidth = rig.width * supersample
    spec.visual.global_.offheight = rig.height * supersample
    spec.visual.headlight.ambient = [ambient] * 3
    spec.visual.headlight.diffuse = [1.0 - ambient] * 3
    spec.visual.headlight.specular = [0.0] * 3
    spec.visual.rgba.fog = list(background) + [1.0]
    spec.visual.quality.shadowsize = 0
    spec.visual.map.znear = 0.01
    for i, (mesh, pose) in enumerate(objects):
        body = spec.worldbody.add_body(name=f"body{i}", pos=pose[:3], quat=pose[3:])
        for j, (faces, rgba) in enumerate(_face_colour_groups(mesh)):
            used, local = np.unique(mesh.faces[faces], return_inverse=True)
            m = spec.add_mesh(name=f"mesh{i}_{j}")
            verts = np.asarray(mesh.vertices[used], dtype=np.float64)
            if len(verts) < 4:
                # MuJoCo wants 4 vertices per mesh; an unused one (just behind the triangle)
                # changes nothing that is drawn.
                normal = np.cross(verts[1] - verts[0], verts[2] - verts[0])
                verts = np.vstack([verts, verts.mean(axis=0) - 1e-5 * normal / np.linalg.norm(normal)])
            m.uservert = verts.astype(np.float32).ravel()
            m.userface = local.reshape(-1, 3).astype(np.int32).ravel()
            m.inertia = mujoco.mjtMeshInertia.mjMESH_INERTIA_SHELL
            # MuJoCo smooths vertex normals across faces meeting at small angles; flat faces
            # are what a box-like object shows.
            m.smoothnormal = False
            body.add_geom(type=mujoco.mjtGeom.mjGEOM_MESH, meshname=f"mesh{i}_{j}", rgba=rgba,
                          contype=0, conaffinity=0)
    left, right = rig.camera_matrices()
    for name, cam in (("left", left), ("right", right)):
        q = pose_from_matrix(np.block([[cam[:3, :3] @ _CV_TO_MJ, cam[:3, 3:]], [np.zeros((1, 3)), np.ones((1, 1))]]))
        spec.worldbody.add_camera(name=name, pos=q[:3], quat=q[3:], fovy=float(np.degrees(rig.fovy)))
    return spec.compile()


def render_stereo_pair(objects: Sequence, rig: StereoRig, *, ambient: float = 1.0,
                       background=(0.0, 0.0, 0.0), supersample: int = 3) -> StereoPair:
    """Render ``objects`` — ``(trimesh.Trimesh, pose (7,) object → world)`` pairs, coloured by
    their face or vertex colours — with both cameras of ``rig``.

    ``ambient`` in [0, 1]: see the module docstring. ``background``: RGB floats of empty pixels.
    ``supersample``: each pixel is the mean of ``s × s`` rendered sub-pixels (anti-aliasing, as
    a camera integrates light over its pixel; without it edges are staircases and sub-pixel edge
    positions err by up to half a pixel). Sub-pixel block ``(s i … s i + s − 1)`` covers exactly
    pixel ``i``, so the intrinsics are unchanged. The depth image is the block's nearest depth.
    """
    if isinstance(supersample, bool) or not isinstance(supersample, (int, np.integer)) or not 1 <= supersample <= 8:
        raise ValueError(f"supersample must be an int in [1, 8], got {supersample!r}")
    import mujoco
    import trimesh

    if not 0.0 <= ambient <= 1.0:
        raise ValueError(f"ambient must lie in [0, 1], got {ambient}")
    objs = []
    for i, item in enumerate(objects):
        try:
            mesh, pose = item
        except (TypeError, ValueError):
            raise TypeError(f"objects[{i}] must be a (mesh, pose) pair") from None
        if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
            raise TypeError(f"objects[{i}]: the mesh must be a non-empty trimesh.Trimesh")
        from ..conventions import as_pose

        objs.append((mesh, as_pose(pose, f"objects[{i}] pose")))
    if not objs:
        raise ValueError("render_stereo_pair needs at least one object")
    k = int(supersample)
    w, h = rig.width * k, rig.height * k
    model = _model(objs, rig, float(ambient), [float(c) for c in background], k)
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    ctx = _gl_context(w, h)
    ctx.make_current()
    try:
        con = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_100.value)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN.value, con)
        scene = mujoco.MjvScene(model, maxgeom=10_000)
        option = mujoco.MjvOption()
        rect = mujoco.MjrRect(0, 0, w, h)
        near = model.vis.map.znear * model.stat.extent
        far = model.vis.map.zfar * model.stat.extent
        images = []
        for name in ("left", "right"):
            cam = mujoco.MjvCamera()
            cam.type = mujoco.mjtCamera.mjCAMERA_FIXED
            cam.fixedcamid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name)
            mujoco.mjv_updateScene(model, data, option, None, cam, mujoco.mjtCatBit.mjCAT_ALL.value, scene)
            mujoco.mjr_render(rect, scene, con)
            rgb = np.empty((h, w, 3), dtype=np.uint8)
            raw = np.empty((h, w), dtype=np.float32)
            mujoco.mjr_readPixels(rgb, raw, rect, con)
            # OpenGL rows run bottom-up; the depth buffer holds z_ndc mapped to [0, 1]:
            # linear depth = near / (1 − z (1 − near / far)).
            rgb, raw = rgb[::-1].astype(np.float64), raw[::-1].astype(np.float64)
            rgb[raw >= 1.0] = np.asarray(background, dtype=np.float64) * 255
            depth = near / (1.0 - raw * (1.0 - near / far))
            rgb = rgb.reshape(rig.height, k, rig.width, k, 3).mean(axis=(1, 3))
            rgb = np.clip(np.rint(rgb), 0, 255).astype(np.uint8)
            depth = depth.reshape(rig.height, k, rig.width, k).min(axis=(1, 3)).astype(np.float32)
            images.append((rgb, depth))
        con.free()
    finally:
        ctx.free()
    return StereoPair(left=images[0][0], right=images[1][0], depth_left=images[0][1], rig=rig)


def _gl_context(width: int, height: int):
    """An offscreen OpenGL context: EGL (or OSMesa if ``MUJOCO_GL=osmesa``) on a headless Linux
    machine — chosen here, so rendering works whatever MuJoCo picked when first imported —
    else MuJoCo's default backend."""
    if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
        if os.environ.get("MUJOCO_GL", "").lower() == "osmesa":
            from mujoco.osmesa import GLContext
        else:
            from mujoco.egl import GLContext
    else:
        from mujoco.gl_context import GLContext
    try:
        return GLContext(width, height)
    except Exception as exc:  # noqa: BLE001 - backends raise assorted errors
        raise RuntimeError(f"cannot create an offscreen OpenGL context for MuJoCo ({exc}); on a headless "
                           "machine install EGL (libegl1) or OSMesa and set MUJOCO_GL=egl or osmesa") from exc
