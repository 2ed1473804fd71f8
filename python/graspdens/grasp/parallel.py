"""Parallel grasp trials: worker processes of our own (default) or a Ray cluster (optional extra).

Trials are independent and deterministic, so results do not depend on the executor, the
number of workers or the chunking: poses are cut into contiguous chunks, each worker holds
its own simulator (rebuilt from the same inputs, never a pickled MuJoCo model), and results
are put back in input order (:meth:`TrialPool.map`) or handed over chunk by chunk as they
finish (:meth:`TrialPool.imap`, :func:`iter_trials`), so that long runs can write them as
they go.

Workers are ``python -c`` processes that import only graspdens (:mod:`._worker`), not the
user's main module, so a pool starts the same from a guarded or unguarded script, standard
input, ``python -c``, a notebook or an interactive session. A worker that dies (segfault, OOM
kill, ``os._exit``) costs its chunk only: the chunk is retried once on a fresh worker, and a
second death raises :class:`WorkerCrashError` naming the pose. Ctrl-C stops and reaps every
worker; a worker whose parent dies sees its input pipe close and exits. See docs/grasp.md.
"""

from __future__ import annotations

import os
import weakref
from collections.abc import Iterator

import numpy as np

from ._process_workers import ProcessWorkers, WorkerCrashError, WorkerDiedWarning
from ._worker import SINGLE_THREAD_ENV
from .simulator import validate_poses

__all__ = ["TrialPool", "iter_trials", "run_trials", "WorkerCrashError", "WorkerDiedWarning",
           "EXECUTORS", "SINGLE_THREAD_ENV"]

EXECUTORS = ("process", "ray")
#: Largest default chunk: a retried chunk costs at most this many trials (~1 s of work).
MAX_CHUNK = 512


def _check_options(workers, executor, chunksize) -> None:
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if workers is not None and (isinstance(workers, bool)
                                or not isinstance(workers, (int, np.integer)) or workers < 1):
        raise ValueError(f"workers must be a positive int or None, got {workers!r}")
    if chunksize is not None and (isinstance(chunksize, bool)
                                  or not isinstance(chunksize, (int, np.integer)) or chunksize < 1):
        raise ValueError(f"chunksize must be a positive int or None, got {chunksize!r}")


def _cpu_count() -> int:
    """CPUs this process may run on (the affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:
        return os.cpu_count() or 1


def _chunks(n: int, workers: int, chunksize: int | None) -> list[tuple[int, int]]:
    if chunksize is None:
        # ~8 chunks per worker: enough for load balance and a smooth progress bar, few
        # enough that per-chunk overhead (pickling results) stays negligible.
        chunksize = max(1, min(MAX_CHUNK, -(-n // (8 * workers))))
    chunksize = int(chunksize)
    return [(i, min(n, i + chunksize)) for i in range(0, n, chunksize)]


def _progress(total: int, enabled: bool, desc: str):
    from tqdm.auto import tqdm
    return tqdm(total=total, disable=not enabled, desc=desc, unit="trial", smoothing=0.1)


class _InProcess:
    """``workers=1``: trials in the calling process, chunk by chunk (no subprocess)."""

    size = 1
    pids: list = []

    def __init__(self, sim):
        self.sim = sim

    def run(self, poses, chunks):
        for a, b in chunks:
            yield a, [self.sim._trial(p) for p in poses[a:b]]

    def close(self) -> None:
        pass


class _Iteration:
    """The iterator :meth:`TrialPool.imap` returns; it refuses to go on once abandoned.

    A pool serves one iteration at a time, and a new call abandons the previous one (whose
    consumer may have died with an exception while its frame is kept alive, e.g. by a
    notebook's traceback). Iterating an abandoned one raises rather than silently ending.
    """

    def __init__(self, gen):
        self._gen = gen
        self._abandoned = False

    def __iter__(self) -> _Iteration:
        return self

    def __next__(self) -> tuple[int, list]:
        if self._abandoned:
            raise RuntimeError("this TrialPool.imap iteration was abandoned: a later call on "
                               "the same pool stopped it (a pool serves one call at a time)")
        return next(self._gen)

    def close(self) -> None:
        """Stop early: the workers still busy with this iteration's chunks are stopped."""
        self._gen.close()

    def abandon(self) -> None:
        try:
            self._gen.close()
        except ValueError as exc:      # "generator already executing": another thread has it
            raise RuntimeError("a TrialPool serves one call at a time; it is being iterated in "
                               "another thread") from exc
        self._abandoned = True


class TrialPool:
    """Workers holding ``sim`` for many calls: start-up is paid once, not once per round.

    Parameters
    ----------
    sim : the :class:`~graspdens.grasp.GraspSimulator` whose trials run (each worker rebuilds
        it from its constructor inputs).
    workers : worker count; ``None`` = the CPU count (``"process"``) or the cluster's CPUs
        (``"ray"``); ``1`` with ``"process"`` runs trials in this process.
    executor : ``"process"`` (local worker processes, started now) or ``"ray"`` (actors on
        the cluster ``ray.init`` connects to, a local one if none is running).
    chunksize : poses per chunk; default ``ceil(n / (8 · workers))`` capped at 512 for a call
        of ``n`` poses. A chunk is the unit of work, of progress and of loss if a worker dies.

    Use as a context manager (or call :meth:`close`)::

        with TrialPool(sim, workers=2) as pool:
            for round in range(rounds):
                for start, results in pool.imap(poses):     # completion order
                    save(start, results)
    """

    def __init__(self, sim, workers: int | None = None, executor: str = "process",
                 chunksize: int | None = None):
        _check_options(workers, executor, chunksize)
        self.sim = sim
        self.executor = executor
        self.chunksize = None if chunksize is None else int(chunksize)
        self._current: weakref.ref | None = None
        if executor == "ray":
            from ._ray_workers import RayActors
            self._backend = RayActors(sim, workers)
        else:
            size = int(workers or _cpu_count())
            self._backend = _InProcess(sim) if size == 1 else ProcessWorkers(sim, size)
        self._closed = False

    @property
    def workers(self) -> int:
        """Number of workers (processes or actors) the pool keeps."""
        return self._backend.size

    @property
    def pids(self) -> list[int]:
        """Process ids of the live worker processes (empty for ``workers=1`` and Ray)."""
        return list(self._backend.pids) if self.executor == "process" else []

    def imap(self, poses, *, progress: bool = True,
             desc: str | None = None) -> Iterator[tuple[int, list]]:
        """Yield ``(start, results)`` as chunks finish (completion order, not input order).

        ``results[k]`` is the :class:`~graspdens.grasp.TrialResult` of ``poses[start + k]``;
        every pose of ``poses`` (``(n, 7)``, checked as by ``GraspSimulator.trials``) is
        yielded exactly once, in chunks of varying length. ``progress`` shows a tqdm bar with
        the success rate of the trials finished so far. Stopping the iteration early (break,
        an exception, Ctrl-C, ``close()`` on the iterator) stops the workers still busy; the
        pool stays usable. A pool serves one iteration at a time: calling ``imap`` or ``map``
        again abandons an unfinished one (iterating it further raises ``RuntimeError``).
        """
        return self._imap(validate_poses(poses), progress, desc)

    def map(self, poses, *, progress: bool = True, desc: str | None = None) -> list:
        """Trials of ``poses`` (n, 7) in input order (identical to ``workers=1``)."""
        return self._map(validate_poses(poses), progress, desc)

    def _map(self, poses: np.ndarray, progress: bool, desc: str | None) -> list:
        out: list = [None] * len(poses)
        for start, res in self._imap(poses, progress, desc):
            out[start:start + len(res)] = res
        return out

    def _imap(self, poses: np.ndarray, progress: bool, desc: str | None) -> _Iteration:
        if self._closed:
            raise RuntimeError("this TrialPool is closed")
        self._abandon_current()        # one iteration at a time: stop the previous one
        it = _Iteration(self._iterate(poses, progress, desc or self._describe()))
        # A weak reference: an iteration the caller dropped (break) is closed at once, which
        # stops its busy workers, instead of living on in the pool.
        self._current = weakref.ref(it)
        return it

    def _abandon_current(self) -> None:
        it = self._current() if self._current is not None else None
        if it is not None:
            it.abandon()

    def _iterate(self, poses, progress, desc):
        n = len(poses)
        if n == 0:
            return
        chunks = self._backend.run(poses, _chunks(n, self.workers, self.chunksize))
        succeeded = seen = 0
        try:
            with _progress(n, progress, desc) as bar:
                for start, res in chunks:
                    seen += len(res)
                    succeeded += sum(r.success for r in res)
                    bar.set_postfix_str(f"success={100.0 * succeeded / seen:.1f}%", refresh=False)
                    bar.update(len(res))
                    yield start, res
        finally:
            chunks.close()             # stops the workers still busy if we stopped early

    def _describe(self) -> str:
        name = getattr(getattr(self.sim, "object", None), "name", "?")
        if self.workers == 1 and self.executor == "process":
            return f"grasp trials ({name})"
        kind = "ray x" if self.executor == "ray" else ""
        return f"grasp trials ({name}, {kind}{self.workers} workers)"

    def close(self) -> None:
        """Stop the workers (they exit at once, even mid-chunk) and reap them. Idempotent."""
        if not self._closed:
            self._abandon_current()
            self._closed = True
            self._backend.close()

    def __enter__(self) -> TrialPool:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __repr__(self) -> str:
        state = "closed" if self._closed else f"{self.workers} workers"
        return f"TrialPool({self.executor}, {state})"


def iter_trials(sim, poses, *, workers: int | None = None, executor: str = "process",
                progress: bool = True, chunksize: int | None = None):
    """One-shot :meth:`TrialPool.imap`: ``(start, results)`` chunks in completion order.

    The pool is started when iteration starts and stopped when it ends (or is abandoned).
    """
    _check_options(workers, executor, chunksize)
    poses = validate_poses(poses)
    return _one_shot(sim, poses, workers, executor, progress, chunksize)


def _one_shot(sim, poses, workers, executor, progress, chunksize):
    if len(poses) == 0:
        return
    workers = _useful_workers(len(poses), workers, executor, chunksize)
    with TrialPool(sim, workers, executor, chunksize) as pool:
        yield from pool._imap(poses, progress, None)


def _useful_workers(n: int, workers, executor, chunksize):
    """No more local processes than there are chunks to give them."""
    if executor != "process":
        return workers
    size = int(workers or _cpu_count())
    return max(1, min(size, len(_chunks(n, size, chunksize))))


def run_trials(sim, poses: np.ndarray, *, workers: int | None = None, executor: str = "process",
               progress: bool = True, chunksize: int | None = None) -> list:
    """Run ``sim``'s trial on each row of validated ``poses`` (n, 7); results in input order."""
    _check_options(workers, executor, chunksize)
    n = len(poses)
    if n == 0:
        return []
    workers = _useful_workers(n, workers, executor, chunksize)
    with TrialPool(sim, workers, executor, chunksize) as pool:
        return pool._map(poses, progress, None)
