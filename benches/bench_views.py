"""Benchmark of models learned without a mesh (issue 13, SPEC §11): fused views and stereo edges.

**Views.** For the Stanford bunny and the built-in objects, ``--views`` depth views (Kinect
intrinsics, 1 mm range noise, 0.5–0.8 m) from random directions on the sphere are fused by
:func:`graspdens.visual.learn_model` with the relative poses unknown; voxel = mesh diameter / 40.
Reported per object:

* view pose errors (rotation °, translation of the sensor origin in voxels) against the truth,
  the ADI of each view's points (mean closest-point distance, voxels; blind to a turn about a
  symmetry axis), and the rotation, sensor-origin and largest point errors up to the turns
  about the axis each view leaves free (a view of a goblet or of a mug without its handle);
* mean surface error: distance of the fused model's particles to the mesh (voxels), beside the
  same fusion at the true poses (the floor set by noise and voxel averaging);
* coverage: fraction of the mesh surface some view sees that lies within 1 voxel of the model;
* pose benchmark: ``--scenes`` "moderate" cluttered tabletop scenes
  (:func:`graspdens.scenes.make_benchmark_scenes`), success rate (ADD, or ADI for symmetric
  objects, < 0.1 × diameter) with the fused model and with the mesh model.

**Stereo** (``--stereo N``): rendered rectified pairs (:mod:`graspdens.stereo`) of polyhedral
objects with coloured faces on a grey table among clutter; fraction of reconstructed segments
whose two end points lie within 2 mm of a true edge or silhouette of the scene, and the pose
success on the stereo edges, with and without colour.

    python benches/bench_views.py --scenes 10 --out benches/results/views.json
    python benches/bench_views.py --objects bunny --scenes 0 --stereo 0      # views only, bunny
"""
from __future__ import annotations

import argparse
import json
import platform
import sys
import time
from pathlib import Path

import numpy as np
import trimesh

from graspdens import visual
from graspdens.conventions import compose_poses, invert_pose, matrix_from_pose, rotation_distance, transform_points
from graspdens.multiview.evaluate import (coverage, displacement_at_turn, relative_pose_error_up_to_turns,
                                         surface_distances, turn_ambiguity, visible_samples)
from graspdens.multiview.fusion import REFINEMENTS, REGISTRATIONS
from graspdens.multiview.synthetic import mesh_views, relative_poses
from graspdens.pose import estimate_pose

sys.path.insert(0, str(Path(__file__).resolve().parent))
from pose_metrics import evaluate  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / ".." / "shared" / "data"
SYMMETRIC = {"goblet", "wine_glass"}  # surfaces of revolution (the mug has a handle)
OBJECTS = ("bunny", "mug", "teapot", "goblet", "wine_glass")
TURN_STEP_DEG = 0.25  # grid of the free turns each view leaves (evaluate.turn_ambiguity)


def load_mesh(name: str):
    if name == "bunny":
        return trimesh.load(DATA / "scans" / "stanford-bunny.obj", force="mesh")
    from graspdens.grasp.objects import load_object

    return load_object(name).trimesh()


def _mesh_points(pose_cam, pts):
    """Points of a view-0-frame model in the mesh frame (view 0's camera pose maps them)."""
    return transform_points(pose_cam, pts)


def pose_errors(result, views, turns, voxel) -> dict:
    """Per fused view: raw rotation (°) and sensor-origin (voxel) errors, the ADI of its points
    (voxel), and both errors up to the turns the views leave free."""
    from scipy.spatial import cKDTree

    truth = relative_poses(views)
    fused_ok = np.flatnonzero(~np.isnan(result.poses[:, 0]))
    rot = np.degrees(rotation_distance(result.poses[fused_ok, 3:], truth[fused_ok, 3:]))
    trans = np.linalg.norm(result.poses[fused_ok, :3] - truth[fused_ok, :3], axis=1) / voxel
    # ADI of each view's points: blind to turns about a symmetry axis.
    adi = []
    for i in fused_ok:
        pts = views[i].points[:: max(1, len(views[i].points) // 2000)]
        est = transform_points(compose_poses(views[0].camera_pose, result.poses[i]), pts)
        true = transform_points(views[i].camera_pose, pts)
        adi.append(float(cKDTree(true).query(est)[0].mean() / voxel))
    up_to = [relative_pose_error_up_to_turns(result.poses[i], views[i].camera_pose, views[0].camera_pose,
                                             turns[i], turns[0], step_deg=TURN_STEP_DEG) for i in fused_ok]
    # Where the data are: the largest motion of the view's own points at that turn.
    at_points = [displacement_at_turn(result.poses[i], views[i].camera_pose, views[0].camera_pose, u[2],
                                      views[i].points) / voxel for i, u in zip(fused_ok, up_to)]
    return {"rot_err_deg": rot.tolist(), "trans_err_voxels": trans.tolist(), "adi_voxels": adi,
            "rot_err_up_to_turns_deg": [float(np.degrees(u[0])) for u in up_to],
            "trans_err_up_to_turns_voxels": [u[1] / voxel for u in up_to],
            "points_err_up_to_turns_voxels": at_points}


def model_surface_error(mesh, model_mesh, voxel) -> float:
    """Mean distance (voxels) of the fused model's particles, placed in the mesh frame, to the mesh."""
    return float(surface_distances(mesh, model_mesh).mean() / voxel)


def views_case(name: str, n_views: int, n_scenes: int, seed: int, registration: str = "global",
               refinement: str = "simultaneous", baseline: str | None = None) -> dict:
    mesh = load_mesh(name)
    diameter = visual.cloud_diameter(mesh.vertices)
    voxel = visual.default_voxel(diameter)
    views = mesh_views(mesh, n_views, seed=seed)
    t0 = time.perf_counter()
    result = visual.learn_model([v.points for v in views], voxel=voxel, seed=seed, registration=registration,
                                refinement=refinement)
    seconds = time.perf_counter() - t0
    # The same errors up to the turns about the axis each view leaves free (a mug view that sees
    # none of its handle): what the data determine, beside the raw error.
    turns = [turn_ambiguity(mesh, transform_points(v.camera_pose, v.points[:: max(1, len(v.points) // 1500)]),
                            tolerance=0.03 * voxel, clip=voxel, step_deg=TURN_STEP_DEG, seed=seed) for v in views]
    cam0 = views[0].camera_pose
    model_mesh = _mesh_points(cam0, result.model.particles[:, :3])
    err = model_surface_error(mesh, model_mesh, voxel)
    # The floor: the same views fused at their true poses.
    true_pts = np.vstack([transform_points(v.camera_pose, v.points) for v in views])
    true_nrm = np.vstack([visual.estimate_normals(v.points, viewpoint=np.zeros(3)) @ matrix_from_pose(v.camera_pose)[:3, :3].T
                          for v in views])
    true_model = visual.surface_model(true_pts, true_nrm, voxel=voxel, appearance=False)
    floor = float(surface_distances(mesh, true_model.particles[:, :3]).mean() / voxel)
    seen = visible_samples(mesh, [v.camera_pose for v in views], count=20000, seed=seed)
    cov = coverage(seen, model_mesh, voxel)
    record = {"object": name, "views": n_views, "fused": len(result.order), "rejected": result.rejected,
              "voxel": voxel, "seconds": seconds, **pose_errors(result, views, turns, voxel),
              "free_turn_deg": [TURN_STEP_DEG * len(t) for t in turns],
              "surface_error_voxels": err, "surface_error_true_poses_voxels": floor,
              "coverage": cov, "model_particles": len(result.model), "registration": registration,
              "refinement": refinement, "stage_seconds": result.info.get("seconds", {}),
              # Views the assembly's reseat step moved (against the union of the others).
              "reseated": [t["reseated"] for t in result.info.get("assembly", []) if "reseated" in t]}
    if baseline is not None:
        # The same views, registration and seed (so the same poses before the final refinement),
        # refined the baseline's way.
        other = visual.learn_model([v.points for v in views], voxel=voxel, seed=seed, registration=registration,
                                   refinement=baseline)
        record["baseline"] = {"refinement": baseline, **pose_errors(other, views, turns, voxel),
                              "surface_error_voxels": model_surface_error(
                                  mesh, _mesh_points(cam0, other.model.particles[:, :3]), voxel)}
    if n_scenes:
        record.update(pose_benchmark(name, mesh, result, cam0, voxel, diameter, n_scenes, seed))
    return record


def pose_benchmark(name, mesh, result, cam0, voxel, diameter, n_scenes, seed) -> dict:
    from graspdens import scenes

    mesh_model = visual.mesh_surface_model(mesh, voxel=voxel, seed=seed, appearance=False)
    setting = "moderate"
    try:
        made = scenes.make_benchmark_scenes(mesh, "moderate", n_scenes, seed=seed)
    except RuntimeError:
        # Some objects (a mug seen from above shows little of itself) cannot reach the bottom of
        # the moderate occlusion range: fall back to a wider, unstratified range.
        setting = "occlusion 0.45-0.85"
        made = [scenes.make_cluttered_scene(mesh, seed=np.random.SeedSequence([seed, i]),
                                            occlusion_range=(0.45, 0.85)) for i in range(n_scenes)]
    verts = np.asarray(mesh.vertices)
    if len(verts) > 5000:
        verts = verts[np.random.default_rng(0).choice(len(verts), 5000, replace=False)]
    to_mesh = invert_pose(cam0)  # mesh frame -> fused (view 0) frame
    out = {"fused": [], "mesh": []}
    for i, s in enumerate(made):
        scene = visual.scene_model(s.points, voxel=voxel, viewpoint=s.camera_pose[:3])
        gt = matrix_from_pose(s.pose_gt)
        for key, model in (("fused", result.model), ("mesh", mesh_model)):
            est = estimate_pose(model, scene, seed=seed + i, viewpoint=s.camera_pose[:3])
            pose = compose_poses(est.pose, to_mesh) if key == "fused" else est.pose
            out[key].append(evaluate(matrix_from_pose(pose), gt, verts, diameter, symmetric=name in SYMMETRIC))
    return {"pose_success_fused": float(np.mean([r["success"] for r in out["fused"]])),
            "pose_success_mesh": float(np.mean([r["success"] for r in out["mesh"]])),
            "pose_scenes": n_scenes, "pose_setting": setting, "pose_records": out}


def print_views(records) -> None:
    print(f"{'object':<11} {'fused':>5} {'max rot°':>8} {'max t vox':>9} {'up to turns °/vox/pts vox':>25} {'max ADI vox':>11} "
          f"{'surf err':>8} {'(true)':>7} {'cover':>6} {'pose fused':>10} {'pose mesh':>9} {'s':>5}")
    for r in records:
        pf = r.get("pose_success_fused")
        pm = r.get("pose_success_mesh")
        print(f"{r['object']:<11} {r['fused']:>2}/{r['views']:<2} {max(r['rot_err_deg']):>8.2f} "
              f"{max(r['trans_err_voxels']):>9.2f} "
              f"{max(r['rot_err_up_to_turns_deg']):>8.2f}/{max(r['trans_err_up_to_turns_voxels']):.2f}/"
              f"{max(r['points_err_up_to_turns_voxels']):<11.2f} "
              f"{max(r['adi_voxels']):>11.3f} {r['surface_error_voxels']:>8.3f} "
              f"{r['surface_error_true_poses_voxels']:>7.3f} {r['coverage']:>6.3f} "
              f"{'-' if pf is None else f'{pf:.2f}':>10} {'-' if pm is None else f'{pm:.2f}':>9} {r['seconds']:>5.1f}")
        b = r.get("baseline")
        if b:
            print(f"{'  baseline':<11} {b['refinement']:<14} up to turns "
                  f"{max(b['rot_err_up_to_turns_deg']):.2f}°/{max(b['trans_err_up_to_turns_voxels']):.2f}/"
                  f"{max(b['points_err_up_to_turns_voxels']):.2f} vox, surface {b['surface_error_voxels']:.3f} "
                  f"against {r['refinement']} {max(r['rot_err_up_to_turns_deg']):.2f}°/"
                  f"{max(r['trans_err_up_to_turns_voxels']):.2f}/{max(r['points_err_up_to_turns_voxels']):.2f} vox, "
                  f"{r['surface_error_voxels']:.3f}")


def stereo_targets() -> dict:
    """Polyhedral targets with a colour per planar face (edges are what stereo sees of them)."""
    from graspdens.stereo.synthetic import colour_faces

    prism = trimesh.convex.convex_hull(np.array([[0, 0, 0], [0.12, 0, 0], [0.03, 0.07, 0],
                                                 [0, 0, 0.08], [0.12, 0, 0.08], [0.03, 0.07, 0.08]]))
    wedge = trimesh.convex.convex_hull(np.array([[0, 0, 0], [0.11, 0, 0], [0.11, 0.08, 0], [0, 0.08, 0],
                                                 [0.02, 0.01, 0.07], [0.07, 0.01, 0.07], [0.07, 0.06, 0.07],
                                                 [0.02, 0.06, 0.07]]))
    return {"box": colour_faces(trimesh.creation.box(extents=[0.12, 0.08, 0.05])),
            "prism": colour_faces(prism), "frustum": colour_faces(wedge)}


def stereo_benchmark(n_scenes: int, seed: int, tolerance: float = 0.002) -> dict:
    """Per target: segment accuracy against the scene's true edges, and pose success with the
    one-sided colour edge model, and colour-blind, on ``n_scenes`` tabletop scenes."""
    from graspdens.stereo import one_sided, pair_edges, render_stereo_pair
    from graspdens.stereo.synthetic import distance_to_segments, tabletop_scene, true_edges

    out = {}
    for name, mesh in stereo_targets().items():
        diameter = visual.cloud_diameter(mesh.vertices)
        spacing = visual.default_voxel(diameter)
        coloured = one_sided(visual.edge_model(mesh, spacing=spacing))
        blind = coloured.with_appearance(None)
        verts = np.asarray(mesh.vertices)
        recs = []
        for i in range(n_scenes):
            objects, pose_t, rig = tabletop_scene(mesh, seed=seed * 1000 + i)
            t0 = time.perf_counter()
            pair = render_stereo_pair(objects, rig, ambient=1.0, background=(0.9, 0.9, 0.9))
            t_render = time.perf_counter() - t0
            t0 = time.perf_counter()
            segs = pair_edges(pair)
            t_edges = time.perf_counter() - t0
            cam = matrix_from_pose(rig.pose)
            world = segs.transformed(cam)
            truth = true_edges(objects, cam[:3, 3])
            d = distance_to_segments(world.segments.reshape(-1, 3), truth).reshape(-1, 2).max(axis=1)
            scene = one_sided(visual.segment_model(segs.segments, spacing=spacing, appearance=segs.colours))
            gt = np.linalg.inv(cam) @ matrix_from_pose(pose_t)  # target -> left camera
            rec = {"segments": len(segs), "near_edge": float(np.mean(d < tolerance)),
                   "render_seconds": t_render, "edge_seconds": t_edges}
            for key, model, sc, method in (("colour", coloured, scene, "fast"),
                                           ("colour_reference", coloured, scene, "reference"),
                                           ("blind", blind, scene.with_appearance(None), "fast")):
                t0 = time.perf_counter()
                est = estimate_pose(model, sc, seed=seed + i, method=method)
                rec[key] = evaluate(matrix_from_pose(est.pose), gt, verts, diameter) | {
                    "seconds": time.perf_counter() - t0}
            recs.append(rec)
        out[name] = {"scenes": recs,
                     "near_edge": float(np.mean([r["near_edge"] for r in recs])),
                     "segments": float(np.mean([r["segments"] for r in recs])),
                     "success_colour": float(np.mean([r["colour"]["success"] for r in recs])),
                     "success_colour_reference": float(np.mean([r["colour_reference"]["success"] for r in recs])),
                     "success_blind": float(np.mean([r["blind"]["success"] for r in recs]))}
    return out


def print_stereo(summary: dict) -> None:
    print(f"{'target':<9} {'segments':>8} {'≤ 2 mm':>7} {'fast colour':>11} {'reference colour':>16} "
          f"{'fast blind':>10}")
    for name, r in summary.items():
        print(f"{name:<9} {r['segments']:>8.0f} {r['near_edge']:>7.3f} {r['success_colour']:>11.2f} "
              f"{r['success_colour_reference']:>16.2f} {r['success_blind']:>10.2f}")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--objects", nargs="+", default=list(OBJECTS), choices=OBJECTS)
    ap.add_argument("--views", type=int, default=8)
    ap.add_argument("--registration", choices=REGISTRATIONS, default="global",
                    help="learn_model's registration of the views (default: global)")
    ap.add_argument("--refinement", choices=REFINEMENTS, default="simultaneous",
                    help="learn_model's final refinement (default: simultaneous)")
    ap.add_argument("--baseline", choices=REFINEMENTS,
                    help="fuse the views a second time with this refinement and report its pose errors beside")
    ap.add_argument("--scenes", type=int, default=10, help="pose-benchmark scenes per object (0: none)")
    ap.add_argument("--stereo", type=int, default=10, help="stereo scenes (0: none)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path)
    args = ap.parse_args(argv)
    records = []
    for name in args.objects:
        records.append(views_case(name, args.views, args.scenes, args.seed, args.registration,
                                  args.refinement, args.baseline))
        print_views(records[-1:])
    print()
    print_views(records)
    payload = {"views": records, "machine": platform.platform(), "args": vars(args) | {"out": str(args.out)}}
    if args.stereo:
        payload["stereo"] = stereo_benchmark(args.stereo, args.seed)
        print_stereo(payload["stereo"])
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(payload, indent=1, default=float))
        print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
