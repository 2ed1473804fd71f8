"""``graspdens trial``: run one grasp trial, print the outcome, optionally save a picture.

    graspdens trial mug --pose "0 -0.09 0.05 0.7071068 -0.7071068 0 0" --image out.png

Wired into the main command by ``graspdens.cli`` through :func:`add_parser`.
"""

from __future__ import annotations

import argparse
import json
import sys

__all__ = ["add_parser", "run_trial_command"]


def _pose(text: str):
    parts = text.replace(",", " ").split()
    if len(parts) != 7:
        raise argparse.ArgumentTypeError(
            f"--pose needs 7 numbers 'x y z qw qx qy qz' (m, unit quaternion), got {len(parts)}")
    try:
        return [float(p) for p in parts]
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"--pose: {exc}") from exc


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``trial`` subcommand on an argparse ``subparsers`` object."""
    p = subparsers.add_parser(
        "trial", help="run one simulated grasp trial (Barrett hand, MuJoCo)",
        description="Run the thesis' simulated grasp trial (SPEC §6) and report ε.")
    p.add_argument("object", help="goblet, mug, teapot, wine_glass, or a mesh file (OBJ/STL/PLY, m)")
    p.add_argument("--pose", type=_pose, required=True,
                   help='grasp pose, hand frame -> object frame: "x y z qw qx qy qz" (m)')
    p.add_argument("--spread", type=float, default=0.0, help="finger 1-2 spread (rad, default 0)")
    p.add_argument("--image", metavar="PNG", help="write a picture of the final grasp")
    p.add_argument("--backend", choices=("auto", "mujoco", "matplotlib"), default="auto",
                   help="picture renderer (default: MuJoCo offscreen, else matplotlib)")
    p.add_argument("--json", action="store_true", help="print the result as JSON")
    p.set_defaults(func=run_trial_command)
    return p


def run_trial_command(args) -> int:
    # (graspdens.grasp chooses MUJOCO_GL=egl on headless Linux before MuJoCo is imported.)
    from .render import render_trial
    from .simulator import GraspSimulator

    try:
        sim = GraspSimulator(args.object, spread=args.spread)
        r = sim.trial(args.pose)
    except (ValueError, TypeError, FileNotFoundError) as exc:
        print(f"graspdens trial: error: {exc}", file=sys.stderr)
        return 2
    out = {
        "object": sim.object.name, "success": r.success, "epsilon": r.epsilon,
        "reason": r.reason, "approach_m": r.approach,
        "joints_rad": dict(zip(("spread", "f1_prox", "f1_dist", "f2_prox", "f2_dist",
                                "f3_prox", "f3_dist"), map(float, r.joints))),
        "contacts": [{"link": name, "position_m": p.tolist(), "normal": n.tolist()}
                     for name, p, n in zip(r.contacts.link_names, r.contacts.positions,
                                           r.contacts.normals)],
    }
    if args.image:
        try:
            out["image"] = args.image
            out["renderer"] = render_trial(sim, r, args.image, backend=args.backend)
        except (FileNotFoundError, RuntimeError) as exc:
            print(f"graspdens trial: cannot write image: {exc}", file=sys.stderr)
            return 2
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{out['object']}: {r.reason}  epsilon={r.epsilon:.4f}  contacts={len(r.contacts)} "
              f"({', '.join(sorted(set(r.contacts.link_names))) or '-'})  approach={r.approach * 1e3:.2f} mm")
        if args.image:
            print(f"image: {args.image} ({out['renderer']})")
    return 0


def main(argv=None) -> int:
    """Standalone entry (``python -m graspdens.grasp.cli trial ...``)."""
    parser = argparse.ArgumentParser(prog="graspdens")
    add_parser(parser.add_subparsers(dest="command", required=True))
    args = parser.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
