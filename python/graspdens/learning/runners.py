"""Trial runners: what executes the grasps an exploration draws.

A runner is a context manager with ``describe() -> dict`` (what the trials mean, part of a run's
configuration) and ``run(poses) -> iterator of (where, success, epsilon, reason)`` yielding chunks
of the ``(n, 7)`` poses in any order as they finish: ``where`` is the index in ``poses`` of the
chunk's first trial (a run of consecutive trials) or an index array (any trials).

* :class:`SimulatorRunner` — MuJoCo trials of a :class:`~graspdens.grasp.GraspSimulator` on a
  process pool kept alive across rounds (or Ray);
* :class:`FunctionRunner` — any vectorised function of poses, e.g. a synthetic oracle whose
  success set is known analytically (tests, experiments on the estimators themselves).
"""
from __future__ import annotations

from collections.abc import Callable, Iterator

import numpy as np
from numpy.typing import NDArray

__all__ = ["SimulatorRunner", "FunctionRunner"]

#: ``(where, success, epsilon, reasons)``: ``where`` a start index (consecutive trials) or an index array.
Chunk = tuple[int | NDArray[np.intp], NDArray[np.bool_], NDArray[np.float64], list]


class SimulatorRunner:
    """Grasp trials in MuJoCo (SPEC §6) with ``workers`` processes (None: one per core).

    ``max_approach_tilt`` (rad, optional): grasps whose approach axis (+z of the hand) is tilted
    more than this from straight down (−z of the object frame) fail as ``"unreachable"``
    without a trial — the arm's approach cone of the robot scenario (docs/robot.md) for an
    object standing upright, so that a density learned for the robot holds only grasps it can
    execute.
    """

    def __init__(self, sim, *, workers: int | None = None, executor: str = "process",
                 chunksize: int | None = None, max_approach_tilt: float | None = None):
        if max_approach_tilt is not None and not (0 < float(max_approach_tilt) <= np.pi):
            raise ValueError(f"max_approach_tilt must be in (0, π] rad, got {max_approach_tilt!r}")
        self.max_approach_tilt = None if max_approach_tilt is None else float(max_approach_tilt)
        self.sim = sim
        self.workers = workers
        self.executor = executor
        self.chunksize = chunksize
        self._pool = None

    def describe(self) -> dict:
        cfg = {k: (np.asarray(v).tolist() if isinstance(v, np.ndarray) else v)
               for k, v in self.sim._config.items() if k != "geometry"}
        out = {"kind": "mujoco", "object": self.sim.object.name,
               "geometry_sha256": self.sim.object.geometry_sha256, **cfg}
        if self.max_approach_tilt is not None:
            out["max_approach_tilt"] = self.max_approach_tilt
        return out

    def __enter__(self) -> SimulatorRunner:
        from ..grasp.parallel import TrialPool

        self._pool = TrialPool(self.sim, workers=self.workers, executor=self.executor,
                               chunksize=self.chunksize).__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.__exit__(*exc)
            self._pool = None

    def reachable(self, poses: NDArray[np.float64]) -> NDArray[np.bool_]:
        if self.max_approach_tilt is None:
            return np.ones(len(poses), dtype=bool)
        from ..conventions import matrix_from_quat

        down = -matrix_from_quat(poses[:, 3:])[:, 2, 2]       # cos of the tilt from straight down
        return down >= np.cos(self.max_approach_tilt) - 1e-12

    def run(self, poses: NDArray[np.float64]) -> Iterator[Chunk]:
        if self._pool is None:
            raise RuntimeError("use the runner in a with-block")
        ok = self.reachable(poses)
        if not ok.all():
            out = np.flatnonzero(~ok)
            # The unreachable trials are scattered through the batch: yield their indices, not a
            # start (a start would stand for the contiguous run out[0], out[0] + 1, ...).
            yield out, np.zeros(len(out), bool), np.zeros(len(out)), ["unreachable"] * len(out)
        idx = np.flatnonzero(ok)
        if len(idx) == 0:
            return
        for start, results in self._pool.imap(poses[idx], progress=False):
            yield (idx[start:start + len(results)], np.array([r.success for r in results], dtype=bool),
                   np.array([r.epsilon for r in results], dtype=np.float64), [r.reason for r in results])


class FunctionRunner:
    """Trials decided by ``fn(poses (m, 7)) -> success (m,)`` or ``(success, epsilon)``.

    ``name`` identifies the function in the run's configuration (resuming checks it).
    """

    def __init__(self, fn: Callable, *, name: str, chunksize: int = 256):
        if not callable(fn):
            raise TypeError("fn must be callable")
        self.fn, self.name, self.chunksize = fn, str(name), int(chunksize)

    def describe(self) -> dict:
        return {"kind": "function", "name": self.name}

    def __enter__(self) -> FunctionRunner:
        return self

    def __exit__(self, *exc) -> None:
        pass

    def run(self, poses: NDArray[np.float64]) -> Iterator[Chunk]:
        for a in range(0, len(poses), self.chunksize):
            out = self.fn(poses[a:a + self.chunksize])
            ok, eps = out if isinstance(out, tuple) else (out, None)
            ok = np.asarray(ok, dtype=bool)
            m = len(poses[a:a + self.chunksize])
            if ok.shape != (m,):
                raise ValueError(f"{self.name}: expected {m} outcomes, got shape {ok.shape}")
            eps = ok.astype(np.float64) if eps is None else np.asarray(eps, dtype=np.float64)
            yield a, ok, eps, ["success" if s else "failure" for s in ok]
