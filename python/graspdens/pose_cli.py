"""``graspdens pose MODEL SCENE``: estimate an object's pose in a scan from files.

MODEL is a mesh (``.obj .stl .off .glb``, or a ``.ply`` with faces) or a point cloud
(``.ply .pcd .xyz …``); SCENE a point cloud. Both become surface visual models with one voxel
size (default: model diameter / 40, see :mod:`graspdens.visual`), and :func:`graspdens.pose.
estimate_pose` aligns them. Output: the pose on stdout, optionally a JSON file (written
atomically) and a PNG overlay.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

_MESH_SUFFIXES = {".obj", ".stl", ".off", ".glb", ".gltf"}
_UNITS = ("m", "cm", "mm")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("pose", help="estimate the pose of a model (mesh or cloud) in a scene cloud",
                              description=__doc__.split("\n\n")[1] if __doc__ else None)
    p.add_argument("model", type=Path, help="model mesh or point cloud")
    p.add_argument("scene", type=Path, help="scene point cloud")
    p.add_argument("--out", type=Path, help="write the estimate as JSON here")
    p.add_argument("--image", type=Path, help="write a PNG overlay (scene grey, model red) here")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--method", choices=("fast", "thorough", "reference"), default="fast")
    p.add_argument("--chains", type=int, default=8)
    p.add_argument("--units", choices=_UNITS, help="unit of both files (default: metres, with a warning "
                   "for clouds wider than 10 m)")
    p.add_argument("--model-units", choices=_UNITS, help="unit of the model file (overrides --units)")
    p.add_argument("--scene-units", choices=_UNITS, help="unit of the scene file (overrides --units)")
    p.add_argument("--voxel", type=float, help="voxel size in metres (default: model diameter / 40)")
    p.add_argument("--viewpoint", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="sensor position in the scene frame, metres (orients scene normals)")
    p.add_argument("--remove-plane", action="store_true",
                   help="drop the scene's dominant plane (a table) before matching")
    p.add_argument("--no-colour", action="store_true",
                   help="ignore the files' colours (by default they count when model and scene both have them)")
    p.set_defaults(func=run)


def _load_model(path: Path, units: str | None):
    """(visual-model builder input, kind) — a trimesh mesh or a PointCloud."""
    from . import io

    if path.suffix.lower() in _MESH_SUFFIXES:
        return io.read_mesh(path, units=units or "m"), "mesh"
    if path.suffix.lower() == ".ply":
        try:
            return io.read_mesh(path, units=units or "m"), "mesh"
        except ValueError as e:
            if "no triangles" not in str(e):
                raise
    return io.read_point_cloud(path, units=units), "cloud"


def _write_json_atomic(path: Path, payload: dict) -> None:
    from ._atomic import atomic_write_text

    atomic_write_text(path, json.dumps(payload, indent=1) + "\n")


def run(args: argparse.Namespace) -> int:
    from . import __version__, io, visual
    from .conventions import transform_points
    from .pose import estimate_pose

    if args.voxel is not None and not args.voxel > 0:
        raise ValueError(f"--voxel must be > 0 metres, got {args.voxel}")
    t0 = time.perf_counter()
    obj, kind = _load_model(args.model, args.model_units or args.units)
    colour = False if args.no_colour else None  # None: the inputs' colours where they have them
    scene_cloud = io.read_point_cloud(args.scene, units=args.scene_units or args.units)
    if kind == "mesh":
        diameter = visual.cloud_diameter(obj.vertices)
        voxel = args.voxel or visual.default_voxel(diameter)
        model = visual.mesh_surface_model(obj, voxel=voxel, seed=args.seed, appearance=colour)
    else:
        diameter = visual.cloud_diameter(obj.points)
        voxel = args.voxel or visual.default_voxel(diameter)
        model = visual.surface_model(obj, voxel=voxel, appearance=colour)
    scene = visual.scene_model(scene_cloud, voxel=voxel, viewpoint=args.viewpoint,
                               remove_plane=args.remove_plane, appearance=colour)
    colour_used = model.appearance is not None and scene.appearance is not None
    t_models = time.perf_counter() - t0
    # With a sensor position the search can also use free-space evidence (where the core has it).
    from . import pose as pose_api

    extra = {"viewpoint": list(args.viewpoint)} if args.viewpoint and "viewpoint" in pose_api._OVERRIDES else {}
    est = estimate_pose(model, scene, chains=args.chains, seed=args.seed, method=args.method, **extra)

    pose = [float(v) for v in est.pose]
    print("pose  x y z qw qx qy qz (model → scene, metres):", " ".join(f"{v:.6g}" for v in pose))
    verified = None if np.isnan(est.verification) else est.verification
    shown = "" if verified is None else f"   verification {verified:.3g}"
    print(f"score {est.score:.6g}{shown}   search {est.seconds:.2f} s   models {t_models:.2f} s   "
          f"({len(model)} model / {len(scene)} scene particles, voxel {voxel * 1e3:.2f} mm)")
    if args.out:
        _write_json_atomic(args.out, {
            "pose": pose, "matrix": est.matrix.tolist(), "score": est.score, "verification": verified,
            "chain_scores": est.chain_scores.tolist(),
            "chain_verification": None if verified is None else est.chain_verification.tolist(),
            "seconds": est.seconds,
            "model_seconds": t_models, "graspdens": __version__,
            "settings": {"model": str(args.model), "scene": str(args.scene), "method": args.method,
                         "seed": args.seed, "chains": args.chains, "voxel": voxel,
                         "model_diameter": diameter, "model_particles": len(model),
                         "scene_particles": len(scene),
                         "position_bandwidth": model.position_bandwidth,
                         "orientation_bandwidth": model.orientation_bandwidth,
                         "model_units": args.model_units or args.units or "m",
                         "scene_units": scene_cloud.source_units,
                         "viewpoint": args.viewpoint, "remove_plane": args.remove_plane,
                         "colour": colour_used,
                         **est.settings},
        })
        print(f"wrote {args.out}")
    if args.image:
        from ._overlay import save_overlay

        moved = transform_points(np.asarray(est.pose), model.particles[:, :3])
        save_overlay(args.image, scene_cloud.points, moved,
                     f"{args.model.name} in {args.scene.name}: score {est.score:.3g}, {est.seconds:.2f} s")
        print(f"wrote {args.image}")
    return 0
