"""Grasp trials that keep their results on disk as they finish: ``sim.trials(poses, out=DIR)``.

``DIR/identity.json`` names the run (SHA-256 of the poses and of the simulator's settings);
``DIR/chunk-SSSSSSSS-EEEEEEEE.npz`` holds trials ``S..E−1`` with every field of
:class:`~graspdens.grasp.TrialResult` (contacts as flat arrays with offsets), each written
atomically (temporary file, fsync, rename) as soon as its chunk finishes. A call killed at any
moment loses at most the chunks in flight; the same call again runs only the missing trials and
returns exactly the list an uninterrupted call returns. A directory written for other poses or
other settings is refused.
"""
from __future__ import annotations

import hashlib
import json
import re
from pathlib import Path

import numpy as np

from .._atomic import atomic_write
from .._rundir import claim_directory
from .simulator import Contacts, TrialResult

__all__ = ["run_trials_checkpointed"]

_CHUNK = re.compile(r"^chunk-(\d{8})-(\d{8})\.npz$")


def _identity(sim, poses: np.ndarray) -> dict:
    cfg = {k: (repr(v) if k == "geometry" else v) for k, v in sim._config.items()}
    h = hashlib.sha256(np.ascontiguousarray(poses, dtype=np.float64).tobytes()).hexdigest()
    return {"format": "graspdens.trials/1", "object": sim.object.name,
            "geometry_sha256": sim.object.geometry_sha256, "trials": int(len(poses)),
            "poses_sha256": h, "simulator": json.loads(json.dumps(cfg, default=repr))}


def _pack(results: list[TrialResult]) -> dict:
    counts = np.array([len(r.contacts) for r in results], dtype=np.int64)
    cat = lambda f, shape: (np.concatenate([getattr(r.contacts, f) for r in results])  # noqa: E731
                            if counts.sum() else np.zeros(shape))
    return {"success": np.array([r.success for r in results]), "epsilon": np.array([r.epsilon for r in results]),
            "reason": np.array([r.reason for r in results], dtype="<U20"),
            "joints": np.array([r.joints for r in results]), "pose": np.array([r.pose for r in results]),
            "approach": np.array([r.approach for r in results]), "contact_counts": counts,
            "contact_positions": cat("positions", (0, 3)), "contact_normals": cat("normals", (0, 3)),
            "contact_links": cat("links", (0,)).astype(np.int64), "contact_distances": cat("distances", (0,))}


def _unpack(z) -> list[TrialResult]:
    ends = np.cumsum(z["contact_counts"])
    starts = ends - z["contact_counts"]
    out = []
    for i in range(len(z["success"])):
        a, b = starts[i], ends[i]
        c = Contacts(z["contact_positions"][a:b], z["contact_normals"][a:b], z["contact_links"][a:b],
                     z["contact_distances"][a:b])
        out.append(TrialResult(bool(z["success"][i]), float(z["epsilon"][i]), str(z["reason"][i]), c,
                               z["joints"][i], z["pose"][i], float(z["approach"][i])))
    return out


def run_trials_checkpointed(sim, poses: np.ndarray, out, *, workers=None, executor="process",
                            progress=True, chunksize=None) -> list:
    """``sim.trials(poses, out=DIR)``: :func:`~.parallel.run_trials` with results kept in ``out``."""
    from .parallel import TrialPool, _check_options, _useful_workers

    _check_options(workers, executor, chunksize)
    root = Path(out)
    ident = json.loads(json.dumps(_identity(sim, poses)))
    old = claim_directory(root, "identity.json", ident, what="trial directory")
    if old is not None and old != ident:
        raise ValueError(f"{root} holds trials of other poses or settings; use another directory")
    n = len(poses)
    results: list = [None] * n
    for p in sorted(root.iterdir()):
        m = _CHUNK.match(p.name)
        if not m:
            continue
        a, b = int(m.group(1)), int(m.group(2))
        try:
            with np.load(p, allow_pickle=False) as z:
                chunk = _unpack(z)
        except (OSError, ValueError, KeyError) as e:
            raise ValueError(f"{p}: unreadable trial chunk ({e}); delete it to rerun its trials") from None
        if b > n or len(chunk) != b - a:
            raise ValueError(f"{p}: chunk does not fit the {n} poses of this run")
        results[a:b] = chunk
    todo = np.array([i for i, r in enumerate(results) if r is None], dtype=np.int64)
    if len(todo) == 0:
        return results
    runs = np.split(todo, np.flatnonzero(np.diff(todo) != 1) + 1)
    workers = _useful_workers(len(todo), workers, executor, chunksize)
    with TrialPool(sim, workers, executor, chunksize) as pool:
        for run in runs:
            for start, res in pool._imap(poses[run], progress, None):   # poses already validated
                a = int(run[start])
                data = _pack(res)
                atomic_write(root / f"chunk-{a:08d}-{a + len(res):08d}.npz", lambda f: np.savez(f, **data))
                results[a:a + len(res)] = res
    return results
