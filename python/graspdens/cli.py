"""The ``graspdens`` command."""
from __future__ import annotations

import argparse
import importlib
import sys


def _demo(args: argparse.Namespace) -> int:
    from .demo import run

    run(args.out, trials=args.trials, rounds=args.rounds, evaluation=args.evaluation, drops=args.drops,
        workers=args.workers, seed=args.seed)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="graspdens", description="Learning to grasp from experience (Detry 2010).")
    sub = ap.add_subparsers(dest="command", required=True)
    demo = sub.add_parser("demo", help="run the quick-start demo (figure + summary)")
    demo.add_argument("--out", default="out/demo", help="output directory (default: out/demo)")
    demo.add_argument("--trials", type=int, default=10_000, help="learning trials (default 10000)")
    demo.add_argument("--rounds", type=int, default=5, help="learning rounds (default 5)")
    demo.add_argument("--evaluation", type=int, default=1000,
                      help="trials drawn from the learned density to measure it (default 1000)")
    demo.add_argument("--drops", type=int, default=6,
                      help="robot-scenario drops, each grasped with the estimated and the true pose (default 6)")
    demo.add_argument("--workers", type=int, default=None, help="trial processes (default: one per core)")
    demo.add_argument("--seed", type=int, default=0)
    demo.set_defaults(func=_demo)
    # Subcommands contributed by subpackages, each registering itself through add_parser().
    for module in ("graspdens.grasp.cli", "graspdens.pose_cli", "graspdens.learning.cli",
                   "graspdens.learning.grasp_cli", "graspdens.experiments.cli", "graspdens.views_cli"):
        try:
            mod = importlib.import_module(module)
        except ModuleNotFoundError as e:
            if e.name and module.startswith(e.name):
                continue
            raise
        mod.add_parser(sub)
    return ap


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"graspdens {args.command}: error: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
