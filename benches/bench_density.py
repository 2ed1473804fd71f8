"""Density evaluation and sampling throughput: graspdens (Rust) against a vectorised numpy
implementation of the same normalised density, and optionally against an earlier commit of
graspdens itself, measured in the same run.

Setup of issue 10's targets: n SE(3) particles uniform in a 0.2 m cube with random orientations,
σ_t = 5 mm, σ_r = 0.3 rad; queries drawn from the density (near particles). The R³×S² column is
the same setting with axial directions.

    python benches/bench_density.py [--sizes 1000 10000 100000] [--json out/bench/density.json]
    python benches/bench_density.py --sizes 10000 --before HEAD~3 --rounds 3
    python benches/bench_density.py --sizes 10000 --before c8f413e --rounds 9 --statistic median

``--before REV`` builds REV's extension once (``git archive`` into
``/tmp/graspdens-before/<sha>``, ``cargo build --release``; cached) and runs this same
measurement with it and with the installed package in alternating subprocesses, ``--rounds``
times each, keeping each number's best (or, with ``--statistic median``, its median, the range
printed below the table): the machine's load then weighs on both alike. The table
prints both rows and the before/after ratio.

Two clocks: wall time (best of 3) and, for the one-thread rows, the process CPU time
(``*_cpu_us``), which other programs competing for the cores inflate much less. Systematic
resampling (ns per resampled particle, 2·10⁶ of them) is shown beside its own baseline measured
in the same run: numpy filling fresh arrays of the same bytes ("memory speed").
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_density  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent


def best_time(fn, repeat: int = 3) -> tuple[float, float]:
    """Best wall time and best process CPU time of `repeat` calls, seconds."""
    wall = cpu = float("inf")
    for _ in range(repeat):
        t0, c0 = time.perf_counter(), time.process_time()
        fn()
        wall = min(wall, time.perf_counter() - t0)
        cpu = min(cpu, time.process_time() - c0)
    return wall, cpu


def random_particles(n: int, rng: np.random.Generator, dim: int = 4) -> np.ndarray:
    o = rng.standard_normal((n, dim))
    o /= np.linalg.norm(o, axis=1, keepdims=True)
    return np.concatenate([rng.uniform(-0.1, 0.1, (n, 3)), o], axis=1)


def bench_size(n: int, threads: int, rng: np.random.Generator, numpy_too: bool = True) -> dict:
    import graspdens as gd

    parts = random_particles(n, rng)
    directions = random_particles(n, rng, dim=3)
    w = np.full(n, 1.0 / n)
    st, sr = 0.005, 0.3
    d = gd.SE3Density(parts, position_bandwidth=st, orientation_bandwidth=sr)
    s2 = gd.R3S2Density(directions, position_bandwidth=st, orientation_bandwidth=sr)
    m = 20_000
    queries = d.sample(m, seed=1)
    s2_queries = s2.sample(m, seed=1)
    d.evaluate(queries[:10])  # builds the kd-trees outside the timings
    s2.evaluate(s2_queries[:10])
    m_lin = max(200, min(m, 20_000_000 // n))
    row: dict = {"n": n, "cutoff": d.cutoff}

    def per(key, fn, count, cpu=False):
        wall, cpu_s = best_time(fn)
        row[key] = 1e6 * wall / count
        if cpu:
            stem, unit = key.rsplit("_", 1)
            row[f"{stem}_cpu_{unit}"] = 1e6 * cpu_s / count

    gd.set_num_threads(1)
    per("eval_kdtree_1t_us", lambda: d.evaluate(queries, method="kdtree", normalized=True), m, cpu=True)
    per("eval_r3s2_kdtree_1t_us", lambda: s2.evaluate(s2_queries, method="kdtree", normalized=True), m, cpu=True)
    per("eval_linear_1t_us", lambda: d.evaluate(queries[:m_lin], method="linear", normalized=True), m_lin)
    per("sample_1t_us", lambda: d.sample(200_000, seed=2), 200_000, cpu=True)
    # Systematic resampling against its baseline, memory speed: numpy filling fresh arrays with
    # the bytes a resampled particle takes (7 + 2 float64: row, weight, cumulative weight).
    big = 2_000_000
    per("resample_1t_ns", lambda: d.resample(big, seed=3), big / 1000, cpu=True)
    per("memory_fill_ns", lambda: np.full((big, 9), 1.0), big / 1000, cpu=True)
    gd.set_num_threads(threads)
    per("eval_kdtree_2t_us", lambda: d.evaluate(queries, method="kdtree", normalized=True), m)
    per("sample_2t_us", lambda: d.sample(200_000, seed=2), 200_000)
    gd.set_num_threads(0)
    # Accuracy of the kd-tree at the default cutoff, against the exact sum, where the density is
    # at least 1 % of the largest value seen (issue 10: relative error ≤ 1 % there).
    exact = d.evaluate(queries[:2000], method="linear")
    tree = d.evaluate(queries[:2000], method="kdtree")
    big = exact >= 0.01 * exact.max()
    row["kdtree_max_rel_err"] = float(np.max((exact[big] - tree[big]) / exact[big]))
    if numpy_too:
        m_np = max(20, min(2000, 2_000_000 // n))  # numpy is slow: fewer queries, per query
        per("eval_numpy_us", lambda: numpy_density.evaluate(parts, w, st, sr, queries[:m_np]), m_np)
        nrng = np.random.default_rng(3)
        per("sample_numpy_us", lambda: numpy_density.sample_se3(parts, w, st, sr, 200_000, nrng), 200_000)
        # Agreement (a benchmark of wrong numbers is worthless): max relative difference to numpy.
        ref = numpy_density.evaluate(parts, w, st, sr, queries[:200])
        got = d.evaluate(queries[:200], method="linear", normalized=True)
        row["linear_vs_numpy_max_rel_diff"] = float(np.max(np.abs(got - ref) / ref))
        row["speedup_eval_vs_numpy_1t"] = row["eval_numpy_us"] / row["eval_kdtree_1t_us"]
        row["speedup_sample_vs_numpy_1t"] = row["sample_numpy_us"] / row["sample_1t_us"]
    row["speedup_eval_2t_vs_1t"] = row["eval_kdtree_1t_us"] / row["eval_kdtree_2t_us"]
    row["speedup_sample_2t_vs_1t"] = row["sample_1t_us"] / row["sample_2t_us"]
    return row


COLUMNS = [
    ("n", "n", "{:d}"),
    ("eval_kdtree_1t_us", "eval kd 1t µs", "{:.3f}"),
    ("eval_kdtree_1t_cpu_us", "(cpu)", "{:.3f}"),
    ("eval_kdtree_2t_us", "eval kd 2t µs", "{:.3f}"),
    ("eval_r3s2_kdtree_1t_us", "R3xS2 kd 1t µs", "{:.3f}"),
    ("eval_r3s2_kdtree_1t_cpu_us", "(cpu)", "{:.3f}"),
    ("eval_linear_1t_us", "eval lin 1t µs", "{:.2f}"),
    ("eval_numpy_us", "eval numpy µs", "{:.1f}"),
    ("speedup_eval_vs_numpy_1t", "× numpy", "{:.0f}"),
    ("speedup_eval_2t_vs_1t", "2t/1t", "{:.2f}"),
    ("sample_1t_us", "sample 1t µs", "{:.3f}"),
    ("sample_1t_cpu_us", "(cpu)", "{:.3f}"),
    ("sample_2t_us", "sample 2t µs", "{:.3f}"),
    ("sample_numpy_us", "sample numpy µs", "{:.3f}"),
    ("speedup_sample_vs_numpy_1t", "× numpy", "{:.1f}"),
    ("speedup_sample_2t_vs_1t", "2t/1t", "{:.2f}"),
    ("resample_1t_cpu_ns", "resample ns (cpu)", "{:.1f}"),
    ("memory_fill_cpu_ns", "fill ns (cpu)", "{:.1f}"),
    ("cutoff", "cutoff", "{:.1f}"),
    ("kdtree_max_rel_err", "kd rel err", "{:.1e}"),
    ("linear_vs_numpy_max_rel_diff", "max rel diff", "{:.1e}"),
]

#: Columns compared before/after (smaller is better for every timing).
COMPARED = ["eval_kdtree_1t_us", "eval_kdtree_1t_cpu_us", "eval_kdtree_2t_us", "eval_r3s2_kdtree_1t_us",
            "eval_r3s2_kdtree_1t_cpu_us", "sample_1t_us", "sample_1t_cpu_us", "sample_2t_us",
            "resample_1t_cpu_ns", "memory_fill_cpu_ns"]


def print_table(rows: list[dict], label_key: str | None = None) -> None:
    cols = [c for c in COLUMNS if any(c[0] in r for r in rows)]
    if label_key:
        cols = [(label_key, "build", "{}")] + cols
    head = " | ".join(h for _, h, _ in cols)
    print(head)
    print("-" * len(head))
    for r in rows:
        print(" | ".join((f.format(r[k]) if k in r else "–").rjust(len(h)) for k, h, f in cols))


def build_before(rev: str) -> Path:
    """Directory whose ``python/`` holds REV's graspdens with its extension built (cached)."""
    sha = subprocess.run(["git", "rev-parse", "--short", rev], cwd=ROOT, check=True,
                         capture_output=True, text=True).stdout.strip()
    tree = Path("/tmp/graspdens-before") / sha
    so = tree / "python" / "graspdens" / "_core.abi3.so"
    if so.exists():
        return tree
    tree.mkdir(parents=True, exist_ok=True)
    print(f"building {rev} ({sha}) in {tree} ...", file=sys.stderr)
    archive = subprocess.run(["git", "archive", sha], cwd=ROOT, check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(tree)], input=archive, check=True)
    if (ROOT / ".cargo").is_dir():  # the offline crate source configuration
        subprocess.run(["cp", "-r", str(ROOT / ".cargo"), str(tree)], check=True)
    subprocess.run(["cargo", "build", "-q", "--release", "-p", "graspdens-python"], cwd=tree, check=True)
    subprocess.run(["cp", str(tree / "target" / "release" / "lib_core.so"), str(so)], check=True)
    return tree


def run_child(sizes: list[int], threads: int, pythonpath: Path | None) -> list[dict]:
    env = dict(os.environ)
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath) + os.pathsep + env.get("PYTHONPATH", "")
    out = subprocess.run([sys.executable, __file__, "--child", "--threads", str(threads), "--sizes",
                          *map(str, sizes)], env=env, check=True, capture_output=True, text=True).stdout
    return json.loads(out)


def compare(sizes: list[int], threads: int, rev: str, rounds: int, statistic: str = "best") -> list[dict]:
    """Both builds' rows, ``rounds`` alternating child runs each, every compared timing reduced by
    ``statistic``: ``"best"`` (the minimum) or ``"median"`` (with ``[min–max]`` kept under
    ``<key>_range``, for noisy machines where a best-of hides how the runs spread)."""
    before_dir = build_before(rev) / "python"
    runs: dict[str, list[list[dict]]] = {"before": [], "after": []}
    for k in range(rounds):
        for label, path in (("before", before_dir), ("after", None)):
            runs[label].append(run_child(sizes, threads, path))
            print(f"round {k + 1}/{rounds} {label} done", file=sys.stderr)
    best: dict[str, list[dict]] = {}
    for label, rounds_rows in runs.items():
        best[label] = [dict(r) for r in rounds_rows[0]]
        for i, row in enumerate(best[label]):
            for key in COMPARED:
                values = [rows[i][key] for rows in rounds_rows if key in rows[i]]
                if not values:
                    continue
                row[key] = statistics.median(values) if statistic == "median" else min(values)
                row[f"{key}_range"] = [min(values), max(values)]
            # The speed-ups from the reduced timings (not from the first run's).
            for speedup, one, two in (("speedup_eval_2t_vs_1t", "eval_kdtree_1t_us", "eval_kdtree_2t_us"),
                                      ("speedup_sample_2t_vs_1t", "sample_1t_us", "sample_2t_us")):
                if one in row and two in row:
                    row[speedup] = row[one] / row[two]
    table = []
    for i, n in enumerate(sizes):
        b, a = best["before"][i], best["after"][i]
        b["build"], a["build"] = f"before {rev}", "after"
        ratio = {"n": n, "build": "before/after"}
        for key in COMPARED:
            if key in a and key in b:
                ratio[key] = b[key] / a[key]
        table += [b, a, ratio]
    return table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 10_000, 100_000])
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", type=Path, default=None, help="write the table as JSON here")
    ap.add_argument("--before", default=None, metavar="REV",
                    help="also measure git revision REV (built once in /tmp) in alternating runs")
    ap.add_argument("--rounds", type=int, default=3, help="alternating runs per build with --before")
    ap.add_argument("--statistic", choices=["best", "median"], default="best",
                    help="with --before: each timing's best (default) or median over the rounds")
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.child:  # one measurement, JSON on stdout (numpy baselines skipped: they do not change)
        rng = np.random.default_rng(0)
        print(json.dumps([bench_size(n, args.threads, rng, numpy_too=False) for n in args.sizes]))
        return 0
    print("SE(3) density, σ_t = 5 mm, σ_r = 0.3 rad, particles uniform in a 0.2 m cube; µs per query / draw")
    if args.before:
        rows = compare(args.sizes, args.threads, args.before, args.rounds, args.statistic)
        print_table(rows, label_key="build")
        print(f"\n{args.statistic} of {args.rounds} alternating runs per build; range [min–max]:")
        for r in rows:
            spans = [f"{k} {r[k]:.4g} [{r[k + '_range'][0]:.4g}–{r[k + '_range'][1]:.4g}]"
                     for k in COMPARED if k + "_range" in r]
            if spans:
                print(f"  n = {r['n']}, {r['build']}: " + "; ".join(spans))
    else:
        rng = np.random.default_rng(0)
        rows = []
        for n in args.sizes:
            rows.append(bench_size(n, args.threads, rng))
            print(f"n = {n} done", file=sys.stderr)
        print_table(rows)
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        tmp = args.json.with_suffix(".tmp")
        tmp.write_text(json.dumps({"benchmark": "density", "rows": rows}, indent=2))
        tmp.replace(args.json)
    return 0


if __name__ == "__main__":
    sys.exit(main())
