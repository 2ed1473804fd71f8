"""Figures of the generalisation experiment (matplotlib, headless), in the thesis' spirit:

* ``generality_vs_size.png`` (Figure 5.3): every candidate part's generality ± one standard error
  against its span, one panel per leave-one-out library, coloured by source object, the selected
  part starred;
* ``selected_parts.png`` (Figures 5.9–5.10): each selected part on its source object — the
  object's visual points in grey, the part's in red, 300 grasp positions of ``p_g`` in blue and
  ten of its grasps as open hands;
* ``transferred.png`` (Figure 5.11): each novel object with ten grasps (and 300 positions) drawn
  from its generalisation-based initial density.
"""
from __future__ import annotations

import numpy as np

__all__ = ["write_figures"]

_COLOURS = {"goblet": "tab:orange", "mug": "tab:green", "teapot": "tab:purple", "wine_glass": "tab:brown"}


def _points(ax, pts, colour, size, n, rng, label=None) -> None:
    pts = np.asarray(pts)
    if len(pts) > n:
        pts = pts[rng.choice(len(pts), n, replace=False)]
    ax.scatter(*pts.T, s=size, c=colour, depthshade=False, label=label)


def _grasps(ax, density, rng, *, hands: int = 10, dots: int = 300, seed: int = 0) -> None:
    from ..learning.figures import hand_outline

    draws = density.sample(dots, seed=seed)
    ax.scatter(*draws[:, :3].T, s=2, c="tab:blue", depthshade=False)
    for g in draws[:hands]:
        for ln in hand_outline(g):
            ax.plot(*ln.T, c="tab:blue", lw=0.8, alpha=0.7)


def _frame(ax, pts, title: str) -> None:
    lo, hi = np.min(pts, axis=0), np.max(pts, axis=0)
    c, half = (lo + hi) / 2, max(0.08, float(np.max(hi - lo)) / 2 + 0.04)
    ax.set(xlim=(c[0] - half, c[0] + half), ylim=(c[1] - half, c[1] + half),
           zlim=(c[2] - half, c[2] + half), xlabel="x (m)", ylabel="y (m)", zlabel="z (m)")
    ax.set_box_aspect((1, 1, 1))
    ax.set_title(title, fontsize=9)


def _generality_vs_size(result, path) -> None:
    import matplotlib.pyplot as plt

    names = list(result.runs)
    cols = 2 if len(names) > 1 else 1
    rows = -(-len(names) // cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5 * cols, 3.6 * rows), squeeze=False)
    for ax, novel in zip(axes.flat, names):
        run = result.runs[novel]
        for source in sorted({s["source"] for s in run.scores}):
            ss = [s for s in run.scores if s["source"] == source]
            ax.errorbar([1e3 * s["span"] for s in ss], [s["generality"] for s in ss],
                        yerr=[s["stderr"] for s in ss], fmt="o", ms=4, capsize=2,
                        color=_COLOURS.get(source), label=f"parts of {source}")
        best = run.scores[run.selected]
        ax.plot(1e3 * best["span"], best["generality"], "*", ms=14, color="red", label="selected")
        ax.set(xlabel="part span (mm)", ylabel="generality m(p, L)",
               title=f"library without {novel}")
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _panels(result, path, draw) -> None:
    import matplotlib.pyplot as plt

    names = list(result.runs)
    cols = 2 if len(names) > 1 else 1
    rows = -(-len(names) // cols)
    fig = plt.figure(figsize=(5.5 * cols, 5 * rows))
    for i, novel in enumerate(names):
        ax = fig.add_subplot(rows, cols, i + 1, projection="3d")
        draw(ax, novel, np.random.default_rng(i))
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(result) -> dict[str, str]:
    """Write the figures into ``result.out / "figures"``; returns name → path relative to ``out``."""
    import matplotlib

    matplotlib.use("Agg", force=False)
    folder = result.out / "figures"
    folder.mkdir(parents=True, exist_ok=True)
    out = {}

    _generality_vs_size(result, folder / "generality_vs_size.png")
    out["generality_vs_size"] = "figures/generality_vs_size.png"

    def selected(ax, novel, rng):
        run = result.runs[novel]
        part = run.candidates[run.selected]
        src = result.runs[part.source].visual.positions
        _points(ax, src, "0.7", 1, 4000, rng)
        _points(ax, part.visual.positions, "tab:red", 3, 3000, rng)
        _grasps(ax, part.grasp, rng, seed=1)
        _frame(ax, src, f"library without {novel}: part of {part.source}\n"
                        f"r = {part.radius * 1e3:.0f} mm, m = {run.scores[run.selected]['generality']:.3f}")

    _panels(result, folder / "selected_parts.png", selected)
    out["selected_parts"] = "figures/selected_parts.png"

    def transferred(ax, novel, rng):
        run = result.runs[novel]
        pts = run.visual.positions
        _points(ax, pts, "0.7", 1, 4000, rng)
        _grasps(ax, run.generalization_initial, rng, seed=2)
        rate = result.results["objects"][novel]["generalization"]["rate"]
        _frame(ax, pts, f"{novel}: generalisation-based initial density\n"
                        f"(part of {run.candidates[run.selected].source}; draws succeed {100 * rate:.1f} %)")

    _panels(result, folder / "transferred.png", transferred)
    out["transferred"] = "figures/transferred.png"
    return out
