"""Robot scenario benchmark (issue 8, deliverable 4 and its target): per object, success over N
drops with a learned density, with the estimated pose and with the true pose given under the
same constraints (reach model, table), rejections per reason, pose accuracy, seconds per attempt.

    .venv/bin/python benches/bench_robot.py --objects mug --drops 100 --json robot.json
    .venv/bin/python benches/bench_robot.py --density mug=/tmp/learned_mug.npz --tilt 180

Drop ``s`` (s = 0 … N−1) is ``RobotScenario.attempt(density, s)``: the same resting pose and the
same candidate draws for both rows, only the pose differs. The density of an object is the
``--density OBJ=PATH`` file, else ``--cache/learned_robot_OBJ.npz``, else it is learned there with
``graspdens learn OBJ --robot`` (15 000 trials in 5 rounds on the table from the tabletop
initial density, successes for learning ε > 0.05 + ``--learning-margin``; 5–20 minutes per
object on the shared 2 cores; its summary goes into the JSON). Target: estimated ≥ 50 %, within
10 points of the true pose row. ``--seed S`` measures drops S … S + N − 1 (a disjoint block).
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np
from tqdm import tqdm

import graspdens as gd
from graspdens.conventions import matrix_from_quat
from graspdens.learning.rehearsal import REHEARSAL_ERROR, REHEARSAL_ERROR_REVOLUTION
from graspdens.learning.robot import REHEARSE, RobotScenario
from graspdens.learning.session import ROBOT_LEARNING_MARGIN
from graspdens.learning.store import load_trials

OBJECTS = ("mug", "goblet", "wine_glass", "teapot")
#: ε threshold of the robot's executed grasps (the simulator's default).
EXECUTION_THRESHOLD = 0.05
#: Objects of revolution: their yaw about the axis is unobservable and irrelevant.
SYMMETRIC = ("goblet", "wine_glass")


def learn_for_robot(obj: str, path: Path, workers: int, trials: int, margin: float):
    """``graspdens learn OBJ --robot``: exploration standing on the table, from the tabletop
    initial density (docs/robot.md), ``trials`` trials in 5 rounds, learning successes with ε
    above the threshold by ``margin`` (``ROBOT_LEARNING_MARGIN``); the run directory beside
    ``path`` resumes."""
    from graspdens.learning.session import ROBOT_APPROACH_TILT, learn, robot_simulator_options

    res = learn(obj, trials=trials, rounds=5, evaluation=1000, seed=0, workers=workers,
                out=path.with_name(path.stem + "_run"), progress=False,
                simulator_options=robot_simulator_options(margin), max_approach_tilt=ROBOT_APPROACH_TILT)
    if res.density is None:
        return None, res.summary()
    tmp = path.with_name(path.name + ".tmp.npz")
    res.density.save(tmp)
    os.replace(tmp, path)
    return res.density, cached_learning_summary(path)


def cached_learning_summary(path: Path):
    """The summary of the run directory that learned ``path`` (``learn_for_robot``), if any."""
    summary = path.with_name(path.stem + "_run") / "summary.json"
    if not summary.is_file():
        return None
    s = json.loads(summary.read_text())
    learning = [r for r in s["rounds"] if not r["evaluation"]]
    ev = [r for r in s["rounds"] if r["evaluation"]]
    # Learned with a margin, the run's own rates count ε > 0.05 + margin; the robot executes
    # with ε > 0.05 (EXECUTION_THRESHOLD): both are reported, from the stored trials' ε.
    trials = load_trials(summary.parent)
    last = int(trials.round.max())
    evaluation = trials.epsilon[trials.round == last] if ev else np.zeros(0)
    first = trials.epsilon[trials.round == 0]
    return {"trials": sum(r["trials"] for r in learning),
            "initial_success_rate": learning[0]["success_rate"] if learning else None,
            "learned_success_rate": ev[0]["success_rate"] if ev else None,
            "initial_success_rate_at_execution": float(np.mean(first > EXECUTION_THRESHOLD)),
            "learned_success_rate_at_execution": (float(np.mean(evaluation > EXECUTION_THRESHOLD))
                                                  if len(evaluation) else None),
            "seconds": s.get("seconds")}


def axis_error(a, b) -> float:
    """Angle (rad) between the objects' +z axes at poses ``a`` and ``b``."""
    za, zb = matrix_from_quat(a[3:])[:, 2], matrix_from_quat(b[3:])[:, 2]
    return math.acos(min(1.0, max(-1.0, float(za @ zb))))


def run_object(obj, density, args) -> dict:
    drop_options = {} if args.tilt is None else {"tilt": math.radians(args.tilt)}
    robot = RobotScenario(obj, candidates=args.candidates, chains=args.chains, drop_options=drop_options,
                          symmetric=obj in SYMMETRIC and args.symmetric,
                          rehearse=REHEARSE if args.rehearse is None else args.rehearse,
                          # The estimated yaw of a solid of revolution is arbitrary: rehearse any.
                          rehearsal_error=REHEARSAL_ERROR_REVOLUTION if obj in SYMMETRIC else REHEARSAL_ERROR)
    rows = {}
    for given in (True, False):
        ok, rej, secs, perr, rerr, aerr, upright, feasible = [], {}, [], [], [], [], [], []
        bar = tqdm(range(args.drops), desc=f"{obj} {'true pose' if given else 'estimated'}",
                   unit="drop", file=sys.stderr, disable=args.verbose, mininterval=5.0)
        for s in bar:
            a = robot.attempt(density, args.seed + s, pose_given=given)
            ok.append(a.success)
            bar.set_postfix(success=f"{np.mean(ok):.0%}", refresh=False)
            for k, v in a.rejections.items():
                rej[k] = rej.get(k, 0) + v
            secs.append(a.seconds["total"])
            feasible.append(a.choice.feasible)
            perr.append(a.pose_error[0])
            rerr.append(a.pose_error[1])
            aerr.append(axis_error(a.object_pose, a.true_pose))
            upright.append(matrix_from_quat(a.true_pose[3:])[2, 2] > math.cos(math.radians(5)))
            if args.verbose:
                print(f"  {obj} {'true' if given else 'est '} drop {s}: {a.reason} "
                      f"pose err {a.pose_error[0] * 100:.1f} cm {math.degrees(a.pose_error[1]):.0f}°", flush=True)
        perr, rerr, aerr = map(np.array, (perr, rerr, aerr))
        rot = aerr if obj in SYMMETRIC else rerr
        within = (perr < 0.01) & (rot < math.radians(15))
        rows["true" if given else "estimated"] = {
            "success": float(np.mean(ok)), "successes": int(np.sum(ok)), "drops": args.drops,
            "rejections": rej, "mean_feasible": float(np.mean(feasible)),
            "no_feasible": int(np.sum(np.array(feasible) == 0)),
            "seconds_per_attempt": float(np.mean(secs)),
            "pose_within_1cm_15deg": float(np.mean(within)) if not given else 1.0,
            "pose_position_within_1cm": float(np.mean(perr < 0.01)),
            "pose_median_position_cm": float(np.median(perr) * 100),
            "pose_median_rotation_deg": float(np.degrees(np.median(rerr))),
            "pose_median_axis_deg": float(np.degrees(np.median(aerr))),
            "landed_upright": float(np.mean(upright)),
        }
    return {"object": obj, "pose_prior": robot.pose_prior, "tilt_deg": args.tilt, "rehearse": robot.rehearse,
            "rehearsal_error": robot.rehearsal_error, "choice_uncertainty": robot.choice_uncertainty, **rows}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--objects", nargs="+", default=None, help=f"objects (default: those of --density, else {OBJECTS})")
    p.add_argument("--drops", type=int, default=100)
    p.add_argument("--density", action="append", default=[], metavar="OBJ=PATH")
    p.add_argument("--cache", type=Path, default=Path("out/bench/robot"),
                   help="where learned_robot_OBJ.npz are found/learned")
    p.add_argument("--trials", type=int, default=15000, help="learning trials for a missing density")
    p.add_argument("--tilt", type=float, default=None,
                   help="release tilt in degrees (default: the drop's default, 20; 180 = random orientation)")
    p.add_argument("--candidates", type=int, default=1000)
    p.add_argument("--chains", type=int, default=8)
    p.add_argument("--seed", type=int, default=0, help="first drop seed")
    p.add_argument("--workers", type=int, default=2, help="workers for learning a missing density")
    p.add_argument("--learning-margin", type=float, default=ROBOT_LEARNING_MARGIN,
                   help="ε margin of a missing density's learning successes (default %(default)s; "
                        "0: learn at the execution threshold; docs/robot.md)")
    p.add_argument("--json", type=Path)
    p.add_argument("--verbose", action="store_true")
    p.add_argument("--rehearse", type=int, default=None, metavar="K",
                   help="candidates rehearsed on the believed scene before executing (default: "
                        "RobotScenario's; 0: none)")
    p.add_argument("--symmetric", action="store_true",
                   help="average the choice over the yaw of objects of revolution (goblet, wine glass); "
                        "measured: wine glass 73 %% / 96 %%, no better than without (docs/robot.md)")
    args = p.parse_args(argv)
    if not 1 <= args.drops <= 100_000:
        p.error(f"--drops must be within [1, 100000], got {args.drops}")
    if not 1000 <= args.trials <= 1_000_000:
        p.error(f"--trials must be within [1000, 1000000], got {args.trials}")
    paths = {}
    for spec in args.density:
        obj, sep, path = spec.partition("=")
        if not sep or not obj or not path:
            p.error(f"--density expects OBJ=PATH, got {spec!r}")
        if not Path(path).is_file():
            p.error(f"--density {spec}: no such file")
        paths[obj] = Path(path)
    objects = args.objects or (list(paths) if paths else list(OBJECTS))
    results = []
    for obj in objects:
        t0 = time.perf_counter()
        path = paths.get(obj, args.cache / f"learned_robot_{obj}.npz")
        learning = None
        if path.is_file():
            density = gd.load_density(path)
            learning = cached_learning_summary(path)
        else:
            print(f"{obj}: no density at {path}; learning one on the table", file=sys.stderr, flush=True)
            path.parent.mkdir(parents=True, exist_ok=True)
            density, learning = learn_for_robot(obj, path, args.workers, args.trials, args.learning_margin)
        if density is None:
            print(f"{obj}: exploration found no success: no learned density", file=sys.stderr)
            results.append({"object": obj, "error": "no learned density"})
            continue
        r = run_object(obj, density, args)
        r["density"] = str(path)
        if learning is not None:
            r["learning"] = learning
        r["wall_seconds"] = time.perf_counter() - t0
        results.append(r)
        print(f"{obj}: done in {r['wall_seconds']:.0f} s", file=sys.stderr, flush=True)

    head = (f"{'object':<11} {'est. pose':>9} {'true pose':>9} {'gap':>5}  {'pose ok':>7} {'pos ok':>6} "
            f"{'no grasp':>8}  {'s/att est':>9} {'s/att true':>10}  {'learned on table':>21}  "
            f"rejections est (cone/workspace/collision)")
    print(head)
    for r in results:
        if "error" in r:
            print(f"{r['object']:<11} {r['error']}")
            continue
        e, t = r["estimated"], r["true"]
        rj = e["rejections"]
        ln = r.get("learning")
        learned = (f"{ln['initial_success_rate_at_execution']:.1%} → {ln['learned_success_rate_at_execution']:.1%}"
                   if ln and ln["learned_success_rate_at_execution"] is not None else "(cached)")
        print(f"{r['object']:<11} {e['success']:>9.0%} {t['success']:>9.0%} {100 * (t['success'] - e['success']):>5.0f}"
              f"  {e['pose_within_1cm_15deg']:>7.0%} {e['pose_position_within_1cm']:>6.0%} {e['no_feasible']:>8d}"
              f"  {e['seconds_per_attempt']:>9.2f} {t['seconds_per_attempt']:>10.2f}  {learned:>21}  "
              f"{rj.get('approach cone', 0)}/{rj.get('workspace', 0)}/{rj.get('initial collision', 0)}")
    if args.json:
        args.json.write_text(json.dumps({"drops": args.drops, "tilt_deg": args.tilt, "results": results}, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
