"""Picture of the robot scenario: the scan, the object at its estimated pose, the chosen grasp.

Matplotlib 3-D (works headless, no OpenGL): scan points near the object in grey, the object's
visual-model points moved by the pose estimate in red, the open hand at the chosen grasp as its
palm disc, its three open fingers and its approach axis in blue.
"""

from __future__ import annotations

import numpy as np

from ..conventions import transform_points

__all__ = ["draw_grasp_scene", "hand_outline"]


def hand_outline(grasp_world: np.ndarray, geometry=None) -> list[np.ndarray]:
    """Polylines (world frame) of the open hand at ``grasp_world``: palm rim, fingers, approach."""
    from ..grasp.hand import BARRETT

    g = BARRETT if geometry is None else geometry
    t = np.linspace(0, 2 * np.pi, 40)
    rim = np.c_[g.palm_radius * np.cos(t), g.palm_radius * np.sin(t), np.zeros_like(t)]
    lines = [rim]
    prox = g.proximal_length + g.distal_length
    for knuckle, direction in ((g.knuckle_f1, (0, 1, 0)), (g.knuckle_f2, (0, 1, 0)),
                               (g.knuckle_f3, (0, -1, 0))):
        k = np.asarray(knuckle, dtype=np.float64)
        d = np.asarray(direction, dtype=np.float64)
        if k[1] == 0:                               # fingers 1-2: out along the spread link
            k = k + g.spread_link * d
        # Open fingers point outwards, tipped 5° (proximal) then 45° (distal) towards +z.
        mid = k + g.proximal_length * (np.cos(g.proximal_offset) * d + [0, 0, np.sin(g.proximal_offset)])
        a = g.proximal_offset + g.distal_offset
        tip = mid + g.distal_length * (np.cos(a) * d + [0, 0, np.sin(a)])
        lines.append(np.array([k, mid, tip]))
    lines.append(np.array([[0, 0, 0], [0, 0, 0.6 * prox]]))
    return [transform_points(grasp_world, ln) for ln in lines]


def draw_grasp_scene(path, points, robot, object_pose, grasp_world, *, title: str | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    centre = np.asarray(object_pose[:3])
    pts = np.asarray(points)
    near = pts[np.linalg.norm(pts - centre, axis=1) < 0.25]
    rng = np.random.default_rng(0)
    if len(near) > 6000:
        near = near[rng.choice(len(near), 6000, replace=False)]
    model = transform_points(object_pose, robot.model.particles[:, :3])
    fig = plt.figure(figsize=(7, 6))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(*near.T, s=0.5, c="0.6", depthshade=False)
    ax.scatter(*model.T, s=1.0, c="tab:red", depthshade=False, label="object (estimate)")
    for i, ln in enumerate(hand_outline(np.asarray(grasp_world))):
        ax.plot(*ln.T, c="tab:blue", lw=2, label="grasp" if i == 0 else None)
    lo, hi = centre - 0.15, centre + 0.15
    ax.set(xlim=(lo[0], hi[0]), ylim=(lo[1], hi[1]), zlim=(0.0, 0.3), xlabel="x (m)",
           ylabel="y (m)", zlabel="z (m)")
    ax.set_box_aspect((1, 1, 1))
    ax.legend(loc="upper left")
    ax.set_title(title or f"{robot.object.name}: estimated pose and chosen grasp")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
