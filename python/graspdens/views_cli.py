"""``graspdens model VIEW... --out model.npz``: learn an object model from unregistered views.

Each VIEW is a point cloud file (``.ply .pcd .xyz …``) of the same object in its own sensor
frame (sensor at the origin), relative poses unknown; the first view fixes the model frame.
The views are aligned and fused by :func:`graspdens.visual.learn_model`; the model (an R³×S²
surface density) is written with ``R3S2Density.save``; each view's pose and fit are printed,
and views that do not fit are reported and left out.
"""
from __future__ import annotations

import argparse
from pathlib import Path


_UNITS = ("m", "cm", "mm")


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("model", help="learn an object model from unregistered point-cloud views",
                              description=__doc__.split("\n\n")[1] if __doc__ else None)
    p.add_argument("views", type=Path, nargs="+", metavar="VIEW", help="point cloud files, one per view")
    p.add_argument("--out", type=Path, required=True, help="write the model (.npz) here")
    p.add_argument("--image", type=Path, help="write a PNG of the fused cloud (grey) and model (red)")
    p.add_argument("--report", type=Path, help="write the view poses and fits as JSON here")
    p.add_argument("--voxel", type=float, help="model voxel in metres (default: first view's diameter / 40)")
    p.add_argument("--units", choices=_UNITS, help="unit of the files (default: metres)")
    p.add_argument("--seed", type=int, default=0)
    # The choices mirror multiview.fusion.REGISTRATIONS / REFINEMENTS (tested), spelled out so
    # that `graspdens --help` does not import scipy.
    p.add_argument("--registration", choices=("global", "incremental"), default="global",
                   help="global: verified hypotheses for every pair of views, then a consensus "
                        "(default; robust on near-symmetric objects); incremental: one view at a "
                        "time against the model grown so far (faster)")
    p.add_argument("--refinement", choices=("simultaneous", "leave-one-out", "none"), default="simultaneous",
                   help="final refinement of the fused poses: simultaneous: one energy over every pair "
                        "of views, all poses at once (default); leave-one-out: each view in turn "
                        "against the others")
    p.add_argument("--no-colour", action="store_true", help="ignore the files' colours")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from . import io, visual
    from .pose_cli import _write_json_atomic

    if args.voxel is not None and not args.voxel > 0:
        raise ValueError(f"--voxel must be > 0 metres, got {args.voxel}")
    clouds = [io.read_point_cloud(path, units=args.units) for path in args.views]
    result = visual.learn_model(clouds, voxel=args.voxel, seed=args.seed, registration=args.registration,
                                refinement=args.refinement, appearance=False if args.no_colour else None)
    path = result.model.save(args.out)
    print(f"{len(result.order)} of {len(clouds)} views fused, voxel {result.voxel * 1e3:.2f} mm, "
          f"{len(result.model)} particles → {path}")
    for f, pose, name in zip(result.fits, result.poses, args.views):
        status = "fused   " if f.accepted else "REJECTED"
        shown = " ".join(f"{v:.5g}" for v in pose) if f.accepted else f.reason
        print(f"  {status} {name.name}: overlap {f.overlap:.2f}  rms {f.rms * 1e3:.2f} mm  "
              f"free-space {f.free_space:.3f}  {shown}")
    if args.report:
        _write_json_atomic(args.report, {
            "model": str(path), "voxel": result.voxel, "order": result.order, "rejected": result.rejected,
            "views": [{"file": str(name), "accepted": f.accepted, "pose": None if not f.accepted else pose.tolist(),
                       "overlap": f.overlap, "rms": f.rms, "free_space": f.free_space,
                       "attempts": f.attempts, "reason": f.reason}
                      for f, pose, name in zip(result.fits, result.poses, args.views)],
        })
        print(f"wrote {args.report}")
    if args.image:
        from ._overlay import save_overlay

        save_overlay(args.image, result.points, result.model.particles[:, :3],
                     f"{len(result.order)} fused views (grey) and the model (red), voxel {result.voxel * 1e3:.1f} mm")
        print(f"wrote {args.image}")
    return 0  # rejected views are a finding (reported above), not a failure


def main(argv: list[str] | None = None) -> int:
    """Run the command alone (before it is registered in ``graspdens.cli``)."""
    ap = argparse.ArgumentParser(prog="graspdens")
    add_parser(ap.add_subparsers(dest="command", required=True))
    args = ap.parse_args(argv)
    return int(args.func(args) or 0)


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
