"""``graspdens learn OBJECT --trials N [--rounds R] [--out DIR] [--seed S] [--workers W]``.

Learns a grasp density by exploration in MuJoCo and writes ``DIR/density.npz`` (hand → object,
``gd.load_density``), ``DIR/summary.json`` (per-round trials, successes, bandwidths) and every
trial (``graspdens.learning.load_trials(DIR)``). Rerunning the same command resumes the run.
Wired into the main command by ``graspdens.cli`` through :func:`add_parser`.
"""
from __future__ import annotations

import argparse
import json
import sys

from .session import (DEFAULT_EVALUATION, DEFAULT_ROUNDS, DEFAULT_TRIALS, ROBOT_APPROACH_TILT, ROBOT_LEARNING_MARGIN,
                      robot_simulator_options)

__all__ = ["add_parser"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser(
        "learn", help="learn to grasp an object by exploration (MuJoCo trials, resumable)",
        description="Rounds of: draw grasps from the current density, run them in MuJoCo, learn "
                    "the importance-weighted density of the successes (thesis Chapter 4).")
    p.add_argument("object", help="goblet, mug, teapot, wine_glass, or a mesh file (m)")
    p.add_argument("--trials", type=int, default=DEFAULT_TRIALS,
                   help=f"learning trials in all (default {DEFAULT_TRIALS})")
    p.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS, help=f"rounds (default {DEFAULT_ROUNDS})")
    p.add_argument("--evaluation", type=int, default=DEFAULT_EVALUATION,
                   help=f"trials drawn from the final density to measure it (default {DEFAULT_EVALUATION})")
    p.add_argument("--out", default=None, help="run directory (default out/learn/OBJECT)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--workers", type=int, default=None, help="trial processes (default: one per core)")
    p.add_argument("--bandwidth", choices=("success", "likelihood"), default="success",
                   help="how bandwidths are chosen from the trials (default: success)")
    p.add_argument("--robot", action="store_true",
                   help="learn for the robot scenario: the object stands on a table (its base plane), "
                        "exploration starts from the tabletop initial density (surface points, approaches "
                        "within the arm's cone, hands clear of the table) and grasps approaching from below "
                        "the horizontal fail unexecuted (docs/robot.md)")
    p.add_argument("--learning-margin", type=float, default=ROBOT_LEARNING_MARGIN, metavar="DEPS",
                   help="with --robot: a trial counts as a success for learning when ε > 0.05 + DEPS, so "
                        "the learned grasps keep ε above the execution threshold under pose error "
                        f"(default {ROBOT_LEARNING_MARGIN}; 0 learns at the threshold itself; docs/robot.md)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run_learn_command)
    return p


def run_learn_command(args) -> int:
    from pathlib import Path

    from .session import learn
    from .store import RunConfigError

    out = Path(args.out) if args.out else Path("out/learn") / Path(args.object).stem
    try:
        robot = dict(simulator_options=robot_simulator_options(args.learning_margin),
                     max_approach_tilt=ROBOT_APPROACH_TILT) if args.robot else {}
        res = learn(args.object, trials=args.trials, rounds=args.rounds, out=out, seed=args.seed,
                    workers=args.workers, evaluation=args.evaluation, bandwidth=args.bandwidth,
                    progress=not args.no_progress, **robot)
    except (ValueError, TypeError, FileNotFoundError, NotADirectoryError, RunConfigError) as exc:
        print(f"graspdens learn: error: {exc}", file=sys.stderr)
        return 2
    s = res.summary()
    print(f"{'round':>5} {'trials':>7} {'successes':>9} {'rate':>7}  σ_t (mm)  σ_r (rad)  proposal")
    for r in res.rounds:
        bw = r.bandwidths
        st = f"{bw.position_bandwidth * 1e3:8.2f}" if bw else "       -"
        sr = f"{bw.orientation_bandwidth:9.4f}" if bw else "        -"
        tag = "evaluation" if r.evaluation else r.proposal
        print(f"{r.round:>5} {r.trials:>7} {r.successes:>9} {r.success_rate:>7.1%}  {st}  {sr}  {tag}")
    if res.density is None:
        print(f"graspdens learn: no trial succeeded in {s['trials']} trials: no density learned "
              f"(try more trials)", file=sys.stderr)
        return 1
    print(json.dumps({"density": str(out / "density.npz"), "summary": str(out / "summary.json"),
                      "learned_success_rate": s["learned_success_rate"]}))
    return 0
