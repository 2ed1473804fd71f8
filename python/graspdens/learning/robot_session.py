"""A robot session: attempt after attempt on the table, learning from each (thesis Chapter 4).

:func:`robot_session` runs ``attempts`` attempts of a :class:`~graspdens.learning.robot.RobotScenario`:

* drop ``k`` (0, 1, …) releases the object with the seed ``drop_seed(seed, k)``; it is scanned
  and its pose estimated once (nothing moves until it is grasped);
* each attempt on it draws fresh candidates (seed ``SeedSequence([drop seed, 3, try])``) and
  rejects, besides the reach model's rejections, those within ``exclusion`` (1 cm, 0.2 rad) of a
  grasp that already failed on this drop (:data:`~graspdens.learning.robot.NEAR_FAILED`): after
  a failure the object stays where it is and the robot tries *another* grasp;
* after a success — or after ``tries_per_drop`` failures, when the robot gives up on that
  resting pose — the object is dropped again (drop ``k + 1``).

**What is learned.** Each outcome is recorded with the executed grasp in the object frame of
the *true* pose (``grasp_object = inv(P) ∘ g_world``). The executed grasp is the most likely
*feasible* candidate, not a draw from the density, so exploration's importance weights do not
apply: these outcomes are an evaluation of the density in the scenario, and with
``learn=True`` a simple update — each success is added to the density as a new particle
whose weight is the mean of the density's weights, bandwidths unchanged (a larger share of
successes raises the density where the robot succeeded among feasible grasps; failures are
only excluded on their drop). For a properly weighted density, feed ``grasps[success]`` into
:func:`graspdens.grasp.empirical_density` with uniform weights or into the exploration loop.

**Storage and resume.** With ``out=DIR`` each attempt is written as it finishes to
``DIR/attempts/NNNNNN.json`` (temporary file, fsync, rename: a crash loses at most the attempt
in flight) and ``DIR/session.json`` holds the configuration. Rerunning with the same
configuration replays the stored attempts (drop counter, failed grasps, learned density) and
runs only the missing ones; since every step is a pure function of its seeds, the result
equals an uninterrupted run's. A different configuration in ``DIR`` is refused
(:class:`~graspdens.learning.store.RunConfigError`). ``attempts`` may grow between runs.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..density import SE3Density
from .explore import density_fingerprint
from .robot import EXCLUSION, RobotScenario, _derived
from .._atomic import atomic_write_text
from .store import RunConfigError

__all__ = ["robot_session", "SessionResult", "load_session", "drop_seed", "add_successes"]

_FORMAT = "graspdens.robot_session/1"
MAX_ATTEMPTS = 1_000_000


def drop_seed(seed: int, k: int) -> int:
    """The drop (and scan, and pose search) seed of drop ``k`` of a session seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), 0x5E55, int(k)]).generate_state(1, np.uint64)[0] >> 1)


def add_successes(density: SE3Density, grasps) -> SE3Density:
    """``density`` with ``grasps`` ``(m, 7)`` (object frame) added as particles, each weighted by
    the mean of the density's (normalised) weights; bandwidths, kernel and cutoff unchanged."""
    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 7)
    if not len(g):
        return density
    w = np.asarray(density.weights, dtype=np.float64)
    return SE3Density(np.concatenate([density.particles, g]), np.concatenate([w, np.full(len(g), w.mean())]),
                      position_bandwidth=density.position_bandwidth,
                      orientation_bandwidth=density.orientation_bandwidth,
                      kernel=density.kernel, cutoff=density.cutoff)


@dataclass(frozen=True)
class SessionResult:
    """Arrays over the attempts, in order: ``drop`` (drop number), ``attempt_on_drop`` (0 for
    the first try on a drop), ``grasp_object`` ``(n, 7)`` executed grasps in the true object
    frame (NaN rows when nothing was feasible), ``grasp_world`` ``(n, 7)``, ``success``,
    ``epsilon``, ``reason``, ``pose_error`` ``(n, 2)`` (metres, radians), ``feasible``
    (candidates that passed), ``seconds``; ``rejections`` summed per reason; ``density``
    the final density (updated with the successes when ``learn``); ``new`` attempts run now."""

    drop: np.ndarray
    attempt_on_drop: np.ndarray
    grasp_object: np.ndarray
    grasp_world: np.ndarray
    success: np.ndarray
    epsilon: np.ndarray
    reason: list
    pose_error: np.ndarray
    feasible: np.ndarray
    seconds: np.ndarray
    rejections: dict
    density: SE3Density
    new: int

    @property
    def success_rate(self) -> float:
        return float(self.success.mean()) if len(self.success) else float("nan")

    @property
    def first_try_success_rate(self) -> float:
        """Success rate of the first attempt on each drop."""
        first = self.attempt_on_drop == 0
        return float(self.success[first].mean()) if first.any() else float("nan")


def _config(robot: RobotScenario, density, seed, pose_given, learn, tries_per_drop, exclusion) -> dict:
    r = robot.reach
    return {"format": _FORMAT, "object": robot.object.name, "seed": int(seed),
            "pose_given": bool(pose_given), "learn": bool(learn), "tries_per_drop": int(tries_per_drop),
            "exclusion": [float(exclusion[0]), float(exclusion[1])], "candidates": int(robot.candidates),
            "chains": int(robot.chains), "pose_prior": robot.pose_prior,
            "choice_uncertainty": None if robot.choice_uncertainty is None else list(robot.choice_uncertainty),
            "symmetric": robot.symmetric,
            "rehearse": robot.rehearse, "rehearsal_error": list(robot.rehearsal_error),
            "reach": {"max_tilt": r.max_tilt, "base": list(map(float, r.base)), "min_reach": r.min_reach,
                      "max_reach": r.max_reach},
            "drop_options": {k: (list(v) if isinstance(v, tuple) else v) for k, v in robot.drop_options.items()},
            "scene_options": {k: (list(map(float, v)) if isinstance(v, tuple) else v)
                              for k, v in robot.scene_options.items()},
            "simulator_options": robot.simulator_options,
            "density": density_fingerprint(density)}


def _record(i, k, j, a) -> dict:
    def row(x):
        return [None if not math.isfinite(v) else float(v) for v in np.asarray(x, dtype=np.float64)]

    return {"index": i, "drop": k, "attempt_on_drop": j, "drop_seed": int(a.seed),
            "true_pose": row(a.true_pose), "object_pose": row(a.object_pose),
            "pose_error": [float(a.pose_error[0]), float(a.pose_error[1])],
            "grasp_world": row(a.grasp_world), "grasp_object": row(a.grasp_object),
            "success": bool(a.success), "epsilon": float(a.epsilon), "reason": a.reason,
            "feasible": int(a.choice.feasible), "log_density": float(a.choice.log_density)
            if math.isfinite(a.choice.log_density) else None,
            "rejections": dict(a.rejections), "seconds": {k2: float(v) for k2, v in a.seconds.items()}}


def _pose(row) -> np.ndarray:
    return np.array([np.nan if v is None else v for v in row], dtype=np.float64)


def _check_int(x, name: str, lo: int, hi: int) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or not lo <= x <= hi:
        raise ValueError(f"{name} must be an int within [{lo}, {hi}], got {x!r}")
    return int(x)


def load_session(out) -> list[dict]:
    """The stored attempt records of a session directory, in order (``[]`` if none)."""
    d = Path(out) / "attempts"
    if not d.is_dir():
        return []
    recs = []
    for i, f in enumerate(sorted(d.glob("[0-9]" * 6 + ".json"))):
        if f.name != f"{i:06d}.json":
            raise RunConfigError(f"{d}: attempt files are not contiguous (missing {i:06d}.json)")
        recs.append(json.loads(f.read_text()))
    return recs


def robot_session(robot: RobotScenario, density: SE3Density, attempts: int, *, seed: int = 0,
                  out=None, pose_given: bool = False, learn: bool = False, tries_per_drop: int = 5,
                  exclusion=EXCLUSION, progress: bool = False) -> SessionResult:
    """Run (or resume) ``attempts`` attempts of ``robot`` with ``density`` (module doc)."""
    if not isinstance(robot, RobotScenario):
        raise TypeError(f"robot must be a RobotScenario, got {type(robot).__name__}")
    if not isinstance(density, SE3Density):
        raise TypeError(f"density must be an SE3Density (a grasp density), got {type(density).__name__}")
    attempts = _check_int(attempts, "attempts", 1, MAX_ATTEMPTS)
    seed = _check_int(seed, "seed", 0, 2**63 - 1)
    tries_per_drop = _check_int(tries_per_drop, "tries_per_drop", 1, 1000)
    try:
        exclusion = (float(exclusion[0]), float(exclusion[1]))
    except (TypeError, ValueError, IndexError):
        raise TypeError(f"exclusion must be a pair (metres, radians), got {exclusion!r}") from None
    if not (0 <= exclusion[0] <= 1 and 0 <= exclusion[1] <= math.pi):
        raise ValueError(f"exclusion must be within [0, 1] m and [0, π] rad, got {exclusion}")

    config = _config(robot, density, seed, pose_given, learn, tries_per_drop, exclusion)
    records: list[dict] = []
    if out is not None:
        out = Path(out)
        if out.exists() and not out.is_dir():
            raise ValueError(f"out {out} exists and is not a directory")
        (out / "attempts").mkdir(parents=True, exist_ok=True)
        cfg = out / "session.json"
        if cfg.exists():
            stored = json.loads(cfg.read_text())
            if stored != json.loads(json.dumps(config)):
                diff = sorted(k for k in set(stored) | set(config) if stored.get(k) != json.loads(json.dumps(config)).get(k))
                raise RunConfigError(f"{out} holds a session with another configuration (differs in {diff}); "
                                     "use another directory")
        else:
            atomic_write_text(cfg, json.dumps(config, indent=1))
        records = load_session(out)[:attempts]

    # Replay the stored attempts: drop counter, failures on the current drop, learned density.
    current = density
    k, failed = 0, []
    for r in records:
        if r["drop"] != k:
            raise RunConfigError(f"{out}: attempt {r['index']} is on drop {r['drop']}, replay expected {k}")
        k, failed, current = _advance(r, k, failed, current, learn, tries_per_drop)
    new = 0
    seen = None
    bar = _bar(attempts, len(records), progress)
    for i in range(len(records), attempts):
        if seen is None or seen.seed != drop_seed(seed, k):
            seen = robot.perceive(drop_seed(seed, k), pose_given=pose_given)
        j = len(failed)
        a = robot.act(current, seen, seed=_derived(seen.seed, 3 + j),
                      exclude=np.array(failed) if failed else np.zeros((0, 7)), exclusion=exclusion)
        rec = _record(i, k, j, a)
        if out is not None:
            atomic_write_text(out / "attempts" / f"{i:06d}.json", json.dumps(rec))
        records.append(rec)
        new += 1
        k, failed, current = _advance(rec, k, failed, current, learn, tries_per_drop)
        if bar is not None:
            bar.update(1)
            bar.set_postfix(success=f"{np.mean([r['success'] for r in records]):.0%}")
    if bar is not None:
        bar.close()
    return _result(records, current, new)


def _advance(rec, k, failed, density, learn, tries_per_drop):
    """State after attempt ``rec``: next drop number, failed grasps on it, density."""
    if rec["success"]:
        if learn:
            density = add_successes(density, _pose(rec["grasp_object"])[None])
        return k + 1, [], density
    g = _pose(rec["grasp_world"])
    failed = failed + ([g] if np.all(np.isfinite(g)) else [])
    if rec["attempt_on_drop"] + 1 >= tries_per_drop:
        return k + 1, [], density
    return k, failed, density


def _bar(total, done, enabled):
    if not enabled:
        return None
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, desc="robot", unit="attempt", disable=os.environ.get("CI") == "true")


def _result(records, density, new) -> SessionResult:
    rej: dict = {}
    for r in records:
        for key, v in r["rejections"].items():
            rej[key] = rej.get(key, 0) + v
    stack = (lambda key: np.array([_pose(r[key]) for r in records]).reshape(-1, 7))
    return SessionResult(
        drop=np.array([r["drop"] for r in records], dtype=np.int64),
        attempt_on_drop=np.array([r["attempt_on_drop"] for r in records], dtype=np.int64),
        grasp_object=stack("grasp_object"), grasp_world=stack("grasp_world"),
        success=np.array([r["success"] for r in records], dtype=bool),
        epsilon=np.array([r["epsilon"] for r in records], dtype=np.float64),
        reason=[r["reason"] for r in records],
        pose_error=np.array([r["pose_error"] for r in records], dtype=np.float64).reshape(-1, 2),
        feasible=np.array([r["feasible"] for r in records], dtype=np.int64),
        seconds=np.array([r["seconds"].get("total", np.nan) for r in records], dtype=np.float64),
        rejections=rej, density=density, new=new)
