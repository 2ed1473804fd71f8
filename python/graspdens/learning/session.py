"""``learn(obj, ...)``: exploration of a grasp object in MuJoCo, from its vision-based initial
density, with a resumable run directory — what ``graspdens learn`` runs."""
from __future__ import annotations

import math
import os
from pathlib import Path

from ..density import SE3Density
from .explore import ExplorationResult, explore

__all__ = ["learn", "DEFAULT_TRIALS", "DEFAULT_ROUNDS", "DEFAULT_EVALUATION", "ROBOT_TABLE",
           "ROBOT_APPROACH_TILT", "ROBOT_LEARNING_MARGIN", "robot_simulator_options"]

#: Defaults of ``graspdens learn``: 10 000 trials in 5 rounds, then 1 000 evaluation trials.
DEFAULT_TRIALS = 10_000
DEFAULT_ROUNDS = 5
DEFAULT_EVALUATION = 1000
#: The robot scenario's conditions in the object frame of an object standing on its base: the
#: table is the base plane (identity pose: the half-space z ≤ 0), and the arm approaches from
#: above the horizontal (the default reach model's 90° cone about straight down).
ROBOT_TABLE = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
ROBOT_APPROACH_TILT = math.pi / 2
#: ε margin of learning for the robot: a trial counts as a success for learning iff
#: ε > threshold + margin (0.05 + 0.005), while the robot's executions still succeed iff
#: ε > 0.05. Why: the pose estimate moves an executed grasp by a fraction of a millimetre and
#: an arbitrary yaw about a solid of revolution's axis, which changes ε by several thousandths
#: (five wine-glass grasps replayed over 30 yaws: spreads of 0.006–0.019); grasps learned at
#: the bare threshold pile up just above it (the wine glass' density learned at 0.05: median
#: ε of its evaluation successes 0.053, 72 % of them below 0.055), where that change decides
#: them. Learning with the margin runs the same exploration with the success set shrunk to
#: grasps that keep ε > 0.05 under the estimate's error. Measured on the wine glass
#: (docs/robot.md): evaluation at ε > 0.05 64.9 % → 70.6 % (median ε of the successes
#: 0.053 → 0.057), and in a pose-error proxy (60 placements, any yaw, 0.4 mm) 46 → 60 of 60
#: with the true pose, 54 → 60 of 60 with the perturbed one.
ROBOT_LEARNING_MARGIN = 0.005


def robot_simulator_options(margin: float = ROBOT_LEARNING_MARGIN, threshold: float = 0.05) -> dict:
    """Simulator options of learning for the robot scenario: the table (:data:`ROBOT_TABLE`)
    and the success threshold ``threshold + margin`` of ε (:data:`ROBOT_LEARNING_MARGIN`);
    ``margin=0`` learns at the execution threshold itself."""
    for name, value in (("margin", margin), ("threshold", threshold)):
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
    if not 0 <= margin <= 0.1:
        raise ValueError(f"margin must be within [0, 0.1] (a Ferrari–Canny ε difference), got {margin!r}")
    if not 0 <= threshold <= 1:
        raise ValueError(f"threshold must be within [0, 1], got {threshold!r}")
    return {"table": ROBOT_TABLE, "threshold": float(threshold) + float(margin)}


def learn(obj, *, trials: int = DEFAULT_TRIALS, rounds: int = DEFAULT_ROUNDS,
          out: str | os.PathLike[str] | None = None, seed: int = 0, workers: int | None = None,
          evaluation: int = DEFAULT_EVALUATION, initial: SE3Density | None = None,
          bandwidth: str = "success", progress: bool = True, executor: str = "process",
          simulator_options: dict | None = None, max_approach_tilt: float | None = None
          ) -> ExplorationResult:
    """Learn to grasp ``obj`` (a built-in name or a mesh path) by exploration (SPEC §10).

    ``initial`` defaults to the object's vision-based initial density
    (:func:`~.initial.object_initial_density`) — or, when ``simulator_options`` sets a table,
    to its tabletop initial density (:func:`~.initial_tabletop.object_tabletop_density`: the
    vision-based surface points, approaches within the arm's cone — ``max_approach_tilt``,
    default 90° — and only hands that start clear of the table and the object). With ``out`` the run is written to that directory
    as it goes and a rerun resumes it (:mod:`.store`); ``out/density.npz`` is the learned
    density (hand → object) and ``out/summary.json`` the per-round trials, successes and
    bandwidths. ``workers`` trial processes (None: one per core) never change the result.
    ``simulator_options`` go to :class:`~graspdens.grasp.GraspSimulator` (e.g. ``table=`` for
    an object standing on a table); ``max_approach_tilt`` makes grasps outside the arm's
    approach cone fail unexecuted (:class:`~.runners.SimulatorRunner`): with both, the density
    is learned for the robot scenario (``graspdens learn --robot``).
    """
    from ..grasp import GraspSimulator
    from .initial import object_initial_density
    from .runners import SimulatorRunner

    options = dict(simulator_options or {})
    sim = GraspSimulator(obj, **options)
    if initial is not None:
        q0 = initial
    elif options.get("table") is not None:
        from .initial_tabletop import object_tabletop_density
        table = options.pop("table")
        tilt = ROBOT_APPROACH_TILT if max_approach_tilt is None else max_approach_tilt
        q0 = object_tabletop_density(obj, table=table, max_tilt=tilt, seed=seed,
                                     simulator_options=options, progress=progress)
    else:
        q0 = object_initial_density(obj, seed=seed)
    name = sim.object.name
    runner = SimulatorRunner(sim, workers=workers, executor=executor, max_approach_tilt=max_approach_tilt)
    return explore(q0, runner, trials=trials,
                   rounds=rounds, seed=seed, out=Path(out) if out is not None else None,
                   evaluation=evaluation, progress=progress, bandwidth=bandwidth,
                   name=f"learning {name}", extra_config={"object": name})
