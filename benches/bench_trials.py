#!/usr/bin/env python3
"""Grasp-trial throughput on the mug: 1 and 2 workers, where a trial's time goes, and a
naive fixed-step baseline measured in the same run.

    python benches/bench_trials.py [--n 4000] [--json out/bench_trials.json]

Poses imitate the thesis' vision-based initial density (Section 5.4.2): a random surface point
of the mug, the hand approaching along the inward normal from a stand-off of 0–3 cm (palm face
to surface), a uniformly random spin about the approach axis (seeded).

Baseline ("naive"): the same MuJoCo queries, but the hand and fingers move in fixed steps
(0.25 mm approach, 0.5° flexion), a link stopping at the first step that comes within the
contact tolerance and backing off a step that interpenetrates — what a straightforward port of a
GraspIt-style loop does. The table reports both throughputs, their ratio, and how often both
give the same success label.
"""

from __future__ import annotations

import os

# One BLAS thread, as the worker processes use (graspdens.grasp.parallel): a trial's linear
# algebra is tiny and BLAS threads only compete with the other workers. Set before numpy loads.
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


def thesis_like_poses(sim, n, seed=0):
    import trimesh
    from scipy.spatial.transform import Rotation
    rng = np.random.default_rng(seed)
    mesh = sim.object.trimesh()
    pts, face = trimesh.sample.sample_surface(mesh, n, seed=seed)
    normals = mesh.face_normals[face]
    standoff = rng.uniform(0.0, 0.03, size=(n, 1))
    pos = pts + normals * standoff
    z = -normals
    helper = np.where(np.abs(z[:, [0]]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    x = np.cross(helper, z)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    y = np.cross(z, x)
    base = Rotation.from_matrix(np.stack([x, y, z], axis=2))
    spin = Rotation.from_rotvec(np.c_[np.zeros((n, 2)), rng.uniform(0, 2 * np.pi, n)])
    q = (base * spin).as_quat()
    return np.c_[pos, q[:, 3], q[:, :3]]


class NaiveSimulator(GraspSimulator):
    """Fixed-step motion (the baseline); contact tolerance, protocol and ε unchanged."""

    APPROACH_STEP = 0.25e-3
    FLEX_STEP = np.radians(0.5)

    def _trial(self, pose):
        from graspdens.grasp.simulator import _EMPTY, _quat_to_mat
        from graspdens.grasp.quality import ferrari_canny
        st, d = self.stats, self.data
        t0 = time.perf_counter()
        pos0, quat = pose[:3], pose[3:]
        adir = _quat_to_mat(quat)[:, 2]
        gaps = self._place(pose)
        t1 = time.perf_counter()
        st.seconds["collision"] += t1 - t0
        if gaps.min() < 0:
            return self._result(False, 0.0, REASONS[0], _EMPTY, pose, 0.0)
        s = 0.0
        while s < self.approach and gaps.min() > self.touch:
            s_new = min(self.approach, s + self.APPROACH_STEP)
            self._set_pose(pos0 + s_new * adir, quat)
            g = self._query()
            if g.min() < 0:                              # stepped into it: back off
                self._set_pose(pos0 + s * adir, quat)
                gaps = self._query()
                break
            s, gaps = s_new, g
        t2 = time.perf_counter()
        st.seconds["approach"] += t2 - t1
        theta, prox = np.zeros(3), np.zeros(3)
        phase = np.zeros(3, dtype=int)
        r = self.geometry.distal_ratio
        while not np.all(phase == 2):
            old_theta, old_prox = theta.copy(), prox.copy()
            for i in range(3):
                if phase[i] == 2:
                    continue
                theta[i] = min(theta[i] + self.FLEX_STEP, self._theta_max)
                if phase[i] == 0:
                    prox[i] = theta[i]
            d.qpos[self._prox_adr], d.qpos[self._dist_adr] = prox, theta * r
            gaps = self._query()
            for i in range(3):
                if phase[i] == 2:
                    continue
                gp, gd = gaps[1 + 2 * i], gaps[2 + 2 * i]
                if min(gp, gd) < 0:                      # overshoot: undo this finger's step
                    theta[i], prox[i] = old_theta[i], old_prox[i]
                    phase[i] = 2 if gd < 0 or phase[i] == 1 else 1
                elif gd <= self.touch or theta[i] >= self._theta_max:
                    phase[i] = 2
                elif gp <= self.touch:
                    phase[i] = 1
            d.qpos[self._prox_adr], d.qpos[self._dist_adr] = prox, theta * r
        self._query()
        t3 = time.perf_counter()
        st.seconds["closing"] += t3 - t2
        c = self._contacts()
        fp = np.concatenate([pos0 + s * adir, quat])
        if len(c) == 0:
            res = self._result(False, 0.0, REASONS[1], c, fp, s)
        else:
            mu = np.where(c.links == 0, self.palm_friction, self.friction)
            eps = ferrari_canny(c.positions, c.normals, friction=mu, center=self.object.center,
                                radius=self.object.radius)
            res = self._result(eps > self.threshold, eps,
                               REASONS[3] if eps > self.threshold else REASONS[2], c, fp, s)
        st.seconds["quality"] += time.perf_counter() - t3
        return res


def timed(fn):
    t = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--n", type=int, default=4000, help="trials per measurement")
    ap.add_argument("--naive-n", type=int, default=400, help="trials for the naive baseline")
    ap.add_argument("--object", default="mug",
                    help="goblet, mug, teapot, wine_glass or a mesh path")
    ap.add_argument("--json", type=Path, help="write the results here")
    args = ap.parse_args(argv)

    sim = GraspSimulator(args.object)
    poses = thesis_like_poses(sim, args.n, seed=0)
    sim.trial(poses[0])                                   # warm caches
    sim.stats.reset()
    cpu0 = time.process_time()
    serial, t1 = timed(lambda: sim.trials(poses, workers=1, progress=False))
    cpu1 = time.process_time() - cpu0     # robust to other load on the machine
    st = sim.stats
    breakdown = {k: v / st.trials for k, v in st.seconds.items()}
    queries = st.queries / st.trials
    capped = st.capped

    par, t2 = timed(lambda: sim.trials(poses, workers=2, progress=False))
    assert [r.epsilon for r in par] == [r.epsilon for r in serial], "executors disagree"
    # Pool start-up (spawning 2 interpreters, importing MuJoCo, compiling the model) is part
    # of the 2-worker wall time; measured alone so the steady-state rate can be shown too.
    _, t_start = timed(lambda: sim.trials(poses[:2], workers=2, progress=False))

    naive = NaiveSimulator(args.object)
    m = min(args.naive_n, args.n)
    naive_res, tn = timed(lambda: [naive._trial(p) for p in poses[:m]])
    agree = np.mean([a.success == b.success for a, b in zip(naive_res, serial[:m])])
    naive_breakdown = {k: v / m for k, v in naive.stats.seconds.items()}

    rate1, rate2, rate_n = args.n / t1, args.n / t2, m / tn
    rate2_steady = args.n / max(t2 - t_start, 1e-9)
    outcomes = Counter(r.reason for r in serial)
    result = {
        "object": args.object, "trials": args.n, "cpus": os.cpu_count(),
        "python": platform.python_version(),
        "blas_threads": os.environ["OPENBLAS_NUM_THREADS"],
        "trials_per_s": {"1_worker": rate1, "2_workers": rate2,
                         "2_workers_excluding_pool_startup": rate2_steady,
                         "naive_fixed_step_1_worker": rate_n,
                         "1_worker_per_cpu_second": args.n / cpu1},
        "load_average_1min": os.getloadavg()[0],
        "pool_startup_s": t_start,
        "ratios": {"2_workers_vs_1": rate2 / rate1, "1_worker_vs_naive": rate1 / rate_n,
                   "2_workers_vs_naive": rate2 / rate_n},
        "seconds_per_trial": breakdown, "queries_per_trial": queries,
        "closings_stopped_by_query_cap": capped,
        "naive_seconds_per_trial": naive_breakdown,
        "naive_queries_per_trial": naive.stats.queries / m,
        "naive_success_label_agreement": float(agree),
        "outcomes": {k: outcomes.get(k, 0) for k in REASONS},
        "success_rate": outcomes.get("success", 0) / args.n,
    }

    print(f"grasp trials on the {args.object}: {args.n} thesis-like poses, {os.cpu_count()} CPUs, "
          f"load average {os.getloadavg()[0]:.1f}")
    print(f"{'configuration':38s} {'trials/s':>10s} {'ratio':>8s}")
    print(f"{'naive fixed-step, 1 worker':38s} {rate_n:10.1f} {1.0:8.2f}")
    print(f"{'conservative advancement, 1 worker':38s} {rate1:10.1f} {rate1 / rate_n:8.2f}")
    print(f"{'  (per CPU-second of that process)':38s} {args.n / cpu1:10.1f} {args.n / cpu1 / rate_n:8.2f}")
    print(f"{'conservative advancement, 2 workers':38s} {rate2:10.1f} {rate2 / rate_n:8.2f}")
    print(f"{'  (excluding {:.1f} s pool start-up)'.format(t_start):38s} {rate2_steady:10.1f} "
          f"{rate2_steady / rate_n:8.2f}")
    print(f"\n{'phase':12s} {'µs/trial':>10s} {'share':>7s} {'naive µs':>10s}")
    total = sum(breakdown.values())
    for k, v in breakdown.items():
        print(f"{k:12s} {v * 1e6:10.0f} {v / total:7.1%} {naive_breakdown[k] * 1e6:10.0f}")
    print(f"{'queries':12s} {queries:10.1f} {'':7s} {naive.stats.queries / m:10.1f}")
    print(f"\noutcomes: {dict(outcomes)}; naive/fast success labels agree on {agree:.1%}; "
          f"closings stopped by the query cap: {capped}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
