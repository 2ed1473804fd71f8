"""Pose-estimation benchmark: every method on the same scenes, one table, one JSON file.

Scenes: the Stanford bunny (``stanford-bunny.obj``, metres) among clutter made from the real
models of ``shared/data/scans`` (the UWA parasaurolophus scaled to 50 %, a box the size of the
PCL milk carton) and procedural primitives, seen by a virtual Kinect
(:func:`graspdens.scenes.make_benchmark_scenes`), in the settings "moderate" (occlusion
0.55–0.70) and "hard" (0.60–0.90, with an occluder), occlusion levels stratified over the
range; plus real scans (``pose_real.py``: bun0 with ground truth, and three Nuklei/PCL scenes
judged by inlier fraction and a picture in ``--pictures``).

Metrics (``pose_metrics.py``): ADD, ADI, rotation and translation errors; success if
ADD < 0.1 × diameter; strict success if rotation < 5° and translation < 0.05 × diameter.

    python benches/bench_pose.py --scenes 10 --out benches/results/pose.json
    python benches/bench_pose.py --scenes 40 --reference-scenes 10 --remove-plane   # README table
    python benches/bench_pose.py --scenes 20 --methods graspdens-fast graspdens-thorough \
        --before af15978 --cache /tmp/scenes20.pkl                                  # speed, before/after

``--before REV`` also runs REV's ``fast`` preset on the same scenes (REV's extension built once by
``bench_density.build_before`` into ``/tmp/graspdens-before/<sha>``, run in a child process) as
the method ``graspdens-fast@REV``, so one table compares an earlier build with this one. Every
graspdens row also reports the search's CPU time per scene (``cpu s``, all threads: what a loaded
machine inflates least) and the JSON the wall time of each search stage (``stage_seconds``).

Methods: graspdens' "fast" and "reference" presets (``_graspdens`` below: the one place where
graspdens' estimator is called) and ``pose_peers.PEERS``. The reference preset takes ≈ 10 s a
scene on 2 cores, the others < 1 s: the default run (10 + 10 scenes, 4 real scans, three
methods) takes about 5 minutes, the README's (40 + 40, reference on 10 + 10) about 7. A method
that is not available is reported and skipped.
"""

from __future__ import annotations

import argparse
import itertools
import json
import pickle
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
from pose_real import inlier_fraction, real_cases  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
MODEL_POINTS = 20000  # area-uniform model samples given to every method (≈ 2 800 voxels)
OCCLUSION_BINS = np.round(np.arange(0.55, 0.951, 0.05), 2)


class MethodUnavailable(RuntimeError):
    """The method cannot run in this environment (missing package or API)."""


# ----------------------------------------------------------------------------- graspdens method

def _graspdens(method):
    """graspdens' estimator (SPEC §4) with the package's own visual models, as a peer method.

    Both clouds become surface models on one voxel grid (``graspdens.visual`` defaults:
    voxel = diameter / 40, σ_t = 1 voxel, σ_r = 0.3 rad); scene normals by k-NN PCA oriented
    towards the sensor; the sensor position is passed to the search (free-space evidence). The
    time covers both models and the search, like the peers'.
    """
    def run(model_points, model_normals, scene_points, viewpoint, *, diameter, seed):
        try:
            from graspdens import pose as pose_api
            from graspdens import visual
            from graspdens.pose import estimate_pose
        except ImportError as exc:
            raise MethodUnavailable(f"graspdens does not import: {exc}") from None
        t0, c0 = time.perf_counter(), time.process_time()
        voxel = visual.default_voxel(diameter)
        model = visual.surface_model(model_points, model_normals, voxel=voxel)
        scene = visual.scene_model(scene_points, voxel=voxel, viewpoint=viewpoint)
        # The sensor position enables the free-space term where the core has it.
        extra = {"viewpoint": viewpoint} if "viewpoint" in getattr(pose_api, "_OVERRIDES", ()) else {}
        est = estimate_pose(model, scene, seed=seed, method=method, **extra)
        run.last = {"cpu_s": time.process_time() - c0, "stage_seconds": getattr(est, "stage_seconds", {})}
        return matrix_from_pose(est.pose), time.perf_counter() - t0

    run.__name__ = f"graspdens_{method}"
    run.last = {}
    return run


def _graspdens_before(rev, cases, model_pts, model_nrm, diameter):
    """REV's ``fast`` preset as a method: REV's extension (built once, cached) runs every case in
    one child process (``--child``); the returned callable looks each case's result up."""
    import subprocess
    import tempfile

    from bench_density import build_before

    tree = build_before(rev)
    with tempfile.TemporaryDirectory() as tmp:
        job, out = Path(tmp) / "job.pkl", Path(tmp) / "out.pkl"
        with job.open("wb") as f:
            pickle.dump([{"points": c["points"], "viewpoint": c["viewpoint"], "seed": c["seed"],
                          "model_pts": c.get("model_pts", model_pts), "model_nrm": c.get("model_nrm", model_nrm),
                          "diameter": c.get("diameter", diameter)} for c in cases], f)
        env = {**__import__("os").environ, "PYTHONPATH": str(tree / "python")}
        subprocess.run([sys.executable, __file__, "--child", str(job), str(out)], env=env, check=True)
        with out.open("rb") as f:
            results = pickle.load(f)
    by_case = {(c["setting"], c["index"]): r for c, r in zip(cases, results)}

    def run(model_points, model_normals, scene_points, viewpoint, *, diameter, seed, case):
        r = by_case[(case["setting"], case["index"])]
        run.last = {"cpu_s": r["cpu_s"]}
        return r["matrix"], r["time_s"]

    run.last = {}
    return run


def _child(job, out):
    """Child of ``--before``: graspdens' ``fast`` (whichever build is on the path) on each case."""
    import graspdens

    method = METHODS["graspdens-fast"]
    with open(job, "rb") as f:
        jobs = pickle.load(f)
    results = []
    for j in jobs:
        est, dt = method(j["model_pts"], j["model_nrm"], j["points"], j["viewpoint"],
                         diameter=j["diameter"], seed=j["seed"])
        results.append({"matrix": est, "time_s": dt, "cpu_s": method.last["cpu_s"]})
    print(f"[before] {len(results)} scenes with {Path(graspdens.__file__).parent}", flush=True)
    with open(out, "wb") as f:
        pickle.dump(results, f)


def _graspdens_hierarchical():
    """graspdens' hierarchical model (SPEC §11, ``docs/hierarchy.md``): the same surface model,
    learned into a tree of parts with the defaults, located by belief propagation. The time
    covers both models, the learning and the inference. The last estimate (with its per-part
    visibility) is kept on ``run.estimate`` for the visibility check against the ground truth;
    ``run.last`` holds the CPU time and the inference's stage timings."""
    def run(model_points, model_normals, scene_points, viewpoint, *, diameter, seed):
        try:
            from graspdens import visual
            from graspdens.pose import estimate_pose
        except ImportError as exc:
            raise MethodUnavailable(f"graspdens does not import: {exc}") from None
        if not hasattr(visual, "hierarchical_model"):
            raise MethodUnavailable("graspdens.visual has no hierarchical_model")
        t0, c0 = time.perf_counter(), time.process_time()
        voxel = visual.default_voxel(diameter)
        model = visual.hierarchical_model(visual.surface_model(model_points, model_normals, voxel=voxel))
        scene = visual.scene_model(scene_points, voxel=voxel, viewpoint=viewpoint)
        est = estimate_pose(model, scene, seed=seed, viewpoint=viewpoint)
        run.estimate = (model, est, voxel)
        run.last = {"cpu_s": time.process_time() - c0, "stage_seconds": dict(est.stage_seconds)}
        return matrix_from_pose(est.pose), time.perf_counter() - t0

    run.__name__ = "graspdens_hierarchical"
    run.last, run.estimate = {}, None
    return run


METHODS = {"graspdens-fast": _graspdens("fast"), "graspdens-reference": _graspdens("reference"), **PEERS}
#: Methods run only when asked for (``--hierarchical``, or by name: the ``thorough`` preset is the
#: ``fast`` preset of before issue 10's speed-up, about twice the work).
EXTRA_METHODS = {"graspdens-hierarchical": _graspdens_hierarchical(),
                 "graspdens-thorough": _graspdens("thorough")}
VISIBLE = 0.3  # a part is visible when this fraction of its primitives is explained


def part_visibility_truth(model, case, voxel):
    """Ground-truth visibility of each part: the fraction of its primitives, placed at the true
    pose, explained by the scene's *target* points alone (the renderer's labels), with the test
    of the estimate's visibility (``graspdens.hierarchy.inference``)."""
    from graspdens import visual
    from graspdens.conventions import pose_from_matrix
    from graspdens.hierarchy.inference import _SceneIndex

    target = case.get("target")
    if target is None or len(target) < 3:
        return None
    index = _SceneIndex(visual.scene_model(target, voxel=voxel, viewpoint=case["viewpoint"]))
    gt = pose_from_matrix(case["gt"])
    return [float(index.explained(model.flat.particles[p.particles], gt).mean()) for p in model.parts]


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


def benchmark_cases(bunny, clutter, per_setting, seed, settings=None):
    """Scene dicts for the synthetic ``settings`` (default: all of :data:`scenes.SETTINGS`), and
    the mean seconds spent generating one scene of each setting."""
    cases, seconds = [], {}
    for setting in (scenes.SETTINGS if settings is None else settings):
        t0 = time.perf_counter()
        made = scenes.make_benchmark_scenes(bunny, setting, per_setting, seed=seed, clutter=clutter,
                                            max_tries=400)
        dt = seconds[setting] = (time.perf_counter() - t0) / max(per_setting, 1)
        print(f"[scenes] {setting}: {per_setting} scenes, {dt:.2f} s each", flush=True)
        for s in made:
            cases.append({"setting": setting, "index": s.info["index"], "points": s.points,
                          "viewpoint": s.camera_pose[:3], "gt": matrix_from_pose(s.pose_gt),
                          "occlusion": s.occlusion, "n_target": int((s.labels == 0).sum()),
                          "target": s.points[s.labels == 0]})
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
            "mean_cpu_s": float(np.mean([r["cpu_s"] for r in rs])) if all("cpu_s" in r for r in rs) else None,
            "success_by_occlusion": by_occ}
        agree = [r["part_visibility_agree"] for r in rs if "part_visibility_agree" in r]
        if agree:
            out[f"{key[0]}/{key[1]}"]["part_visibility_agreement"] = float(np.mean(agree))
    return out


def print_table(summary):
    head = f"{'setting':<11} {'method':<24} {'n':>3} {'succ':>6} {'strict':>7} " \
           f"{'medADD mm':>10} {'med rot°':>9} {'med t mm':>9} {'time s':>7} {'cpu s':>6}"
    print(head)
    print("-" * len(head))

    def fmt(v, k=1.0):
        return "—" if v is None else f"{v * k:.2f}"

    for s in summary.values():
        print(f"{s['setting']:<11} {s['method']:<24} {s['scenes']:>3} {s['success_rate']:>6.0%} "
              f"{s['strict_success_rate']:>7.0%} {fmt(s['median_add_success'], 1e3):>10} "
              f"{fmt(s['median_rot_err_deg_success']):>9} {fmt(s['median_trans_err_success'], 1e3):>9} "
              f"{fmt(s['mean_time_s']):>7} {fmt(s.get('mean_cpu_s')):>6}"
              + (f"  parts visible agree {s['part_visibility_agreement']:.0%}" if "part_visibility_agreement" in s else ""))


def print_real(records):
    print(f"\n{'real scan':<12} {'method':<24} {'inliers':>8} {'ADD mm':>8} {'time s':>7}")
    for r in records:
        add = "—" if r.get("add") is None else f"{r['add'] * 1e3:.1f}"
        inl = "—" if r.get("inliers") is None else f"{r['inliers']:.0%}"
        print(f"{r['setting']:<12} {r['method']:<24} {inl:>8} {add:>8} {r['time_s']:>7.2f}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=10, help="scenes per synthetic setting (0: none)")
    ap.add_argument("--reference-scenes", type=int, default=None,
                    help="scenes per setting for graspdens-reference (≈ 10 s each), evenly spread over "
                         "the others' (default: all of them)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS) + list(EXTRA_METHODS))
    ap.add_argument("--hierarchical", action="store_true",
                    help="also run graspdens' hierarchical model (belief propagation, docs/hierarchy.md) "
                         "and check its per-part visibility against the ground truth")
    ap.add_argument("--settings", nargs="*", default=list(scenes.SETTINGS), choices=list(scenes.SETTINGS),
                    help="synthetic settings to generate, or to take from --cache (default: all)")
    ap.add_argument("--no-real", action="store_true", help="skip the real-scan cases")
    ap.add_argument("--remove-plane", action="store_true",
                    help="drop the table plane (RANSAC, graspdens.visual.segment_plane) from the "
                         "synthetic scenes before every method, as a tabletop pipeline would")
    ap.add_argument("--cache", type=Path, help="pickle of the synthetic scenes: read if present, else written")
    ap.add_argument("--before", metavar="REV", default=None,
                    help="also run git revision REV's fast preset on the same scenes (method graspdens-fast@REV)")
    ap.add_argument("--child", nargs=2, metavar=("JOB", "OUT"), help=argparse.SUPPRESS)
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parent / "results" / "pose.json")
    ap.add_argument("--pictures", type=Path, default=Path("out/bench/pose"),
                    help="directory of the real-scan overlay PNGs")
    args = ap.parse_args(argv)
    if args.child:
        return _child(*args.child)
    if args.hierarchical and "graspdens-hierarchical" not in args.methods:
        args.methods.append("graspdens-hierarchical")
    if not DATA.exists():
        sys.exit(f"benchmark data not found at {DATA.resolve()} (the project's shared/data)")

    bunny, clutter = load_assets()
    diameter = scenes.mesh_diameter(bunny)
    model_pts, model_nrm = model_cloud(bunny, args.seed)
    cases, scene_seconds = [], {}
    if args.cache and args.cache.exists():
        with args.cache.open("rb") as f:
            cases, scene_seconds = pickle.load(f)
        cases = [c for c in _subsample(cases, args.scenes) if c["setting"] in args.settings]
        print(f"[scenes] {len(cases)} scenes from {args.cache}", flush=True)
    elif args.scenes:
        cases, scene_seconds = benchmark_cases(bunny, clutter, args.scenes, args.seed, args.settings)
        if args.cache:
            with args.cache.open("wb") as f:
                pickle.dump((cases, scene_seconds), f)
    if args.remove_plane:
        cases = [_without_plane(c, diameter) for c in cases]
    if not args.no_real:
        cases += real_cases(DATA, bunny, model_pts, model_nrm)

    methods = {**METHODS, **EXTRA_METHODS}
    if args.before:
        name = f"graspdens-fast@{args.before}"
        for c in cases:
            c["seed"] = args.seed + c["index"]
        methods[name] = _graspdens_before(args.before, cases, model_pts, model_nrm, diameter)
        args.methods.insert(0, name)
    records, skipped = [], {}
    for name in args.methods:
        mine = cases
        if name == "graspdens-reference" and args.reference_scenes is not None:
            synthetic = [c for c in cases if not c["setting"].startswith("real-")]
            mine = _subsample(synthetic, args.reference_scenes) + [c for c in cases if c["setting"].startswith("real-")]
        for case in mine:
            m_pts, m_nrm = case.get("model_pts", model_pts), case.get("model_nrm", model_nrm)
            diam = case.get("diameter", diameter)
            rec = {"method": name, "setting": case["setting"], "index": case["index"],
                   "occlusion": case["occlusion"], "n_scene": len(case["points"]),
                   "n_target": case["n_target"]}
            method = methods[name]
            extra = {"case": case} if "@" in name else {}
            try:
                est, dt = method(m_pts, m_nrm, case["points"], case["viewpoint"],
                                 diameter=diam, seed=args.seed + case["index"], **extra)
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
            last = getattr(method, "last", None)
            rec.update(time_s=dt, pose=np.asarray(est).tolist(), **(last if isinstance(last, dict) else {}))
            if case["gt"] is not None:
                rec.update(evaluate(est, case["gt"], m_pts, diam))
            if name == "graspdens-hierarchical" and case["gt"] is not None:
                hmodel, hest, voxel = method.estimate
                truth = part_visibility_truth(hmodel, case, voxel)
                if truth is not None:
                    rec.update(part_visibility=[p.visibility for p in hest.parts], part_visibility_gt=truth,
                               part_visibility_agree=float(np.mean([(g >= VISIBLE) == p.visible
                                                                    for g, p in zip(truth, hest.parts)])))
            if case["setting"].startswith("real-"):
                rec["inliers"] = inlier_fraction(est, m_pts, case["points"], 1.5 * diam / 40)
                _picture(args.pictures / f"{case['setting']}_{name}.png", case["points"],
                         m_pts @ est[:3, :3].T + est[:3, 3],
                         f"{case['setting']} / {name}: inliers {rec['inliers']:.0%}, {dt:.2f} s")
            records.append(rec)
            occ = "real" if case["occlusion"] is None else f"{case['occlusion']:.2f}"
            add = "—" if "add" not in rec else f"{rec['add'] * 1e3:.1f} mm"
            ok = {True: "OK", False: "--"}.get(rec.get("success"), "")
            print(f"[{name}] {case['setting']} #{case['index']} occ={occ} ADD={add} {ok} {dt:.2f} s",
                  flush=True)

    synthetic = [r for r in records if not r["setting"].startswith("real-")]
    real = [r for r in records if r["setting"].startswith("real-")]
    summary = summarise(synthetic)
    print()
    print_table(summary)
    if real:
        print_real(real)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    meta = {"date": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), "seed": args.seed,
            "scenes_per_setting": args.scenes, "reference_scenes_per_setting": args.reference_scenes,
            "remove_plane": args.remove_plane, "diameter": diameter, "model_points": MODEL_POINTS,
            "scene_generation_s": scene_seconds, "python": platform.python_version(),
            "machine": platform.machine(), "skipped": skipped}
    args.out.write_text(json.dumps({"meta": meta, "summary": summary, "records": records}, indent=1))
    print(f"\nwrote {args.out}")


def _subsample(cases, per_setting):
    """``per_setting`` scenes of each setting, evenly spread over the cached (stratified) ones,
    so that a subset still spans the occlusion range."""
    out = []
    for setting in scenes.SETTINGS:
        mine = sorted((c for c in cases if c["setting"] == setting), key=lambda c: c["index"])
        if per_setting >= len(mine):
            out += mine
            continue
        picks = np.unique(np.round((np.arange(per_setting) + 0.5) * len(mine) / per_setting - 0.5).astype(int))
        out += [mine[i] for i in picks]
    return out


def _without_plane(case, diameter):
    """The case with its dominant plane's points removed (threshold: half the default voxel)."""
    from graspdens import visual

    keep = ~visual.segment_plane(case["points"], visual.default_voxel(diameter) / 2, seed=case["index"])[2]
    return {**case, "points": case["points"][keep]}


def _picture(path, scene_points, posed_model, title):
    from graspdens._overlay import save_overlay

    save_overlay(path, scene_points, posed_model, title)


if __name__ == "__main__":
    main()
