"""Parallel grasp trials: a local process pool (default) or a Ray cluster (optional extra).

Trials are independent and deterministic, so results do not depend on the executor, the
number of workers or the chunking: poses are cut into contiguous chunks, each worker holds
its own simulator (rebuilt from the same inputs, never a pickled MuJoCo model), and results
are put back in input order.
"""

from __future__ import annotations

import multiprocessing as mp
import os
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

import numpy as np

__all__ = ["run_trials"]

EXECUTORS = ("process", "ray")
_WORKER_SIM = None
# One BLAS thread per worker: a trial's linear algebra is tiny (7×7 systems, 6-D hulls), and
# BLAS threads spinning on the same cores as the other workers cost more than they bring.
_SINGLE_THREAD_ENV = {k: "1" for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                       "MKL_NUM_THREADS", "RAYON_NUM_THREADS")}


class _WorkerEnv:
    """Set the single-thread variables (unless the user set them) while workers start."""

    def __enter__(self):
        self.saved = {k: os.environ.get(k) for k in _SINGLE_THREAD_ENV}
        for k, v in _SINGLE_THREAD_ENV.items():
            os.environ.setdefault(k, v)
        return self

    def __exit__(self, *exc):
        for k, v in self.saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def _chunks(n: int, workers: int, chunksize: int | None) -> list[tuple[int, int]]:
    if chunksize is None:
        # ~8 chunks per worker: enough for load balance and a smooth progress bar, few
        # enough that per-task overhead (pickling results) stays negligible.
        chunksize = max(1, min(512, -(-n // (8 * workers))))
    return [(i, min(n, i + chunksize)) for i in range(0, n, chunksize)]


def _init_worker(sim) -> None:
    global _WORKER_SIM
    _WORKER_SIM = sim


def _run_chunk(start: int, poses: np.ndarray):
    return start, [_WORKER_SIM._trial(p) for p in poses]


def _progress(total: int, enabled: bool, desc: str):
    from tqdm.auto import tqdm
    return tqdm(total=total, disable=not enabled, desc=desc, unit="trial", smoothing=0.1)


def run_trials(sim, poses: np.ndarray, *, workers: int | None = None, executor: str = "process",
               progress: bool = True, chunksize: int | None = None) -> list:
    """Run ``sim``'s trial on each row of validated ``poses`` (n, 7); results in input order."""
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    if workers is not None and (isinstance(workers, bool) or not isinstance(workers, (int, np.integer))
                                or workers < 1):
        raise ValueError(f"workers must be a positive int or None, got {workers!r}")
    if chunksize is not None and (not isinstance(chunksize, (int, np.integer)) or chunksize < 1):
        raise ValueError(f"chunksize must be a positive int or None, got {chunksize!r}")
    n = len(poses)
    if n == 0:
        return []
    if executor == "ray":
        return _run_ray(sim, poses, workers, progress, chunksize)
    workers = int(workers or os.cpu_count() or 1)
    workers = min(workers, n)
    if workers == 1:
        out = []
        with _progress(n, progress, f"grasp trials ({sim.object.name})") as bar:
            for p in poses:
                out.append(sim._trial(p))
                bar.update(1)
        return out
    results: list = [None] * n
    # spawn: safe with threads in the parent (MuJoCo, BLAS, Rust pools), same on every OS.
    ctx = mp.get_context("spawn")
    with _WorkerEnv(), ProcessPoolExecutor(max_workers=workers, mp_context=ctx,
                                           initializer=_init_worker, initargs=(sim,)) as pool, \
            _progress(n, progress, f"grasp trials ({sim.object.name}, {workers} workers)") as bar:
        pending = {pool.submit(_run_chunk, a, poses[a:b]) for a, b in _chunks(n, workers, chunksize)}
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for fut in done:
                start, res = fut.result()
                results[start:start + len(res)] = res
                bar.update(len(res))
    return results


def _run_ray(sim, poses, workers, progress, chunksize) -> list:
    try:
        import ray
    except ImportError as exc:
        raise ImportError("executor='ray' needs Ray: pip install 'graspdens[ray]'") from exc
    if not ray.is_initialized():
        ray.init(ignore_reinit_error=True, include_dashboard=False, log_to_driver=False)
    if workers is None:
        workers = max(1, int(ray.cluster_resources().get("CPU", 1)))
    n = len(poses)
    workers = min(int(workers), n)

    env = {k: os.environ.get(k, v) for k, v in _SINGLE_THREAD_ENV.items()}

    @ray.remote(num_cpus=1, runtime_env={"env_vars": env})
    class _TrialActor:
        def __init__(self, s):
            self.sim = s          # unpickling rebuilds the MuJoCo model on the actor

        def run(self, start, chunk):
            return start, [self.sim._trial(p) for p in chunk]

    sim_ref = ray.put(sim)
    actors = [_TrialActor.remote(sim_ref) for _ in range(workers)]
    chunks = _chunks(n, workers, chunksize)
    results: list = [None] * n
    queue = list(reversed(chunks))
    inflight = {}
    with _progress(n, progress, f"grasp trials ({sim.object.name}, ray x{workers})") as bar:
        for actor in actors:          # two chunks in flight per actor hides the round trip
            for _ in range(2):
                if queue:
                    a, b = queue.pop()
                    inflight[actor.run.remote(a, poses[a:b])] = actor
        while inflight:
            done, _ = ray.wait(list(inflight), num_returns=1)
            ref = done[0]
            actor = inflight.pop(ref)
            start, res = ray.get(ref)
            results[start:start + len(res)] = res
            bar.update(len(res))
            if queue:
                a, b = queue.pop()
                inflight[actor.run.remote(a, poses[a:b])] = actor
    for actor in actors:
        ray.kill(actor)
    return results
