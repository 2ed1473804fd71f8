"""Pictures of a pose estimate: the scene in grey, the aligned model in red, two viewpoints.

Rendered with matplotlib's Agg backend (no display needed). Both panels show the scene cropped
to a ball of 1.5 model diameters around the aligned model, so the fit is visible at any scene
size; the views are fixed in the scene frame (elevation 15°, azimuth −60°, and elevation 60°,
azimuth 30°), so two perpendicular-ish looks reveal an error hidden in one of them.
"""
from __future__ import annotations

import os
import tempfile
from pathlib import Path

import numpy as np

_MAX_SCENE_POINTS = 15_000  # scatter plots beyond this are slow and no clearer
_MAX_MODEL_POINTS = 2_000   # a denser model would hide the scene it is compared with


def save_overlay(path, scene_points: np.ndarray, model_points: np.ndarray, title: str = "",
                 *, seed: int = 0) -> Path:
    """Write a PNG of ``scene_points`` (grey) and already-posed ``model_points`` (red), metres."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    scene = np.asarray(scene_points, dtype=np.float64)
    model = np.asarray(model_points, dtype=np.float64)
    centre = model.mean(axis=0)
    radius = 1.5 * max(float(np.linalg.norm(model.max(axis=0) - model.min(axis=0))), 1e-6)
    near = scene[np.linalg.norm(scene - centre, axis=1) < radius]
    rng = np.random.default_rng(seed)
    if len(near) > _MAX_SCENE_POINTS:
        near = near[rng.choice(len(near), _MAX_SCENE_POINTS, replace=False)]
    if len(model) > _MAX_MODEL_POINTS:
        model = model[rng.choice(len(model), _MAX_MODEL_POINTS, replace=False)]
    # Sparse scans (a few hundred points) get bigger, darker dots so they stay visible.
    dot = float(np.clip(3000.0 / max(len(near), 1), 0.6, 6.0))

    fig = plt.figure(figsize=(11, 5.2), dpi=110)
    half = radius / 1.5
    for i, (elev, azim) in enumerate(((15, -60), (60, 30))):
        ax = fig.add_subplot(1, 2, i + 1, projection="3d")
        ax.scatter(*model.T, s=1.2, c="tab:red", alpha=0.6, linewidths=0, depthshade=False)
        ax.scatter(*near.T, s=dot, c="0.35", alpha=0.6, linewidths=0, depthshade=False)
        for k, set_lim in enumerate((ax.set_xlim, ax.set_ylim, ax.set_zlim)):
            set_lim(centre[k] - half, centre[k] + half)
        ax.set_box_aspect((1, 1, 1))
        ax.view_init(elev=elev, azim=azim)
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_zlabel("z (m)")
        ax.tick_params(labelsize=6)
    fig.suptitle(title or "scene (grey) and aligned model (red)", fontsize=10)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    # Atomic: a reader never sees a half-written PNG.
    fd, tmp = tempfile.mkstemp(dir=out.parent, prefix=f".{out.name}.", suffix=".png")
    os.close(fd)
    try:
        fig.savefig(tmp, format="png")
        os.replace(tmp, out)
    finally:
        plt.close(fig)
        if os.path.exists(tmp):
            os.unlink(tmp)
    return out
