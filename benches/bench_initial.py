#!/usr/bin/env python3
"""Success of the vision-based initial densities beside the thesis' Table 5.1.

    python benches/bench_initial.py [--trials 2000] [--workers 2] [--sources surface,edge]
                                    [--objects goblet,mug,teapot,wine_glass] [--json PATH]

For every object and source (``surface``: :func:`object_initial_density`, the thesis'
construction from a surface-point visual model; ``edge``: :func:`object_edge_density`, grasps
across the mesh's convex feature edges), the density is built with its defaults and two pose
sets are executed in the simulator (SPEC §6):

* ``particles`` — ``min(trials, n)`` distinct particles, chosen at random (seeded);
* ``samples`` — ``trials`` draws from the density (what exploration executes).

The table gives the success rate with its binomial standard error, the rejection reasons
(initial collision / no contact / not force-closure) in percent, and the thesis' success rate
of its vision-based initial densities (Table 5.1: goblet 5.9 %, mug 12.6 %, teapot 8.4 %, wine
glass 6.4 %). Every row is seeded: the same command gives the same table.
"""

from __future__ import annotations

import os

# One BLAS thread, as the worker processes use (graspdens.grasp.parallel). Set before numpy loads.
for _var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import json  # noqa: E402
import platform  # noqa: E402
import time  # noqa: E402
from collections import Counter  # noqa: E402
from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

from graspdens.grasp import GraspSimulator  # noqa: E402
from graspdens.grasp.simulator import REASONS  # noqa: E402
from graspdens.learning.initial import object_initial_density  # noqa: E402
from graspdens.learning.initial_edges import object_edge_density  # noqa: E402

#: Thesis Table 5.1: success rate (%) of learning with a vision-based initial density.
THESIS_TABLE_5_1 = {"goblet": 5.9, "mug": 12.6, "teapot": 8.4, "wine_glass": 6.4}
BUILDERS = {"surface": object_initial_density, "edge": object_edge_density}


def measure(sim, poses, workers: int) -> dict:
    t0 = time.perf_counter()
    results = sim.trials(poses, workers=workers, progress=False)
    seconds = time.perf_counter() - t0
    n = len(results)
    ok = np.array([r.success for r in results])
    reasons = Counter(r.reason for r in results)
    p = float(ok.mean())
    return {
        "trials": n,
        "success_percent": 100 * p,
        "stderr_percent": 100 * float(np.sqrt(p * (1 - p) / n)),
        "reasons_percent": {k: 100 * reasons.get(k, 0) / n for k in REASONS if k != "success"},
        "seconds": seconds,
    }


def run(objects, sources, trials: int, workers: int, seed: int) -> list[dict]:
    rows = []
    for name in objects:
        sim = GraspSimulator(name)
        for source in sources:
            t0 = time.perf_counter()
            density = BUILDERS[source](name, seed=seed)
            build = time.perf_counter() - t0
            rng = np.random.default_rng(seed)
            chosen = rng.permutation(len(density))[:min(trials, len(density))]
            for kind, poses in (("particles", density.particles[chosen]),
                                ("samples", density.sample(trials, seed=seed + 1))):
                row = {"object": name, "source": source, "kind": kind, "particles": len(density),
                       "position_bandwidth": density.position_bandwidth,
                       "orientation_bandwidth": density.orientation_bandwidth,
                       "build_seconds": build, "thesis_percent": THESIS_TABLE_5_1.get(name)}
                row.update(measure(sim, poses, workers))
                rows.append(row)
                print(format_row(row), flush=True)
    return rows


HEADER = ("| object | source | executed | trials | success % | initial collision % | no contact % "
          "| not force-closure % | thesis Table 5.1 % |\n| --- | --- | --- | --- | --- | --- | --- | --- | --- |")


def format_row(r: dict) -> str:
    rp = r["reasons_percent"]
    thesis = "" if r["thesis_percent"] is None else f"{r['thesis_percent']:.1f}"
    return (f"| {r['object']} | {r['source']} | {r['kind']} | {r['trials']} | "
            f"{r['success_percent']:.1f} ± {r['stderr_percent']:.1f} | {rp['initial collision']:.1f} | "
            f"{rp['no contact']:.1f} | {rp['not force-closure']:.1f} | {thesis} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--trials", type=int, default=2000, help="trials per object, source and pose set")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--objects", default=",".join(THESIS_TABLE_5_1))
    ap.add_argument("--sources", default="surface,edge", help="comma-separated: surface, edge")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--json", type=Path, help="write the rows and the configuration here")
    a = ap.parse_args(argv)
    if a.trials < 1 or a.workers < 1:
        ap.error("--trials and --workers must be >= 1")
    sources = [s for s in a.sources.split(",") if s]
    unknown = sorted(set(sources) - set(BUILDERS))
    if unknown:
        ap.error(f"unknown source(s) {unknown}; choose from {sorted(BUILDERS)}")
    objects = [o for o in a.objects.split(",") if o]
    print(HEADER, flush=True)
    t0 = time.perf_counter()
    rows = run(objects, sources, a.trials, a.workers, a.seed)
    total = time.perf_counter() - t0
    if a.json:
        a.json.parent.mkdir(parents=True, exist_ok=True)
        a.json.write_text(json.dumps({
            "config": {"trials": a.trials, "workers": a.workers, "seed": a.seed, "objects": objects,
                       "sources": sources},
            "machine": {"python": platform.python_version(), "cpus": os.cpu_count()},
            "wall_seconds": total, "rows": rows}, indent=2))
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
