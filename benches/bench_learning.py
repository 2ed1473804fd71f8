"""Learning by exploration, per object: initial vs learned success at known pose, the robot
scenario with the learned density (estimated pose and true pose), trials per second, wall time.

    python benches/bench_learning.py [--objects mug goblet teapot wine_glass] [--trials 10000]
        [--rounds 5] [--evaluation 2000] [--drops 100] [--table-trials 15000] [--workers 2]
        [--out out/bench/learning] [--json out/bench/learning.json]

Two densities per object: learned in free space (the known-pose columns), and — for the robot
scenario, with ``--drops`` — learned standing on the table from the tabletop initial density
(``graspdens learn --robot``, ``--table-trials`` trials, learning successes ε > 0.05 + the
margin ``ROBOT_LEARNING_MARGIN``; docs/robot.md): a density learned without the table holds
almost no grasp the arm can execute with the table there.
Each run directory (``OUT/<object>``, ``OUT/<object>_table``) is resumable: a second call
reuses its trials.
One table, printed and written as JSON. The thesis' robot reached about 60 % after learning.
"""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


SYMMETRIC = ("goblet", "wine_glass")


def axis_error(a, b) -> float:
    """Angle (rad) between the +z axes of poses ``a`` and ``b``."""
    from graspdens.conventions import matrix_from_quat

    za, zb = matrix_from_quat(a[3:])[:, 2], matrix_from_quat(b[3:])[:, 2]
    return float(np.arccos(np.clip(za @ zb, -1.0, 1.0)))


def robot_rates(obj: str, density, drops: int, seed: int) -> dict:
    from graspdens.learning import RobotScenario

    robot = RobotScenario(obj)
    out = {}
    for given, key in ((False, "estimated"), (True, "true_pose")):
        t0 = time.perf_counter()
        a = [robot.attempt(density, seed + k, pose_given=given) for k in range(drops)]
        out[key] = {"drops": drops, "successes": int(sum(x.success for x in a)),
                    "success_rate": float(np.mean([x.success for x in a])),
                    "seconds_per_attempt": (time.perf_counter() - t0) / drops,
                    "reasons": {r: sum(x.reason == r for x in a) for r in sorted({x.reason for x in a})}}
        if not given:
            # Objects of revolution: their yaw is unobservable and irrelevant, compare the axes.
            rot = [axis_error(x.object_pose, x.true_pose) if obj in SYMMETRIC else x.pose_error[1] for x in a]
            out[key]["pose_within_1cm_15deg"] = float(np.mean(
                [(x.pose_error[0] < 0.01) and (r < np.radians(15)) for x, r in zip(a, rot)]))
    return out


def _load(run_dir: Path):
    import graspdens as gd

    path = run_dir / "density.npz"
    return gd.load_density(path) if path.is_file() else None


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--objects", nargs="+", default=["mug", "goblet", "teapot", "wine_glass"])
    ap.add_argument("--trials", type=int, default=10_000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--evaluation", type=int, default=2000)
    ap.add_argument("--drops", type=int, default=100, help="robot-scenario drops per object (0: skip)")
    ap.add_argument("--table-trials", type=int, default=15_000,
                    help="trials of the density learned on the table for the robot scenario")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/bench/learning")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from graspdens.learning import ROBOT_APPROACH_TILT, learn
    from graspdens.learning.session import robot_simulator_options

    rows = []
    for obj in args.objects:
        t0 = time.perf_counter()
        res = learn(obj, trials=args.trials, rounds=args.rounds, evaluation=args.evaluation,
                    out=Path(args.out) / obj, seed=args.seed, workers=args.workers, progress=False)
        wall = time.perf_counter() - t0
        s = res.summary()
        row = {"object": obj, "trials": s["trials"], "rounds": args.rounds,
               "initial_success": s["initial_success_rate"], "last_round_success": s["last_round_success_rate"],
               "learned_success": s["learned_success_rate"], "learned_particles": s["learned_particles"],
               "learning_seconds": s["seconds"], "wall_seconds_this_call": wall,
               "trials_per_second": (s["trials"] + args.evaluation) / max(s["seconds"], 1e-9)}
        if args.drops:
            table = learn(obj, trials=args.table_trials, rounds=args.rounds, evaluation=1000,
                          out=Path(args.out) / f"{obj}_table", seed=args.seed, workers=args.workers,
                          progress=False, simulator_options=robot_simulator_options(),
                          max_approach_tilt=ROBOT_APPROACH_TILT).summary()
            row["table"] = {k: table[k] for k in ("trials", "initial_success_rate", "learned_success_rate", "seconds")}
            density = _load(Path(args.out) / f"{obj}_table")
            if density is not None:
                row["robot"] = robot_rates(obj, density, args.drops, args.seed + 10_000)
        rows.append(row)
        print(json.dumps(row), file=sys.stderr, flush=True)

    head = (f"{'object':<11} {'trials':>7} {'initial':>8} {'learned':>8} {'s':>7} {'trials/s':>9}"
            f" {'on table':>15} {'robot est.':>11} {'robot true':>11} {'pose ok':>8}")
    print(head)
    print("-" * len(head))
    def pct(d, key):
        return f"{d[key]:.0%}" if d else "-"

    for r in rows:
        rb = r.get("robot", {})
        est, tru = rb.get("estimated"), rb.get("true_pose")
        tb = r.get("table")
        on_table = (f"{tb['initial_success_rate']:.1%}→{(tb['learned_success_rate'] or 0):.1%}" if tb else "-")
        print(f"{r['object']:<11} {r['trials']:>7} {r['initial_success']:>8.1%} {(r['learned_success'] or 0):>8.1%} "
              f"{r['learning_seconds']:>7.0f} {r['trials_per_second']:>9.0f} {on_table:>15} {pct(est, 'success_rate'):>11} "
              f"{pct(tru, 'success_rate'):>11} {pct(est, 'pose_within_1cm_15deg'):>8}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"rows": rows, "args": vars(args)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
