"""Pictures of hierarchical models: the flat model's primitives coloured by leaf part, beside the
tree of parts (matplotlib, no display needed)."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from .model import HierarchicalModel

__all__ = ["save_parts_figure"]


def _tree_layout(model: HierarchicalModel) -> dict[int, tuple[float, float]]:
    """(x, y) of every part: leaves evenly on the bottom row in depth-first order, a parent above
    the mean of its children, one row per level."""
    pos: dict[int, tuple[float, float]] = {}
    order: list[int] = []

    def leaves_of(k):
        if model.parts[k].is_leaf:
            order.append(k)
        for c in model.parts[k].children:
            leaves_of(c)
    leaves_of(model.root)
    for i, k in enumerate(order):
        pos[k] = (float(i), 0.0)

    def place(k):
        if k in pos:
            return pos[k]
        xs = [place(c) for c in model.parts[k].children]
        pos[k] = (float(np.mean([x for x, _ in xs])), max(y for _, y in xs) + 1.0)
        return pos[k]
    place(model.root)
    return pos


def save_parts_figure(model: HierarchicalModel, path, *, title: str | None = None, max_points: int = 4000) -> Path:
    """Write a PNG: left, the primitives coloured by leaf (with each leaf's frame origin); right,
    the tree (leaf nodes in their colours). Returns the path."""
    if not isinstance(model, HierarchicalModel):
        raise TypeError(f"model must be a HierarchicalModel, got {type(model).__name__}")
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    labels = model.leaf_labels()
    pts = model.flat.positions
    step = max(1, len(pts) // max_points)
    colours = plt.get_cmap("tab10" if len(model.leaves) <= 10 else "tab20")
    leaf_colour = {k: colours(i % colours.N) for i, k in enumerate(model.leaves)}
    fig = plt.figure(figsize=(11, 5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    for k in model.leaves:
        sel = np.flatnonzero(labels == k)[::step]
        ax.scatter(*pts[sel].T, s=3, color=leaf_colour[k], label=f"leaf {k} ({len(model.parts[k].particles)})")
        ax.scatter(*model.parts[k].frame[:3], s=60, color=leaf_colour[k], edgecolor="k", marker="o")
    span = (pts.max(axis=0) - pts.min(axis=0)).max() / 2
    mid = (pts.max(axis=0) + pts.min(axis=0)) / 2
    ax.set_xlim(mid[0] - span, mid[0] + span)
    ax.set_ylim(mid[1] - span, mid[1] + span)
    ax.set_zlim(mid[2] - span, mid[2] + span)
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.legend(loc="upper left", fontsize=7, markerscale=3)
    ax.set_title("leaf parts (primitives by cluster)")
    tx = fig.add_subplot(1, 2, 2)
    pos = _tree_layout(model)
    for p in model.parts:
        for c in p.children:
            tx.plot([pos[p.index][0], pos[c][0]], [pos[p.index][1], pos[c][1]], "k-", lw=1)
    for p in model.parts:
        x, y = pos[p.index]
        tx.scatter([x], [y], s=300, color=leaf_colour.get(p.index, (0.85, 0.85, 0.85)), edgecolor="k", zorder=3)
        tx.annotate(str(p.index), (x, y), ha="center", va="center", fontsize=8, zorder=4)
    tx.set_axis_off()
    tx.set_title(f"tree: {len(model.parts)} parts, depth {model.depth} (root = object)")
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
