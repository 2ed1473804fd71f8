"""The quick-start demo: learning to grasp a mug from experience (thesis Chapters 2 and 4).

1. Densities: an SE(3) density of hand poses around a 10 cm cylinder (approach axis along the
   inward normal, uniform spin — the initial-density construction of Section 5.4.2) is sampled,
   evaluated exactly and with the kd-tree, and resampled; the timings and the truncation error go
   into the summary.
2. Grasping: the mug's initial grasp density is built from its surface, ``trials`` grasps drawn
   from it are executed in MuJoCo with the Barrett hand (Ferrari–Canny ε > 0.05 = success), the
   empirical density of the successes is formed by importance sampling, and as many grasps drawn
   from the learned density are executed again.

Writes ``figure.png`` and ``summary.json`` to the output directory and prints the summary.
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
        trials: int = 1000, workers: int | None = None, seed: int = 0, show_progress: bool = True) -> dict:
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
    learning = learn_mug(trials, workers=workers, seed=seed, progress=show_progress) if trials > 0 else None
    if learning is not None:
        summary.update({k: v for k, v in learning.items() if not k.startswith("_")})
    _figure(out / "figure.png", density, samples, exact, resampled, summary, learning)
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out / "summary.json")
    if show_progress:
        _print(summary, out)
    return summary


def learn_mug(trials: int, *, workers: int | None = None, seed: int = 0, progress: bool = True) -> dict:
    """Initial density of the mug → trials → importance-sampled empirical density → trials."""
    from .grasp import GraspSimulator
    from .grasp.density import empirical_density, initial_density

    sim = GraspSimulator("mug")
    q = initial_density("mug", n=500, standoff=0.03, position_bandwidth=0.005, orientation_bandwidth=0.15, seed=seed)
    t0 = time.perf_counter()
    x0 = q.sample(trials, seed=seed + 1)
    r0 = sim.trials(x0, workers=workers, progress=progress)
    ok0 = np.array([r.success for r in r0])
    out = {"trial_object": "mug", "trials_per_round": trials,
           "initial_success_rate": float(ok0.mean()),
           "initial_failures": {reason: int(sum(r.reason == reason for r in r0)) for reason in sorted({r.reason for r in r0})},
           "_initial": (x0, ok0, q)}
    if ok0.sum() == 0:
        out["learned_success_rate"] = None
        return out
    learned = empirical_density(q, x0, ok0)
    x1 = learned.sample(trials, seed=seed + 2)
    r1 = sim.trials(x1, workers=workers, progress=progress)
    ok1 = np.array([r.success for r in r1])
    out.update({"learned_success_rate": float(ok1.mean()), "learned_particles": len(learned),
                "trial_seconds": time.perf_counter() - t0,
                "trials_per_second": 2 * trials / (time.perf_counter() - t0),
                "_learned": (x1, ok1, learned)})
    return out


def _figure(path: Path, density: SE3Density, samples: np.ndarray, values: np.ndarray, resampled: SE3Density,
            summary: dict, learning: dict | None = None) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = 2 if learning is not None else 1
    fig = plt.figure(figsize=(14, 4.8 * rows))
    ax = fig.add_subplot(rows, 3, 1, projection="3d")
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
    ax2 = fig.add_subplot(rows, 3, 2)
    ax2.hist(np.hypot(samples[:, 0], samples[:, 1]) * 100, bins=80, color="steelblue")
    ax2.axvline((RADIUS + STANDOFF) * 100, color="crimson", ls="--", label="particle radius")
    ax2.set_xlabel("distance of the palm to the cylinder axis (cm)")
    ax2.legend()
    ax2.set_title("position: Gaussian kernel, σ_t = 5 mm")
    ax3 = fig.add_subplot(rows, 3, 3)
    ax3.bar(["sample", "linear", "kd-tree"],
            [summary["sample_us_per_draw"], summary["evaluate_linear_us_per_query"], summary["evaluate_kdtree_us_per_query"]],
            color=["slategray", "indianred", "seagreen"])
    ax3.set_ylabel("µs per draw / query")
    ax3.set_title(f"{summary['particles']} particles, kd-tree error ≤ {summary['kdtree_error_bound']:.1e}")
    if learning is not None:
        _learning_panels(fig, learning)
    fig.tight_layout()
    tmp = path.with_name(path.stem + ".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def _learning_panels(fig, learning: dict) -> None:
    from .grasp import load_object

    mug = load_object("mug")
    v = mug.vertices[:: max(1, len(mug.vertices) // 1500)]
    for k, (key, title) in enumerate((("_initial", "initial density (from the surface)"),
                                      ("_learned", "learned density (importance sampling)"))):
        if key not in learning:
            continue
        x, ok, _ = learning[key]
        ax = fig.add_subplot(2, 3, 4 + k, projection="3d")
        ax.scatter(v[:, 0], v[:, 1], v[:, 2], s=1, c="0.7")
        approach = matrix_from_quat(x[:, 3:])[:, :, 2] * 0.02
        for sel, colour in ((~ok, "indianred"), (ok, "seagreen")):
            s = np.flatnonzero(sel)[:300]
            ax.quiver(x[s, 0], x[s, 1], x[s, 2], approach[s, 0], approach[s, 1], approach[s, 2],
                      color=colour, linewidth=0.6)
        ax.set_title(f"mug, {title}\ngreen: success ({ok.mean():.1%}), red: failure")
        ax.set_box_aspect((1, 1, 0.8))
    ax = fig.add_subplot(2, 3, 6)
    rates = [learning["initial_success_rate"], learning.get("learned_success_rate") or 0.0]
    bars = ax.bar(["initial", "learned"], [100 * r for r in rates], color=["slategray", "seagreen"])
    for b, r in zip(bars, rates):
        ax.text(b.get_x() + b.get_width() / 2, 100 * r, f"{r:.1%}", ha="center", va="bottom")
    ax.set_ylabel("grasp success rate (%)")
    ax.set_title(f"{learning['trials_per_round']} MuJoCo trials per density (ε > 0.05)")


def _print(summary: dict, out: Path) -> None:
    print("graspdens demo — densities on SE(3), then learning to grasp a mug")
    for k, v in summary.items():
        print(f"  {k:32s} {v:.6g}" if isinstance(v, float) else f"  {k:32s} {v}")
    print(f"figure: {out / 'figure.png'}\nsummary: {out / 'summary.json'}")
