#!/usr/bin/env python3
"""Generality computation (thesis Eq. 5.2–5.5) per second: graspdens against numpy, same run.

    python benches/bench_generalize.py [--parts 4] [--objects mug,goblet,teapot,wine_glass]
                                       [--voxel 0.006] [--threads 0] [--json PATH]

Library: each object's surface-point visual model (``mesh_surface_model`` at ``--voxel``) and,
as its grasp density, the vision-based initial density (the learned densities of the
exploration experiment are not needed to time the estimator). ``--parts`` parts are cut from the
first object and each is scored on every other object, ``f(p, o)``
(:func:`graspdens.learning.generalize.part_object_score`), with the bench settings below.

The numpy baseline runs the *same estimator on the same random draws*: proposals, refinement
draws and draws of ``h`` come from graspdens (sampling is cheap), and every density evaluation —
the cross-correlations ``d̂_v`` (Eq. 5.2, the bulk of the work), the refinement kernel, ``h`` and
``o_g`` — is the exact dense kernel sum of ``benches/numpy_density.py``. Its scores must agree
with graspdens' up to the kd-tree truncation (reported as the largest difference).
"""
from __future__ import annotations

import argparse
import json
import math
import platform
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import numpy_density as npd  # noqa: E402

import graspdens as gd  # noqa: E402
from graspdens.conventions import matrix_from_quat  # noqa: E402
from graspdens.learning import generality as gen  # noqa: E402
from graspdens.learning import transfer as tr  # noqa: E402
from graspdens.learning.generalize import LearnedObject, candidate_parts, part_object_score  # noqa: E402
from graspdens.learning.initial import object_initial_density  # noqa: E402

SETTINGS = dict(n_proposals=400, refine_rounds=1, n_refine=200, n_correlation=100, n_particles=500,
                n_samples=500)


def np_eval(d, x):
    return npd.evaluate(d.particles, d.weights, d.position_bandwidth, d.orientation_bandwidth, x)


def np_correlation(part, ov, poses, n, seed):
    """d̂_v at poses with graspdens' draws of p_v, o_v evaluated densely in numpy."""
    z = part.visual.sample(n, seed=seed)
    R = matrix_from_quat(poses[:, 3:])                                   # (P, 3, 3)
    pos = np.einsum("pij,nj->pni", R, z[:, :3]) + poses[:, None, :3]
    nrm = np.einsum("pij,nj->pni", R, z[:, 3:])
    q = np.concatenate([pos, nrm], axis=2).reshape(-1, 6)
    return np_eval(ov, q).reshape(len(poses), n).mean(axis=1)


def np_part_object_score(part, obj, *, c, seed, n_proposals, refine_rounds, n_refine, n_correlation,
                         n_particles, n_samples):
    """``part_object_score`` with numpy evaluations (mirrors transfer.align_part / alignment_mixture /
    generality.bhattacharyya step for step, same seeds)."""
    ov = obj.visual
    a_seed = gen._derived(seed, 0)
    seeds = tr._seeds(a_seed, 0, 2 + refine_rounds)
    cs = seeds[0] % 2**63
    poses = gd.sample_cross_correlation(part.visual, ov, n_proposals, seed=seeds[1])
    d = np_correlation(part, ov, poses, n_correlation, cs)
    log_q = tr._log_correlation_proposal(d)
    sigma_t, sigma_r = 2 * ov.position_bandwidth, 0.2
    for k in range(refine_rounds):
        log_w = tr._log_weights(d, log_q, c)
        q = tr._refinement_kernel(poses, log_w, sigma_t / 2**k, max(sigma_r / 2**k, 1e-3))
        new = q.sample(n_refine, seed=seeds[2 + k])
        with np.errstate(divide="ignore"):
            log_q = np.concatenate([log_q, np.log(np_eval(q, new))])
        poses = np.concatenate([poses, new])
        d = np.concatenate([d, np_correlation(part, ov, new, n_correlation, cs)])
    al = tr.PartAlignment(part, poses, d, log_q, c)
    h = tr.alignment_mixture([al], n_particles=n_particles, seed=gen._derived(seed, 1))
    x = h.sample(n_samples, seed=gen._derived(seed, 2))
    return float(np.mean(np.sqrt(np_eval(obj.grasp, x) / np_eval(h, x))))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--parts", type=int, default=4)
    ap.add_argument("--objects", default="mug,goblet,teapot,wine_glass")
    ap.add_argument("--voxel", type=float, default=0.006)
    ap.add_argument("--threads", type=int, default=0)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)
    gd.set_num_threads(args.threads)
    names = args.objects.split(",")
    lib = []
    for name in names:
        grasp = object_initial_density(name, n=600).with_bandwidths(position_bandwidth=0.01, orientation_bandwidth=0.3)
        obj = LearnedObject.builtin(name, grasp)
        visual = gd.visual.mesh_surface_model(gd.grasp.objects.load_object(name).trimesh(), voxel=args.voxel,
                                              appearance=False)
        lib.append(LearnedObject(obj.name, visual, grasp))
    parts = candidate_parts(lib[0], args.parts, seed=0)
    pairs = [(p, o) for p in parts for o in lib[1:]]
    t = time.perf_counter()
    # The numpy baseline mirrors the cross-correlation sampler step for step; the point-pair
    # hypotheses that also seed the alignment (n_anchors) are off on both sides.
    ours = [part_object_score(p, o, c=5.0, seed=i, n_anchors=0, **SETTINGS).score.value
            for i, (p, o) in enumerate(pairs)]
    t_ours = time.perf_counter() - t
    t = time.perf_counter()
    base = [np_part_object_score(p, o, c=5.0, seed=i, **SETTINGS) for i, (p, o) in enumerate(pairs)]
    t_np = time.perf_counter() - t
    out = {
        "pairs": len(pairs), "settings": SETTINGS, "voxel": args.voxel,
        "visual_particles": {o.name: len(o.visual) for o in lib},
        "graspdens": {"seconds": t_ours, "pairs_per_second": len(pairs) / t_ours},
        "numpy": {"seconds": t_np, "pairs_per_second": len(pairs) / t_np},
        "speedup": t_np / t_ours,
        "max_score_difference": float(np.max(np.abs(np.array(ours) - np.array(base)))),
        "threads": gd.num_threads(), "machine": platform.machine(), "python": platform.python_version(),
    }
    print(f"{len(pairs)} (part, object) pairs, visual models {out['visual_particles']}")
    print(f"graspdens {out['graspdens']['pairs_per_second']:.2f} pairs/s   numpy {out['numpy']['pairs_per_second']:.3f} "
          f"pairs/s   speed-up {out['speedup']:.1f}x   max |Δf| {out['max_score_difference']:.2e}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=2))
    return 0 if math.isfinite(out["speedup"]) else 1


if __name__ == "__main__":
    sys.exit(main())
