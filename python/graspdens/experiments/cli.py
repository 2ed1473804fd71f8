"""``graspdens experiment generalization --out DIR [--trials N] [--rounds R] [--parts P] [--seed S]
[--workers W]``: the thesis' Section 5.4.2 experiment (resumable: rerun the same command).

Wired into the main command by ``graspdens.cli`` through :func:`add_parser`.
"""
from __future__ import annotations

import argparse
import json
import sys

from .generalization import (DEFAULT_EVALUATION, DEFAULT_OBJECTS, DEFAULT_PARTS, DEFAULT_ROUNDS, DEFAULT_TRIALS,
                             EXECUTION_SCALE, SELECTIONS, TRANSFERS)

__all__ = ["add_parser"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    p = subparsers.add_parser("experiment", help="the thesis' experiments, one command each (resumable)",
                              description="Reproduce an experiment of the thesis into a run directory.")
    sub = p.add_subparsers(dest="experiment", required=True)
    g = sub.add_parser(
        "generalization", help="Chapter 5: grasp densities of novel objects from parts of known ones",
        description="Section 5.4.2 (i-vi): vision-based initial densities and exploration of the objects, "
                    "leave-one-out part selection (by generality, or --selection), generalisation-based initial densities "
                    "and exploration from them. Writes DIR/results.json, DIR/report.md, DIR/figures/ and "
                    "every stage's outputs; rerun the same command to resume.")
    g.add_argument("--out", required=True, help="run directory")
    g.add_argument("--trials", type=int, default=DEFAULT_TRIALS,
                   help=f"trials of each exploration (default {DEFAULT_TRIALS})")
    g.add_argument("--rounds", type=int, default=DEFAULT_ROUNDS,
                   help=f"rounds of each exploration; round 0 (trials/rounds) is the compared one "
                        f"(default {DEFAULT_ROUNDS})")
    g.add_argument("--evaluation", type=int, default=DEFAULT_EVALUATION,
                   help=f"trials drawn from each learned density (default {DEFAULT_EVALUATION})")
    g.add_argument("--parts", type=int, default=DEFAULT_PARTS,
                   help=f"candidate parts per leave-one-out library (default {DEFAULT_PARTS}; thesis 100)")
    g.add_argument("--objects", nargs="+", default=list(DEFAULT_OBJECTS),
                   help=f"at least 3 objects (default: {' '.join(DEFAULT_OBJECTS)})")
    g.add_argument("--snap", action="store_true",
                   help="settle the transferred grasps on the novel object's surface (beyond the thesis)")
    g.add_argument("--transfer", choices=TRANSFERS, default="refined",
                   help="stage v: 'thesis' = Eq. 5.4 as written; 'refined' (default, beyond the thesis) = "
                        "upright ICP refinement of the alignment, fine-kernel weights, grasps settled along "
                        "their approach")
    g.add_argument("--selection", choices=SELECTIONS, default="rehearsed",
                   help="stage iv's criterion: 'rehearsed' (default, beyond the thesis: the success of the part's "
                        "transferred grasps simulated on a body rebuilt from the novel object's visual model); "
                        "'covered' (the part's visual coverage of the novel object at its refined poses x "
                        "sqrt(its visual points)); 'fit' (the coverage alone); 'generality' (Eq. 5.6, the thesis'); "
                        "'refined' (Eq. 5.6 on the executed transfer), 'trials' (the executed transfer's success "
                        "simulated on the library objects), 'trials_fit' (trials x fit)")
    g.add_argument("--selection-trials", type=int, default=100,
                   help="simulated trials per part for --selection rehearsed (on the visual body) and per part "
                        "and library object for trials/trials_fit (default 100)")
    g.add_argument("--k", type=int, default=1, help="parts mixed in Eq. 5.7 (default 1)")
    g.add_argument("--execution-scale", type=float, default=EXECUTION_SCALE,
                   help=f"kernels of the generalisation-based density = the selected part's source kernels x this, "
                        f"in (0, 1] (default {EXECUTION_SCALE}; 1 = as learned; a run made before the option used 1)")
    g.add_argument("--seed", type=int, default=0)
    g.add_argument("--workers", type=int, default=None, help="trial processes (default: one per core)")
    g.add_argument("--no-progress", action="store_true", help="no progress output")
    g.set_defaults(func=run_generalization_command)
    return p


def run_generalization_command(args) -> int:
    from ..learning.store import RunConfigError
    from ..learning.selection import selection_value
    from .generalization import run_generalization

    try:
        res = run_generalization(args.out, trials=args.trials, rounds=args.rounds, evaluation=args.evaluation,
                                 parts=args.parts, objects=tuple(args.objects), seed=args.seed, snap=args.snap,
                                 transfer=args.transfer, selection=args.selection,
                                 selection_trials=args.selection_trials, k=args.k,
                                 execution_scale=args.execution_scale,
                                 workers=args.workers, progress=not args.no_progress)
    except (ValueError, TypeError, FileNotFoundError, NotADirectoryError, RunConfigError, RuntimeError) as exc:
        print(f"graspdens experiment generalization: error: {exc}", file=sys.stderr)
        return 2
    print(f"{'object':<12} {'vision':>16} {'generalisation':>16} {'ratio':>6}  part")
    for name, o in res.results["objects"].items():
        v, g, p = o["vision"], o["generalization"], o["part"]
        ratio = f"{g['rate'] / v['rate']:.1f}" if v["rate"] > 0 else "inf"
        print(f"{name:<12} {v['successes']:>6}/{v['trials']:<6} {v['rate']:>6.1%}"
              f" {g['successes']:>6}/{g['trials']:<6} {g['rate']:>6.1%} {ratio:>6}  "
              f"{p['source']}, r = {1e3 * p['radius']:.0f} mm, m = {p['generality']:.3f}"
              f"{'' if o['selection']['criterion'] == 'generality' else ', ' + o['selection']['criterion'] + ' = ' + format(selection_value(p, o['selection']['criterion']), '.3f')}")
    print(json.dumps({"results": str(res.out / "results.json"), "report": str(res.out / "report.md"),
                      "seconds": res.results["seconds"]}))
    return 0
