"""Density evaluation and sampling throughput: graspdens (Rust) against a vectorised numpy
implementation of the same normalised density, measured in the same run.

Setup of the issue's targets: n SE(3) particles uniform in a 0.2 m cube with random orientations,
σ_t = 5 mm, σ_r = 0.3 rad; queries drawn from the density (near particles).

    python benches/bench_density.py [--sizes 1000 10000 100000] [--json out/bench/density.json]
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_density  # noqa: E402

import graspdens as gd  # noqa: E402


def best_time(fn, repeat: int = 3) -> float:
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def random_particles(n: int, rng: np.random.Generator) -> np.ndarray:
    q = rng.standard_normal((n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return np.concatenate([rng.uniform(-0.1, 0.1, (n, 3)), q], axis=1)


def bench_size(n: int, threads: int, rng: np.random.Generator) -> dict:
    parts = random_particles(n, rng)
    w = np.full(n, 1.0 / n)
    st, sr = 0.005, 0.3
    d = gd.SE3Density(parts, position_bandwidth=st, orientation_bandwidth=sr)
    m = 20_000
    queries = d.sample(m, seed=1)
    d.evaluate(queries[:10])  # builds the kd-tree outside the timings
    m_np = max(20, min(2000, 2_000_000 // n))  # numpy is slow: time fewer queries, report per query
    m_lin = max(200, min(m, 20_000_000 // n))
    row: dict = {"n": n}

    def per(fn, count):
        return 1e6 * best_time(fn) / count

    gd.set_num_threads(1)
    row["eval_kdtree_1t_us"] = per(lambda: d.evaluate(queries, method="kdtree", normalized=True), m)
    row["eval_linear_1t_us"] = per(lambda: d.evaluate(queries[:m_lin], method="linear", normalized=True), m_lin)
    row["sample_1t_us"] = per(lambda: d.sample(200_000, seed=2), 200_000)
    gd.set_num_threads(threads)
    row["eval_kdtree_2t_us"] = per(lambda: d.evaluate(queries, method="kdtree", normalized=True), m)
    row["sample_2t_us"] = per(lambda: d.sample(200_000, seed=2), 200_000)
    gd.set_num_threads(0)
    row["eval_numpy_us"] = per(lambda: numpy_density.evaluate(parts, w, st, sr, queries[:m_np]), m_np)
    nrng = np.random.default_rng(3)
    row["sample_numpy_us"] = per(lambda: numpy_density.sample_se3(parts, w, st, sr, 200_000, nrng), 200_000)
    # Agreement (a benchmark of wrong numbers is worthless): max relative difference to numpy.
    ref = numpy_density.evaluate(parts, w, st, sr, queries[:200])
    got = d.evaluate(queries[:200], method="linear", normalized=True)
    row["linear_vs_numpy_max_rel_diff"] = float(np.max(np.abs(got - ref) / ref))
    row["speedup_eval_vs_numpy_1t"] = row["eval_numpy_us"] / row["eval_kdtree_1t_us"]
    row["speedup_eval_2t_vs_1t"] = row["eval_kdtree_1t_us"] / row["eval_kdtree_2t_us"]
    row["speedup_sample_vs_numpy_1t"] = row["sample_numpy_us"] / row["sample_1t_us"]
    row["speedup_sample_2t_vs_1t"] = row["sample_1t_us"] / row["sample_2t_us"]
    return row


COLUMNS = [
    ("n", "n", "{:d}"),
    ("eval_kdtree_1t_us", "eval kd 1t µs", "{:.3f}"),
    ("eval_kdtree_2t_us", "eval kd 2t µs", "{:.3f}"),
    ("eval_linear_1t_us", "eval lin 1t µs", "{:.2f}"),
    ("eval_numpy_us", "eval numpy µs", "{:.1f}"),
    ("speedup_eval_vs_numpy_1t", "× numpy", "{:.0f}"),
    ("speedup_eval_2t_vs_1t", "2t/1t", "{:.2f}"),
    ("sample_1t_us", "sample 1t µs", "{:.3f}"),
    ("sample_2t_us", "sample 2t µs", "{:.3f}"),
    ("sample_numpy_us", "sample numpy µs", "{:.3f}"),
    ("speedup_sample_vs_numpy_1t", "× numpy", "{:.1f}"),
    ("speedup_sample_2t_vs_1t", "2t/1t", "{:.2f}"),
    ("linear_vs_numpy_max_rel_diff", "max rel diff", "{:.1e}"),
]


def print_table(rows: list[dict]) -> None:
    head = " | ".join(h for _, h, _ in COLUMNS)
    print(head)
    print("-" * len(head))
    for r in rows:
        print(" | ".join(f.format(r[k]).rjust(len(h)) for k, h, f in COLUMNS))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="write the table as JSON here")
    args = ap.parse_args(argv)
    rng = np.random.default_rng(0)
    rows = []
    for n in args.sizes:
        rows.append(bench_size(n, args.threads, rng))
        print(f"n = {n} done", file=sys.stderr)
    print("SE(3) density, σ_t = 5 mm, σ_r = 0.3 rad, particles uniform in a 0.2 m cube; µs per query / draw")
    print_table(rows)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"benchmark": "density", "rows": rows}, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
