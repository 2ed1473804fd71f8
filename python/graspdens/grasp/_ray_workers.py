"""Grasp trials on Ray actors (optional extra ``graspdens[ray]``), one simulator per actor.

Two chunks are in flight per actor, which hides the round trip. An actor that dies (its
process crashed or was killed) is replaced by a new one and each chunk it held goes once more
to a live actor; a chunk whose retry dies too raises :class:`WorkerCrashError` naming its poses.
"""

from __future__ import annotations

import collections
import os
import warnings

from ._process_workers import Chunk, WorkerCrashError, WorkerDiedWarning
from ._worker import CRASH_AT_ENV, CRASH_ONCE_ENV, SINGLE_THREAD_ENV

_IN_FLIGHT = 2
_ACTOR_CLASS = None


def _import_ray():
    try:
        import ray
    except ImportError as exc:
        raise ImportError("executor='ray' needs Ray: pip install 'graspdens[ray]'") from exc
    return ray


def _actor_class(ray):
    global _ACTOR_CLASS
    if _ACTOR_CLASS is None:
        class TrialActor:
            def __init__(self, sim):
                self.sim = sim          # unpickling rebuilds the MuJoCo model on the actor

            def run(self, start, poses):
                from graspdens.grasp._worker import run_chunk
                return run_chunk(self.sim, start, poses)

        _ACTOR_CLASS = ray.remote(num_cpus=1)(TrialActor)
    return _ACTOR_CLASS


class RayActors:
    """``size`` actors (default: the cluster's CPU count), created now and reused by runs."""

    def __init__(self, sim, size: int | None):
        ray = self._ray = _import_ray()
        if not ray.is_initialized():
            ray.init(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
        if size is None:
            size = max(1, int(ray.cluster_resources().get("CPU", 1)))
        self.size = int(size)
        env = {k: os.environ.get(k, v) for k, v in SINGLE_THREAD_ENV.items()}
        for k in (CRASH_AT_ENV, CRASH_ONCE_ENV):   # test-only hook, see _worker
            if os.environ.get(k):
                env[k] = os.environ[k]
        self._cls = _actor_class(ray).options(runtime_env={"env_vars": env})
        self._sim_ref = ray.put(sim)
        self._actors = [self._new_actor() for _ in range(self.size)]

    def _new_actor(self):
        return self._cls.remote(self._sim_ref)

    def close(self) -> None:
        for actor in self._actors:
            try:
                self._ray.kill(actor)
            except Exception:          # already dead, or Ray shut down first
                pass
        self._actors = []

    def run(self, poses, chunks):
        """Yield ``(first_index, results)`` in completion order for ``chunks`` of ``poses``."""
        ray = self._ray
        todo = collections.deque(Chunk(a, b, first_start=a) for a, b in chunks)
        inflight: dict = {}            # ref -> (actor, chunk)
        while len(self._actors) < self.size:       # after a run that was stopped
            self._actors.append(self._new_actor())
        try:
            while todo or inflight:
                load = collections.Counter(id(a) for a, _ in inflight.values())
                for actor in self._actors:
                    while todo and load[id(actor)] < _IN_FLIGHT:
                        c = todo.popleft()
                        ref = actor.run.remote(c.start, poses[c.start:c.stop])
                        inflight[ref] = (actor, c)
                        load[id(actor)] += 1
                done, _ = ray.wait(list(inflight), num_returns=1, timeout=0.5)
                if not done:
                    continue
                actor, c = inflight.pop(done[0])
                try:
                    res = ray.get(done[0])
                except ray.exceptions.RayActorError as exc:
                    self._replace(actor)
                    if c.attempt > 0:
                        raise WorkerCrashError(
                            f"grasp trials of poses {c.start}..{c.stop - 1}: the Ray actor "
                            f"running them died twice, the second time on a fresh actor "
                            f"({type(exc).__name__}). A pose in this range crashes the "
                            f"simulator; leave it out or report it.") from exc
                    warnings.warn(f"a Ray trial actor died ({type(exc).__name__}) holding poses "
                                  f"{c.start}..{c.stop - 1}; retrying them on a fresh actor",
                                  WorkerDiedWarning, stacklevel=2)
                    todo.appendleft(Chunk(c.start, c.stop, 1, type(exc).__name__, c.start))
                    continue
                yield c.start, res
        except BaseException:
            self.close()               # chunks in flight are wanted no more
            raise

    def _replace(self, actor) -> None:
        for i, a in enumerate(self._actors):
            if a is actor:
                try:
                    self._ray.kill(a)
                except Exception:
                    pass
                self._actors[i] = self._new_actor()
