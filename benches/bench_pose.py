"""Pose-estimation benchmark: every method on the same scenes, one table, one JSON file.

Scenes: the Stanford bunny (``stanford-bunny.obj``, metres) among clutter made from the real
models of ``shared/data/scans`` (the UWA parasaurolophus scaled to 50 %, a box the size of the
PCL milk carton) and procedural primitives, seen by a virtual Kinect
(:func:`graspdens.scenes.make_benchmark_scenes`), in the settings "moderate" (occlusion
0.55–0.70) and "hard" (0.60–0.90, with an occluder), occlusion levels stratified over the
range; plus the real PCL scan ``bun0.pcd`` (ground truth: identity).

Metrics (``pose_metrics.py``): ADD, ADI, rotation and translation errors; success if
ADD < 0.1 × diameter; strict success if rotation < 5° and translation < 0.05 × diameter.

    python benches/bench_pose.py --scenes 10 --out benches/results/pose.json

Methods: ``pose_peers.PEERS`` and graspdens (``run_graspdens`` below: the one place where
graspdens' own estimator is called). A method that is not available is reported and skipped.
"""

from __future__ import annotations

import argparse
import itertools
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np

from graspdens import io as gio
from graspdens import scenes
from graspdens.conventions import matrix_from_pose

sys.path.insert(0, str(Path(__file__).resolve().parent))  # the sibling modules below
from pose_metrics import evaluate  # noqa: E402
from pose_peers import PEERS  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
MODEL_POINTS = 5000
OCCLUSION_BINS = np.round(np.arange(0.55, 0.951, 0.05), 2)


class MethodUnavailable(RuntimeError):
    """The method cannot run in this environment (missing package or API)."""


# ----------------------------------------------------------------------------- graspdens method
# >>> GRASPDENS PLUG-IN POINT: the lead completes this once `gd.estimate_pose` exists. <<<
def run_graspdens(model_points, model_normals, scene_points, viewpoint, *, diameter, seed):
    """graspdens' pose estimate (SPEC §4): annealed MCMC on the model/scene cross-correlation.

    Same contract as the peers: returns (4 × 4 model → scene transform, seconds). Raises
    MethodUnavailable until the API it needs exists, so the benchmark runs without it.
    """
    try:
        import graspdens as gd
    except ImportError as exc:
        raise MethodUnavailable(f"graspdens does not import: {exc}") from None
    if not hasattr(gd, "estimate_pose"):
        raise MethodUnavailable("graspdens.estimate_pose is not implemented yet")
    t0 = time.perf_counter()
    # TODO(lead): build both visual models with the package's own constructors (scene normals
    # by the core's local PCA, axial; bandwidths as SPEC §4 / Nuklei defaults). Placeholder:
    sigma_t, sigma_r = 0.02 * diameter, 0.3
    model = gd.R3S2Density(np.hstack([model_points, model_normals]),
                           position_bandwidth=sigma_t, orientation_bandwidth=sigma_r)
    scene = gd.R3S2Density(np.hstack([scene_points, _scene_normals(gd, scene_points, viewpoint)]),
                           position_bandwidth=sigma_t, orientation_bandwidth=sigma_r)
    est = gd.estimate_pose(model, scene, seed=seed)
    elapsed = time.perf_counter() - t0
    return matrix_from_pose(est.pose), elapsed


def _scene_normals(gd, points, viewpoint):
    """TODO(lead): the core's normal estimation; its Python name is not settled yet."""
    for name in ("estimate_normals",):
        if hasattr(gd, name):
            return getattr(gd, name)(points, viewpoint=viewpoint)
    raise MethodUnavailable("graspdens has no normal estimation for scene clouds yet")
# <<< end of the graspdens plug-in point >>>


METHODS = {**PEERS, "graspdens": run_graspdens}


# ----------------------------------------------------------------------------- scenes

def load_assets():
    bunny = gio.read_mesh(DATA / "scans" / "stanford-bunny.obj")
    dino = gio.read_mesh(DATA / "scans" / "parasaurolophus_6700.ply", units="mm")
    dino.apply_scale(0.5)  # 0.36 m long → a tabletop toy
    milk = gio.read_pcd(DATA / "scans" / "milk.pcd").points
    import trimesh

    carton = trimesh.PointCloud(milk).bounding_box_oriented.to_mesh()
    carton.apply_translation(-carton.centroid)
    return bunny, [dino, carton]


def model_cloud(mesh, seed):
    """Area-uniform model points with their face normals (object frame)."""
    pts, face = scenes.sample_surface(mesh, MODEL_POINTS, np.random.default_rng(seed))
    return pts, mesh.face_normals[face]


def benchmark_cases(bunny, clutter, per_setting, seed):
    """Scene dicts for both synthetic settings and the real bun0 scan, and the mean seconds
    spent generating one scene of each setting."""
    cases, seconds = [], {}
    for setting in scenes.SETTINGS:
        t0 = time.perf_counter()
        made = scenes.make_benchmark_scenes(bunny, setting, per_setting, seed=seed, clutter=clutter)
        dt = seconds[setting] = (time.perf_counter() - t0) / max(per_setting, 1)
        print(f"[scenes] {setting}: {per_setting} scenes, {dt:.2f} s each", flush=True)
        for s in made:
            cases.append({"setting": setting, "index": s.info["index"], "points": s.points,
                          "viewpoint": s.camera_pose[:3], "gt": matrix_from_pose(s.pose_gt),
                          "occlusion": s.occlusion, "n_target": int((s.labels == 0).sum())})
    bun0 = DATA / "scans" / "bun0.pcd"
    if bun0.exists():
        pc = gio.read_pcd(bun0)
        # The PCL scan was taken from the +z side of the bunny frame (its normals face +z).
        cases.append({"setting": "real-bun0", "index": 0, "points": pc.points,
                      "viewpoint": np.array([0.0, 0.0, 1.0]), "gt": np.eye(4), "occlusion": None,
                      "n_target": len(pc)})
    return cases, seconds


# ----------------------------------------------------------------------------- report

def summarise(records):
    out = {}
    for key in sorted({(r["setting"], r["method"]) for r in records}):
        rs = [r for r in records if (r["setting"], r["method"]) == key]
        ok = [r for r in rs if r["success"]]

        def med(field, ok=ok):
            return float(np.median([r[field] for r in ok])) if ok else None

        by_occ = {}
        for lo, hi in itertools.pairwise(OCCLUSION_BINS):
            b = [r for r in rs if r["occlusion"] is not None and lo <= r["occlusion"] < hi]
            if b:
                by_occ[f"{lo:.2f}-{hi:.2f}"] = [sum(r["success"] for r in b), len(b)]
        out[f"{key[0]}/{key[1]}"] = {
            "setting": key[0], "method": key[1], "scenes": len(rs),
            "success_rate": len(ok) / len(rs),
            "strict_success_rate": sum(r["strict_success"] for r in rs) / len(rs),
            "median_add_success": med("add"), "median_rot_err_deg_success": med("rot_err_deg"),
            "median_trans_err_success": med("trans_err"),
            "errors": sum("error" in r for r in rs),
            "mean_time_s": float(np.nanmean([r["time_s"] for r in rs])) if any(
                "error" not in r for r in rs) else None,
            "success_by_occlusion": by_occ}
    return out


def print_table(summary):
    head = f"{'setting':<11} {'method':<24} {'n':>3} {'succ':>6} {'strict':>7} " \
           f"{'medADD mm':>10} {'med rot°':>9} {'med t mm':>9} {'time s':>7}"
    print(head)
    print("-" * len(head))

    def fmt(v, k=1.0):
        return "—" if v is None else f"{v * k:.2f}"

    for s in summary.values():
        print(f"{s['setting']:<11} {s['method']:<24} {s['scenes']:>3} {s['success_rate']:>6.0%} "
              f"{s['strict_success_rate']:>7.0%} {fmt(s['median_add_success'], 1e3):>10} "
              f"{fmt(s['median_rot_err_deg_success']):>9} {fmt(s['median_trans_err_success'], 1e3):>9} "
              f"{fmt(s['mean_time_s']):>7}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=10, help="scenes per synthetic setting")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS))
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "pose.json")
    args = ap.parse_args(argv)
    if not DATA.exists():
        sys.exit(f"benchmark data not found at {DATA.resolve()} (the project's shared/data)")

    bunny, clutter = load_assets()
    diameter = scenes.mesh_diameter(bunny)
    model_pts, model_nrm = model_cloud(bunny, args.seed)
    cases, scene_seconds = benchmark_cases(bunny, clutter, args.scenes, args.seed)

    records, skipped = [], {}
    for name in args.methods:
        for case in cases:
            rec = {"method": name, "setting": case["setting"], "index": case["index"],
                   "occlusion": case["occlusion"], "n_scene": len(case["points"]),
                   "n_target": case["n_target"]}
            try:
                est, dt = METHODS[name](model_pts, model_nrm, case["points"], case["viewpoint"],
                                        diameter=diameter, seed=args.seed + case["index"])
            except MethodUnavailable as exc:
                skipped[name] = str(exc)
                print(f"[skip] {name}: {exc}", flush=True)
                break
            except Exception as exc:  # noqa: BLE001 - a method crashing on a scene is a failure
                rec.update(error=f"{type(exc).__name__}: {exc}", success=False,
                           strict_success=False, time_s=float("nan"))
                records.append(rec)
                print(f"[{name}] {case['setting']} #{case['index']} ERROR {rec['error']}", flush=True)
                continue
            rec.update(evaluate(est, case["gt"], model_pts, diameter), time_s=dt,
                       pose=np.asarray(est).tolist())
            records.append(rec)
            occ = "real" if case["occlusion"] is None else f"{case['occlusion']:.2f}"
            print(f"[{name}] {case['setting']} #{case['index']} occ={occ} ADD={rec['add'] * 1e3:.1f} mm "
                  f"rot={rec['rot_err_deg']:.1f}° {'OK' if rec['success'] else '--'} {dt:.2f} s",
                  flush=True)

    summary = summarise(records)
    print()
    print_table(summary)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "seed": args.seed,
            "scenes_per_setting": args.scenes, "diameter": diameter, "model_points": MODEL_POINTS,
            "scene_generation_s": scene_seconds, "python": platform.python_version(),
            "machine": platform.machine(), "skipped": skipped}
    args.out.write_text(json.dumps({"meta": meta, "summary": summary, "records": records}, indent=1))
    print(f"\nwrote {args.out}")


if __name__ == "__main__":
    main()
