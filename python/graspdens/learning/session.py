"""``learn(obj, ...)``: exploration of a grasp object in MuJoCo, from its vision-based initial
density, with a resumable run directory — what ``graspdens learn`` runs."""
from __future__ import annotations

import math
import os
from pathlib import Path

from ..density import SE3Density
from .explore import ExplorationResult, explore

__all__ = ["learn", "DEFAULT_TRIALS", "DEFAULT_ROUNDS", "DEFAULT_EVALUATION", "ROBOT_TABLE",
           "ROBOT_APPROACH_TILT"]

#: Defaults of ``graspdens learn``: 10 000 trials in 5 rounds, then 1 000 evaluation trials.
DEFAULT_TRIALS = 10_000
DEFAULT_ROUNDS = 5
DEFAULT_EVALUATION = 1000
#: The robot scenario's conditions in the object frame of an object standing on its base: the
#: table is the base plane (identity pose: the half-space z ≤ 0), and the arm approaches from
#: above the horizontal (the default reach model's 90° cone about straight down).
ROBOT_TABLE = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)
ROBOT_APPROACH_TILT = math.pi / 2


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
