"""The run directory of an exploration: every trial kept, written as it finishes, atomically.

Layout of ``DIR``::

    config.json            what the run is (object, rounds, sizes, seed, ...): a rerun must match
    trials/c-RRR-FFFFFFFF-NNNNNNNN.npz   a chunk of round RRR: NNNNNNNN trials, the first of them
                           trial FFFFFFFF (chunks are disjoint, so names are unique), written as
                           soon as its trials finish (temporary file, fsync, atomic rename)
    trials/round-RRR.npz   a finished round, its chunks merged (then the chunks are removed)
    rounds/density-RRR.npz the density learned after round RRR (``gd.load_density``)
    density.npz            the final learned density
    summary.json           per-round trials, successes, bandwidths (rewritten after each round)

A crash loses at most the trials in flight: every file appears whole or not at all, and a reader
takes each trial index once whichever files hold it (a round merged while its chunks were being
removed holds the same rows). Trial ``i`` is a pure function of the configuration and ``i``, so
a resumed run recomputes what is missing and nothing else.
"""
from __future__ import annotations

import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from .._atomic import atomic_write
from .._rundir import claim_directory

__all__ = ["Trials", "TrialStore", "load_trials", "RunConfigError"]

_CHUNK = re.compile(r"^c-(\d{3})-(\d{8})-(\d{8})\.npz$")
_ROUND = re.compile(r"^round-(\d{3})\.npz$")
_FIELDS = ("index", "pose", "success", "epsilon", "round", "reason", "log_proposal")


class RunConfigError(ValueError):
    """The run directory holds another run (its configuration differs from the one asked for)."""


@dataclass(frozen=True)
class Trials:
    """Trials of a run, sorted by index: ``index`` (n,) int64, ``pose`` (n, 7) hand → object,
    ``success`` (n,) bool, ``epsilon`` (n,) Ferrari–Canny ε, ``round`` (n,) int (0-based),
    ``reason`` (n,) str, ``log_proposal`` (n,) ``ln q_k(x)`` under the proposal that drew it."""

    index: NDArray[np.int64]
    pose: NDArray[np.float64]
    success: NDArray[np.bool_]
    epsilon: NDArray[np.float64]
    round: NDArray[np.int64]
    reason: NDArray[np.str_]
    log_proposal: NDArray[np.float64]

    def __len__(self) -> int:
        return len(self.index)

    def __iter__(self):
        """Unpacks as ``index, pose, success, epsilon, round``."""
        return iter((self.index, self.pose, self.success, self.epsilon, self.round))

    def select(self, mask) -> Trials:
        return Trials(*(getattr(self, f)[mask] for f in _FIELDS))


def _empty() -> Trials:
    return Trials(np.zeros(0, np.int64), np.zeros((0, 7)), np.zeros(0, bool), np.zeros(0),
                  np.zeros(0, np.int64), np.zeros(0, "<U1"), np.zeros(0))


def _read_npz(path: Path) -> dict:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in _FIELDS}
    except (OSError, ValueError, KeyError, EOFError) as e:
        raise ValueError(f"{path}: unreadable trial file ({e}); delete it to rerun its trials") from None


class TrialStore:
    """Trials of one run directory (module doc): append chunks, merge rounds, read everything."""

    def __init__(self, root: str | os.PathLike[str]):
        self.root = Path(root)
        if self.root.exists() and not self.root.is_dir():
            raise NotADirectoryError(f"run directory {self.root} exists and is not a directory")
        self.trials_dir = self.root / "trials"

    # --- configuration ------------------------------------------------------------------------
    def bind(self, config: dict) -> bool:
        """Claim the directory for ``config``; True if it already held this run (a resume).

        A directory holding another configuration raises :class:`RunConfigError` naming the
        differences: resuming under other settings would mix two runs.
        """
        canonical = json.loads(json.dumps(config))
        try:
            old = claim_directory(self.root, "config.json", canonical)
        except ValueError as e:
            raise RunConfigError(str(e)) from None
        if old is None:
            return False
        if old != canonical:
            keys = sorted(k for k in set(old) | set(canonical) if old.get(k) != canonical.get(k))
            diff = "; ".join(f"{k}: {old.get(k)!r} here, {canonical.get(k)!r} asked" for k in keys)
            raise RunConfigError(f"{self.root} holds another run ({diff}); use another --out "
                                 f"directory or the same settings to resume")
        return True

    # --- writing ------------------------------------------------------------------------------
    def write_chunk(self, rnd: int, first: int, rows: dict) -> None:
        """Write a chunk of round ``rnd``'s trials (global indices in ``rows``, the first ``first``)."""
        n = len(rows["index"])
        if n == 0:
            return
        name = f"c-{rnd:03d}-{first:08d}-{n:08d}.npz"
        data = {k: np.asarray(rows[k]) for k in _FIELDS}
        atomic_write(self.trials_dir / name, lambda f: np.savez(f, **data))

    def merge_round(self, rnd: int) -> None:
        """Merge round ``rnd``'s chunks into one file, then remove the chunks."""
        t = self.load(rounds={rnd})
        data = {k: getattr(t, k) for k in _FIELDS}
        atomic_write(self.trials_dir / f"round-{rnd:03d}.npz", lambda f: np.savez(f, **data))
        for p in self._files():
            m = _CHUNK.match(p.name)
            if m and int(m.group(1)) == rnd:
                p.unlink(missing_ok=True)

    # --- reading ------------------------------------------------------------------------------
    def _files(self) -> list[Path]:
        if not self.trials_dir.is_dir():
            return []
        return sorted(p for p in self.trials_dir.iterdir() if _CHUNK.match(p.name) or _ROUND.match(p.name))

    def load(self, rounds: set[int] | None = None) -> Trials:
        """Every stored trial (of ``rounds`` if given), each index once, sorted by index."""
        parts = []
        for p in self._files():
            m = _CHUNK.match(p.name) or _ROUND.match(p.name)
            if rounds is not None and int(m.group(1)) not in rounds:
                continue
            parts.append(_read_npz(p))
        if not parts:
            return _empty()
        cat = {k: np.concatenate([d[k] for d in parts]) for k in _FIELDS}
        index, first = np.unique(cat["index"], return_index=True)
        t = Trials(**{k: v[first] for k, v in cat.items()})
        assert np.array_equal(t.index, index)
        return t


def load_trials(run_dir: str | os.PathLike[str]) -> Trials:
    """All trials of a run directory (``graspdens learn --out DIR``), sorted by index.

    ``index, pose, success, epsilon, round = load_trials(DIR)`` unpacks the five main arrays;
    the result also has ``reason`` and ``log_proposal``.
    """
    root = Path(run_dir)
    if not root.exists():
        raise FileNotFoundError(f"no run directory at {root}")
    if not (root / "config.json").is_file():
        raise ValueError(f"{root} is not a run directory (no config.json)")
    return TrialStore(root).load()
