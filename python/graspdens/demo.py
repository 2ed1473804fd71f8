"""The quick-start demo: a robot learns to grasp a mug standing on a table by exploration, then
grasps it wherever it lies, seen through its sensor (thesis Chapters 2 and 4).

1. Learning (:func:`graspdens.learning.learn` with the table): the mug stands on its table; its
   tabletop initial grasp density (surface points of its visual model, approaches within the
   arm's cone, hands that start clear of table and mug; docs/robot.md) is the first proposal;
   ``rounds`` rounds of MuJoCo trials with the Barrett hand (Ferrari–Canny ε > 0.05 = success)
   each learn the importance-weighted density of all successes so far (balance heuristic),
   which becomes the next round's proposal; ``evaluation`` trials drawn from the final density
   measure it. The run directory ``OUT/learn_table`` resumes: a second demo reuses every trial.
2. The robot scenario (:class:`graspdens.learning.RobotScenario`): the mug is dropped on a
   table, scanned among clutter, its pose estimated, the learned density aligned with the
   estimate, unreachable grasps (table, approach cone, workspace) excluded, and the most likely
   remaining grasp under the pose estimate's error executed — ``drops`` times, with the
   estimated pose and with the true one.
3. Densities on SE(3): sampling and kd-tree evaluation timings of the learned density.

Writes ``figure.png``, ``robot.png`` and ``summary.json`` to the output directory and prints the
summary.
"""
from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np

__all__ = ["run"]

OBJECT = "mug"


def run(out_dir: str | os.PathLike[str] = "out/demo", *, trials: int = 10_000, rounds: int = 5,
        evaluation: int = 1000, drops: int = 6, workers: int | None = None, seed: int = 0,
        show_progress: bool = True) -> dict:
    """Run the demo and return its summary (also written to ``out_dir/summary.json``)."""
    from .learning import ROBOT_APPROACH_TILT, ROBOT_TABLE, RobotScenario, learn
    from .learning.initial_tabletop import object_tabletop_density

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    initial = object_tabletop_density(OBJECT, table=ROBOT_TABLE, max_tilt=ROBOT_APPROACH_TILT, seed=seed,
                                      progress=show_progress)
    run_dir = out / "learn_table"
    res = learn(OBJECT, trials=trials, rounds=rounds, out=run_dir, seed=seed, workers=workers,
                evaluation=evaluation, initial=initial, progress=show_progress,
                simulator_options={"table": ROBOT_TABLE}, max_approach_tilt=ROBOT_APPROACH_TILT)
    t_learn = time.perf_counter() - t0
    summary: dict = {"object": OBJECT, "learning": res.summary(), "learning_wall_seconds": round(t_learn, 1),
                     "learned_on": "table (the object standing on its base, the arm's approach cone)",
                     "run_directory": str(run_dir)}
    attempts = []
    if res.density is not None and drops > 0:
        robot = RobotScenario(OBJECT)
        for k in range(drops):
            for given in (False, True):
                attempts.append(robot.attempt(res.density, seed + 1000 + k, pose_given=given))
        summary["robot"] = _robot_summary(attempts)
        shown = next((a for a in attempts if not a.pose_given and a.success),
                     next((a for a in attempts if not a.pose_given and a.choice.found), None))
        if shown is not None:
            scene = robot.scan(shown.drop, shown.seed)
            from .learning.figures import draw_grasp_scene

            draw_grasp_scene(out / "robot.png", scene.points, robot, shown.object_pose, shown.grasp_world,
                             title=f"robot scenario: drop {shown.seed}, {shown.reason} (ε = {shown.epsilon:.3f})")
            summary["robot"]["figure"] = str(out / "robot.png")
    if res.density is not None:
        summary["density"] = _density_timings(res.density, seed)
    from .demo_figure import learning_figure

    learning_figure(out / "figure.png", res, initial, attempts, OBJECT, where="on a table")
    tmp = out / "summary.json.tmp"
    tmp.write_text(json.dumps(summary, indent=2))
    tmp.replace(out / "summary.json")
    if show_progress:
        _print(summary, out)
    return summary


def _robot_summary(attempts) -> dict:
    out = {}
    for given, key in ((False, "estimated_pose"), (True, "true_pose")):
        a = [x for x in attempts if x.pose_given == given]
        out[key] = {"attempts": len(a), "successes": int(sum(x.success for x in a)),
                    "success_rate": float(np.mean([x.success for x in a])) if a else None,
                    "reasons": {r: sum(x.reason == r for x in a) for r in sorted({x.reason for x in a})}}
        if not given:
            out[key]["median_pose_error_mm"] = float(np.median([x.pose_error[0] for x in a]) * 1e3)
            out[key]["median_pose_error_deg"] = float(np.degrees(np.median([x.pose_error[1] for x in a])))
    return out


def _density_timings(density, seed: int) -> dict:
    n = 20_000
    t0 = time.perf_counter()
    x = density.sample(n, seed=seed)
    t1 = time.perf_counter()
    tree = density.evaluate(x, method="kdtree")
    t2 = time.perf_counter()
    exact = density.evaluate(x[:2000], method="linear")
    t3 = time.perf_counter()
    import graspdens as gd

    return {"particles": len(density), "position_bandwidth_m": density.position_bandwidth,
            "orientation_bandwidth_rad": density.orientation_bandwidth,
            "sample_us_per_draw": 1e6 * (t1 - t0) / n, "evaluate_kdtree_us_per_query": 1e6 * (t2 - t1) / n,
            "evaluate_linear_us_per_query": 1e6 * (t3 - t2) / 2000,
            "kdtree_max_abs_error": float(np.max(exact - tree[:2000])),
            "kdtree_error_bound": density.truncation_bound, "threads": gd.num_threads()}


def _print(summary: dict, out: Path) -> None:
    s = summary["learning"]
    print(f"\ngraspdens demo — learning to grasp a {summary['object']} on a table by exploration "
          f"({s['trials']} MuJoCo trials, {len(s['rounds'])} batches, {summary['learning_wall_seconds']} s)")
    print(f"  {'round':>5} {'trials':>7} {'success':>8}   σ_t (mm)  σ_r (rad)")
    for r in s["rounds"]:
        bw = r.get("bandwidths")
        bws = f"{bw['position_bandwidth'] * 1e3:9.2f} {bw['orientation_bandwidth']:10.4f}" if bw else ""
        name = "eval" if r["evaluation"] else str(r["round"])
        print(f"  {name:>5} {r['trials']:>7} {r['success_rate']:>8.1%}  {bws}")
    print(f"  tabletop initial density: {s['initial_success_rate']:.1%} success;  learned density: "
          f"{(s['learned_success_rate'] or 0):.1%} (thesis' robot: about 60 %)")
    if "robot" in summary:
        for key, label in (("estimated_pose", "estimated pose"), ("true_pose", "true pose given")):
            r = summary["robot"][key]
            print(f"  robot scenario, {label}: {r['successes']}/{r['attempts']} grasps succeeded {r['reasons']}")
    if "density" in summary:
        d = summary["density"]
        print(f"  learned density: {d['particles']} particles; {d['sample_us_per_draw']:.2f} µs/draw, "
              f"kd-tree {d['evaluate_kdtree_us_per_query']:.2f} µs/query ({d['threads']} threads)")
    print(f"figure: {out / 'figure.png'}\nsummary: {out / 'summary.json'}")
