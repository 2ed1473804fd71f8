"""``graspdens grasp`` and ``graspdens scene``: grasp an object seen in a scan (SPEC §10).

    graspdens scene mug --out scan.ply --seed 0          # a dropped mug among clutter
    graspdens grasp mug --density learned.npz --scene scan.ply --out result.json --image grasp.png

``grasp`` estimates the object's pose in the scan (world frame, metres), aligns the grasp
density with it, rejects the grasps the arm cannot execute (:mod:`graspdens.learning.reach`)
and reports the most likely achievable one. The table top is the plane ``z = 0`` unless
``--table auto`` fits the scan's dominant plane. Wired into the main command by
``graspdens.cli`` through :func:`add_parser`.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

__all__ = ["add_parser", "run_grasp_command", "run_scene_command", "table_from_plane"]


def add_parser(subparsers) -> None:
    """Register the ``grasp`` and ``scene`` subcommands on an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "grasp", help="choose the most likely achievable grasp of an object in a scan",
        description="Estimate the object's pose in SCAN, align the grasp density, reject grasps "
                    "the arm cannot execute, write the best one (SPEC §10).")
    p.add_argument("object", help="goblet, mug, teapot, wine_glass, or a mesh file (m)")
    p.add_argument("--density", type=Path, required=True, help="grasp density (.npz, object frame)")
    p.add_argument("--scene", type=Path, required=True,
                   help="scan: point cloud in the world frame (.ply .pcd .xyz, metres)")
    p.add_argument("--out", type=Path, required=True, help="result JSON")
    p.add_argument("--image", type=Path, help="write a picture of scan, estimate and grasp (PNG)")
    p.add_argument("--table", choices=("z0", "auto"), default="z0",
                   help="table top: the plane z = 0 (default) or fitted to the scan (auto)")
    p.add_argument("--viewpoint", type=float, nargs=3, metavar=("X", "Y", "Z"),
                   help="sensor position (world frame, m), orients the scan's normals")
    p.add_argument("--candidates", type=int, default=1000, help="grasps drawn (default 1000)")
    p.add_argument("--chains", type=int, default=8, help="pose-search chains (default 8)")
    p.add_argument("--choice-uncertainty", type=float, nargs=2, metavar=("METRES", "RADIANS"),
                   default=None,
                   help="pose-error kernel of the choice: the grasp maximises the density smoothed by "
                        "it (default 0.003 0.04; 0 0 = the density's own maximum; docs/robot.md)")
    p.add_argument("--rehearse", type=int, default=None, metavar="K",
                   help="simulate the K best feasible grasps on the believed scene under small planar "
                        "pose errors and execute the most robust (default 8; 0 = no rehearsal; "
                        "docs/robot.md)")
    p.add_argument("--prior", choices=("upright", "plane", "none"), default="upright",
                   help="support prior of the pose estimate: the object stands on its base on the "
                        "table (upright, default, as `graspdens scene` drops it), rests on the "
                        "table in any pose (plane), or none (docs/robot.md)")
    p.add_argument("--seed", type=int, default=0)
    p.set_defaults(func=run_grasp_command)

    s = subparsers.add_parser(
        "scene", help="drop an object on a table and write a scan of it (try `graspdens grasp`)",
        description="Drop the object onto the table (MuJoCo dynamics), scan it among clutter with "
                    "a simulated depth camera, write the world-frame points.")
    s.add_argument("object", help="goblet, mug, teapot, wine_glass, or a mesh file (m)")
    s.add_argument("--out", type=Path, required=True, help="scan file (.ply or .pcd)")
    s.add_argument("--truth", type=Path, help="also write the true pose and camera as JSON")
    s.add_argument("--seed", type=int, default=0)
    s.set_defaults(func=run_scene_command)


def _fail(command: str, message) -> int:
    print(f"graspdens {command}: error: {message}", file=sys.stderr)
    return 2


def table_from_plane(normal, offset: float) -> np.ndarray:
    """Table frame → world ``(7,)`` of the plane ``n·p = d``: +z along ``n`` turned upwards
    (``n_z ≥ 0``), origin at the plane point nearest the world origin."""
    from .._mesh_geometry import rotation_between
    from ..conventions import quat_from_matrix

    n = np.asarray(normal, dtype=np.float64)
    d = float(offset)
    if n[2] < 0:
        n, d = -n, -d
    r = rotation_between(np.array([0.0, 0.0, 1.0]), n)
    return np.concatenate([n * d, quat_from_matrix(r)])


def run_grasp_command(args) -> int:
    try:
        return _grasp(args)
    except (ValueError, TypeError, FileNotFoundError, IsADirectoryError) as exc:
        return _fail("grasp", exc)


def _grasp(args) -> int:
    from .. import visual
    from ..conventions import IDENTITY_POSE, compose_poses, invert_pose
    from ..density import SE3Density, load_density
    from ..io import read_point_cloud
    from .robot import RobotScenario

    for name, path in (("--density", args.density), ("--scene", args.scene)):
        if not path.is_file():
            raise FileNotFoundError(f"{name} {path}: no such file")
    density = load_density(args.density)
    if not isinstance(density, SE3Density):
        raise ValueError(f"--density {args.density}: holds an {type(density).__name__}, "
                         "expected a grasp density (SE3Density over hand poses)")
    cloud = read_point_cloud(args.scene)
    points = np.asarray(cloud.points, dtype=np.float64)
    if len(points) < 100:
        raise ValueError(f"--scene {args.scene}: {len(points)} points, too few to find an object")
    if args.chains < 1 or args.chains > 256:
        raise ValueError(f"--chains must be within [1, 256], got {args.chains}")
    from .robot import CHOICE_UNCERTAINTY, REHEARSE
    uncertainty = CHOICE_UNCERTAINTY if args.choice_uncertainty is None else tuple(args.choice_uncertainty)
    robot = RobotScenario(args.object, candidates=args.candidates, chains=args.chains, pose_prior=args.prior,
                          choice_uncertainty=uncertainty,
                          rehearse=REHEARSE if args.rehearse is None else args.rehearse)
    table = IDENTITY_POSE
    if args.table == "auto":
        n, d, _ = visual.segment_plane(points, 2 * robot.voxel, seed=args.seed)
        table = table_from_plane(n, d)
    est = robot.estimate_pose(points, seed=args.seed, viewpoint=args.viewpoint, table_world=table)
    choice = robot.choose(density, est.pose, seed=args.seed, table_world=table)
    rejections = dict(choice.rejections)
    if not choice.found:
        raise ValueError(f"no feasible grasp among {choice.candidates} candidates "
                         f"(rejected: {rejections}); try more --candidates or a density with "
                         "grasps from above")
    g_obj = compose_poses(invert_pose(est.pose), choice.grasp_world)
    out = {
        "object": robot.object.name,
        "object_pose": est.pose.tolist(),
        "grasp_pose": choice.grasp_world.tolist(),
        "grasp_pose_object": g_obj.tolist(),
        "log_density": choice.log_density,
        "candidates": choice.candidates,
        "feasible": choice.feasible,
        "rejections": rejections,
        "choice_uncertainty": list(robot.choice_uncertainty) if robot.choice_uncertainty else None,
        "rehearsal": None if choice.rehearsal is None else {
            "candidates": len(choice.rehearsal.successes), "draws": choice.rehearsal.draws,
            "error": list(robot.rehearsal_error), "successes": choice.rehearsal.successes.tolist(),
            "chosen": choice.rehearsal.chosen},
        "table_pose": np.asarray(table).tolist(),
        "pose_score": est.search.score,
        "pose_verification": est.verification,
        "pose_prior": est.prior,
        "pose_seconds": est.search.seconds,
        "reach": {"max_tilt_rad": robot.reach.max_tilt, "base": list(robot.reach.base),
                  "min_reach": robot.reach.min_reach, "max_reach": robot.reach.max_reach},
        "conventions": "poses [x y z qw qx qy qz], metres; object_pose object->world, "
                       "grasp_pose hand->world, grasp_pose_object hand->object",
        "seed": args.seed,
    }
    if args.image:
        from .figures import draw_grasp_scene

        draw_grasp_scene(args.image, points, robot, est.pose, choice.grasp_world)
        out["image"] = str(args.image)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(out, indent=1))
    print(f"{robot.object.name}: grasp at {np.round(choice.grasp_world[:3], 4).tolist()} m "
          f"(log density {choice.log_density:.3f}), {choice.feasible}/{choice.candidates} feasible; "
          f"rejected {rejections} -> {args.out}")
    return 0


def run_scene_command(args) -> int:
    try:
        from ..io import write_pcd, write_ply
        from .robot import RobotScenario

        suffix = args.out.suffix.lower()
        if suffix not in (".ply", ".pcd"):
            raise ValueError(f"--out {args.out}: write .ply or .pcd")
        if args.seed < 0:
            raise ValueError(f"--seed must be >= 0, got {args.seed}")
        robot = RobotScenario(args.object)
        drop = robot.drop(args.seed)
        scene = robot.scan(drop, args.seed)
        args.out.parent.mkdir(parents=True, exist_ok=True)
        (write_ply if suffix == ".ply" else write_pcd)(args.out, scene.points)
        truth = {"object": robot.object.name, "object_pose": drop.pose.tolist(),
                 "camera_pose": scene.camera_pose.tolist(), "occlusion": scene.occlusion,
                 "points": len(scene), "seed": args.seed}
        if args.truth:
            args.truth.write_text(json.dumps(truth, indent=1))
    except (ValueError, TypeError, FileNotFoundError, RuntimeError) as exc:
        return _fail("scene", exc)
    print(f"{robot.object.name}: {len(scene)} points -> {args.out}; true pose "
          f"{np.round(drop.pose, 4).tolist()}, camera at {np.round(scene.camera_pose[:3], 3).tolist()}")
    return 0


def main(argv=None) -> int:
    """Standalone entry (``python -m graspdens.learning.grasp_cli grasp ...``)."""
    parser = argparse.ArgumentParser(prog="graspdens")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
