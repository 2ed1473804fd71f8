"""Pictures of a grasp trial: hand, object, contacts (dots + inward normals), ε in the title.

Offscreen MuJoCo rendering when an OpenGL context can be made (headless: set ``MUJOCO_GL=egl``
or ``osmesa`` *before* mujoco is first imported; the ``graspdens trial`` command does this),
else a matplotlib 3-D drawing of the same scene. Both write a PNG via matplotlib.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

__all__ = ["render_trial", "trial_title"]

BACKENDS = ("auto", "mujoco", "matplotlib")


def trial_title(sim, result) -> str:
    return (f"{sim.object.name}: {result.reason}, ε = {result.epsilon:.3f}, "
            f"{len(result.contacts)} contacts")


def _scene_model(sim, result):
    """A MuJoCo model with the visual mesh and the hand posed as at the end of ``result``."""
    import mujoco

    from .simulator import model_xml
    m = mujoco.MjModel.from_xml_string(model_xml(sim.object, sim.geometry, lookahead=1e-4,
                                                 visual=True))
    d = mujoco.MjData(m)
    d.qpos[:7] = result.pose
    j = result.joints
    for name, val in (("f1_spread", j[0]), ("f2_spread", j[0]), ("f1_prox", j[1]),
                      ("f1_dist", j[2]), ("f2_prox", j[3]), ("f2_dist", j[4]),
                      ("f3_prox", j[5]), ("f3_dist", j[6])):
        d.qpos[m.joint(name).qposadr[0]] = val
    mujoco.mj_kinematics(m, d)
    return m, d


def _camera(sim, result):
    """Look at the object from the side of the approach, slightly above and off-axis."""
    c = sim.object.center
    pos = result.pose[:3]
    v = pos - c
    azimuth = float(np.degrees(np.arctan2(v[1], v[0]))) + 60.0
    return dict(lookat=c, distance=4.0 * max(sim.object.radius, 0.05), azimuth=azimuth,
                elevation=-25.0)


def _render_mujoco(sim, result, width, height) -> np.ndarray:
    import mujoco
    m, d = _scene_model(sim, result)
    renderer = mujoco.Renderer(m, height, width)
    try:
        cam = mujoco.MjvCamera()
        cfg = _camera(sim, result)
        cam.lookat[:] = cfg["lookat"]
        cam.distance, cam.azimuth, cam.elevation = cfg["distance"], cfg["azimuth"], cfg["elevation"]
        opt = mujoco.MjvOption()
        opt.geomgroup[:] = 0
        opt.geomgroup[0] = opt.geomgroup[1] = 1      # hand + visual mesh, not the convex parts
        renderer.update_scene(d, camera=cam, scene_option=opt)
        scn = renderer.scene
        c = result.contacts
        for p, n in zip(c.positions, c.normals):
            if scn.ngeom + 2 > scn.maxgeom:
                break
            mujoco.mjv_initGeom(scn.geoms[scn.ngeom], mujoco.mjtGeom.mjGEOM_SPHERE,
                                np.array([0.003, 0, 0]), p, np.eye(3).ravel(),
                                np.array([0.9, 0.1, 0.1, 1.0], dtype=np.float32))
            scn.ngeom += 1
            g = scn.geoms[scn.ngeom]
            mujoco.mjv_initGeom(g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3),
                                np.zeros(9), np.array([0.1, 0.3, 0.9, 1.0], dtype=np.float32))
            mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, 0.0015, p - 0.02 * n, p)
            scn.ngeom += 1
        return renderer.render().copy()
    finally:
        renderer.close()


def _box_faces(center, rot, half):
    s = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    v = center + (s * half) @ rot.T
    quads = [[0, 1, 3, 2], [4, 5, 7, 6], [0, 1, 5, 4], [2, 3, 7, 6], [0, 2, 6, 4], [1, 3, 7, 5]]
    return [v[q] for q in quads]


def _cylinder_faces(center, rot, radius, half, n=24):
    a = 2 * np.pi * np.arange(n) / n
    ring = np.stack([radius * np.cos(a), radius * np.sin(a), np.zeros(n)], 1)
    top = center + (ring + [0, 0, half]) @ rot.T
    bot = center + (ring - [0, 0, half]) @ rot.T
    sides = [np.array([bot[i], bot[(i + 1) % n], top[(i + 1) % n], top[i]]) for i in range(n)]
    return sides + [top, bot]


def _draw_matplotlib(ax, sim, result):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from .hand import LINKS
    o = sim.object
    ax.plot_trisurf(o.vertices[:, 0], o.vertices[:, 1], o.vertices[:, 2], triangles=o.faces,
                    color=(0.85, 0.82, 0.75), alpha=0.55, linewidth=0)
    m, d = _scene_model(sim, result)
    faces = []
    for name in LINKS:
        gid = m.geom(name).id
        c, rot, size = d.geom_xpos[gid], d.geom_xmat[gid].reshape(3, 3), m.geom_size[gid]
        faces += (_cylinder_faces(c, rot, size[0], size[1]) if name == "palm"
                  else _box_faces(c, rot, size))
    ax.add_collection3d(Poly3DCollection(faces, facecolor=(0.35, 0.35, 0.4, 0.35),
                                         edgecolor=(0.1, 0.1, 0.1, 0.5), linewidth=0.3))
    cts = result.contacts
    if len(cts):
        p, n = cts.positions, cts.normals
        ax.scatter(p[:, 0], p[:, 1], p[:, 2], color="red", s=18, depthshade=False)
        ax.quiver(p[:, 0] - 0.02 * n[:, 0], p[:, 1] - 0.02 * n[:, 1], p[:, 2] - 0.02 * n[:, 2],
                  n[:, 0], n[:, 1], n[:, 2], length=0.02, color="blue")
    pts = np.vstack([o.vertices, d.geom_xpos])
    mid, half = (pts.max(0) + pts.min(0)) / 2, np.max(np.ptp(pts, axis=0)) / 2
    ax.set_xlim(mid[0] - half, mid[0] + half)
    ax.set_ylim(mid[1] - half, mid[1] + half)
    ax.set_zlim(mid[2] - half, mid[2] + half)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")


def render_trial(sim, result, path=None, *, width: int = 800, height: int = 600,
                 backend: str = "auto"):
    """Draw ``result`` (from ``sim.trial``) and write a PNG to ``path`` (if given).

    ``backend``: ``"mujoco"`` (offscreen OpenGL, raises if no context), ``"matplotlib"``, or
    ``"auto"`` (MuJoCo, falling back to matplotlib). Returns the backend used.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if not (isinstance(width, int) and isinstance(height, int) and width >= 16 and height >= 16):
        raise ValueError(f"width and height must be ints >= 16, got {width}x{height}")
    import matplotlib
    if path is not None and matplotlib.get_backend().lower() not in ("agg", "pdf", "svg", "ps"):
        matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    image, used = None, "matplotlib"
    if backend in ("auto", "mujoco"):
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")   # GLFW complains loudly without a display
                image, used = _render_mujoco(sim, result, width, height), "mujoco"
        except Exception:  # no GL context (headless without EGL/OSMesa), missing libs, ...
            if backend == "mujoco":
                raise
    dpi = 100
    fig = plt.figure(figsize=(width / dpi, height / dpi), dpi=dpi)
    try:
        if image is not None:
            ax = fig.add_axes([0, 0, 1, 0.93])
            ax.imshow(image)
            ax.axis("off")
        else:
            ax = fig.add_subplot(projection="3d")
            _draw_matplotlib(ax, sim, result)
        fig.suptitle(trial_title(sim, result), fontsize=11)
        if path is not None:
            path = Path(path)
            if path.parent and not path.parent.exists():
                raise FileNotFoundError(f"directory does not exist: {path.parent}")
            fig.savefig(path, dpi=dpi)
    finally:
        plt.close(fig)
    return used
