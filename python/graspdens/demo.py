"""The quick-start demo: a grasp density around a cylinder, built, sampled, evaluated and drawn.

Builds an SE(3) density of hand poses whose approach axis (+z of the hand) points at a 10 cm tall
cylinder from a 6 cm stand-off, spun uniformly about that axis (the initial-density construction
of Section 5.4.2); draws from it, evaluates it exactly and with the kd-tree, resamples it, and
writes ``figure.png`` and ``summary.json`` to the output directory.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

from .conventions import matrix_from_quat, quat_from_matrix
from .density import SE3Density

RADIUS = 0.04  # cylinder radius, m
HEIGHT = 0.10  # cylinder height, m
STANDOFF = 0.06  # palm-to-surface distance, m


def cylinder_grasps(n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` hand poses around the cylinder: approach (+z) along the inward normal, random spin."""
    phi = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(0.1 * HEIGHT, 0.9 * HEIGHT, n)
    outward = np.stack([np.cos(phi), np.sin(phi), np.zeros(n)], axis=1)
    pos = np.stack([RADIUS * np.cos(phi), RADIUS * np.sin(phi), z], axis=1) + STANDOFF * outward
    approach = -outward
    spin = rng.uniform(0, 2 * np.pi, n)
    up = np.array([0.0, 0.0, 1.0])
    x0 = np.cross(up, approach)
    x0 /= np.linalg.norm(x0, axis=1, keepdims=True)
    y0 = np.cross(approach, x0)
    x = np.cos(spin)[:, None] * x0 + np.sin(spin)[:, None] * y0
    y = np.cross(approach, x)
    rot = np.stack([x, y, approach], axis=2)  # columns: hand axes in the object frame
    return np.concatenate([pos, quat_from_matrix(rot)], axis=1)


def run(out_dir: str | os.PathLike[str] = "out/demo", *, n_particles: int = 500, n_samples: int = 20_000,
        seed: int = 0, show_progress: bool = True) -> dict:
    """Run the demo and return its summary (also written to ``out_dir/summary.json``)."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    density = SE3Density(cylinder_grasps(n_particles, rng), position_bandwidth=0.005, orientation_bandwidth=0.3)
    t0 = time.perf_counter()
    samples = density.sample(n_samples, seed=seed)
    t_sample = time.perf_counter() - t0
    t0 = time.perf_counter()
    exact = density.evaluate(samples, method="linear")
    t_linear = time.perf_counter() - t0
    t0 = time.perf_counter()
    fast = density.evaluate(samples, method="kdtree")
    t_tree = time.perf_counter() - t0
    normalized = exact * np.exp(density.log_normalizer)
    resampled = density.resample(100, seed=seed)

    axis_dist = np.hypot(samples[:, 0], samples[:, 1])
    approach = matrix_from_quat(samples[:, 3:])[:, :, 2]
    inward = -samples[:, :2] / axis_dist[:, None]
    cos_err = np.clip(np.sum(approach[:, :2] * inward, axis=1), -1, 1)
    summary = {
        "particles": len(density),
        "samples": n_samples,
        "position_bandwidth_m": density.position_bandwidth,
        "orientation_bandwidth_rad": density.orientation_bandwidth,
        "kappa": density.kappa,
        "sample_us_per_draw": 1e6 * t_sample / n_samples,
        "evaluate_linear_us_per_query": 1e6 * t_linear / n_samples,
        "evaluate_kdtree_us_per_query": 1e6 * t_tree / n_samples,
        "kdtree_max_abs_error": float(np.max(exact - fast)),
        "kdtree_error_bound": density.truncation_bound,
        "mean_distance_to_axis_m": float(axis_dist.mean()),
        "expected_distance_to_axis_m": RADIUS + STANDOFF,
        "median_approach_error_deg": float(np.degrees(np.median(np.arccos(cos_err)))),
        "log_density_median": float(np.median(np.log(normalized))),
        "threads": __import__("graspdens").num_threads(),
    }
    _figure(out / "figure.png", density, samples, exact, resampled, summary)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out / "summary.json")
    if show_progress:
        _print(summary, out)
    return summary


def _figure(path: Path, density: SE3Density, samples: np.ndarray, values: np.ndarray, resampled: SE3Density,
            summary: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = plt.figure(figsize=(14, 4.8))
    ax = fig.add_subplot(1, 3, 1, projection="3d")
    show = samples[:3000]
    sc = ax.scatter(show[:, 0], show[:, 1], show[:, 2], c=np.log(values[:3000]), s=2, cmap="viridis")
    r = resampled.particles
    d = matrix_from_quat(r[:, 3:])[:, :, 2] * 0.03
    ax.quiver(r[:, 0], r[:, 1], r[:, 2], d[:, 0], d[:, 1], d[:, 2], color="crimson", linewidth=0.6)
    t = np.linspace(0, 2 * np.pi, 60)
    for zz in (0.0, HEIGHT):
        ax.plot(RADIUS * np.cos(t), RADIUS * np.sin(t), zz, color="k", lw=1)
    ax.set_title("grasp samples (colour: log density)\nred: 100 resampled approach axes")
    ax.set_box_aspect((1, 1, 0.6))
    fig.colorbar(sc, ax=ax, shrink=0.6)
    ax2 = fig.add_subplot(1, 3, 2)
    ax2.hist(np.hypot(samples[:, 0], samples[:, 1]) * 100, bins=80, color="steelblue")
    ax2.axvline((RADIUS + STANDOFF) * 100, color="crimson", ls="--", label="particle radius")
    ax2.set_xlabel("distance of the palm to the cylinder axis (cm)")
    ax2.legend()
    ax2.set_title("position: Gaussian kernel, σ_t = 5 mm")
    ax3 = fig.add_subplot(1, 3, 3)
    ax3.bar(["sample", "linear", "kd-tree"],
            [summary["sample_us_per_draw"], summary["evaluate_linear_us_per_query"], summary["evaluate_kdtree_us_per_query"]],
            color=["slategray", "indianred", "seagreen"])
    ax3.set_ylabel("µs per draw / query")
    ax3.set_title(f"{summary['particles']} particles, kd-tree error ≤ {summary['kdtree_error_bound']:.1e}")
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _print(summary: dict, out: Path) -> None:
    print("graspdens demo — a grasp density around a cylinder")
    for k, v in summary.items():
        print(f"  {k:32s} {v:.6g}" if isinstance(v, float) else f"  {k:32s} {v}")
    print(f"figure: {out / 'figure.png'}\nsummary: {out / 'summary.json'}")
