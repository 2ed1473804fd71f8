"""Trial runners: what executes the grasps an exploration draws.

A runner is a context manager with ``describe() -> dict`` (what the trials mean, part of a run's
configuration) and ``run(poses) -> iterator of (start, success, epsilon, reason)`` yielding chunks
of the ``(n, 7)`` poses in any order as they finish (``start`` indexes ``poses``).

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

Chunk = tuple[int, NDArray[np.bool_], NDArray[np.float64], list]


class SimulatorRunner:
    """Grasp trials in MuJoCo (SPEC §6) with ``workers`` processes (None: one per core)."""

    def __init__(self, sim, *, workers: int | None = None, executor: str = "process",
                 chunksize: int | None = None):
        self.sim = sim
        self.workers = workers
        self.executor = executor
        self.chunksize = chunksize
        self._pool = None

    def describe(self) -> dict:
        cfg = {k: v for k, v in self.sim._config.items() if k != "geometry"}
        return {"kind": "mujoco", "object": self.sim.object.name, **cfg}

    def __enter__(self) -> SimulatorRunner:
        from ..grasp.parallel import TrialPool

        self._pool = TrialPool(self.sim, workers=self.workers, executor=self.executor,
                               chunksize=self.chunksize).__enter__()
        return self

    def __exit__(self, *exc) -> None:
        if self._pool is not None:
            self._pool.__exit__(*exc)
            self._pool = None

    def run(self, poses: NDArray[np.float64]) -> Iterator[Chunk]:
        if self._pool is None:
            raise RuntimeError("use the runner in a with-block")
        for start, results in self._pool.imap(poses, progress=False):
            yield (start, np.array([r.success for r in results], dtype=bool),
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
