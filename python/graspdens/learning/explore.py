"""Learning to grasp by exploration (thesis Chapter 4, SPEC §10).

Round ``k`` (0-based here) draws ``n_k`` grasps from the proposal ``q_k`` — ``q_0`` the initial
density, ``q_{k+1}`` the density learned after round ``k`` — and executes them. After each round
the learned density is the kernel density of **all** successes so far, each weighted by the
balance heuristic ``w(x) = 1/Σ_j (n_j/N) q_j(x)`` over every proposal that drew trials
(:mod:`.weights`), with bandwidths chosen by weighted held-out likelihood (:mod:`.bandwidth`).
It is ∝ P(success | x) over the explored region, and it is the next round's proposal. A round
without any success so far keeps the initial density as proposal.

Reproducibility: round ``k`` draws its poses with the seed ``SeedSequence([seed, k])``, the
proposal being a deterministic function of the earlier rounds' trials; trial ``i`` is thus a pure
function of ``(configuration, i)``. With a run directory every chunk of trials is written as it
finishes (:mod:`.store`); rerunning the same call resumes: it recomputes each proposal from the
stored trials, checks that the stored poses are exactly the ones it draws, runs only the missing
trials, and ends with the same trials and the same learned density as an uninterrupted run.

An optional evaluation batch (round ``R``) draws from the final density and measures its success
rate; it is stored like the others but never learned from.
"""
from __future__ import annotations

import hashlib
import json
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from ..density import SE3Density
from .bandwidth import BandwidthChoice, select_bandwidths, select_bandwidths_by_success
from .._atomic import atomic_write_text
from .store import RunConfigError, Trials, TrialStore
from .weights import (balance_log_weights, log_mixture, log_proposal_density, success_integral,
                      truncate_log_weights)

__all__ = ["explore", "ExplorationResult", "RoundSummary", "round_sizes", "round_seed", "density_fingerprint"]

_FORMAT = "graspdens.learn/1"
MAX_TRIALS = 10_000_000
MAX_ROUNDS = 1000


def round_sizes(trials: int, rounds: int) -> list[int]:
    """``trials`` split into ``rounds`` rounds as evenly as possible (earlier rounds larger)."""
    base, extra = divmod(trials, rounds)
    return [base + (k < extra) for k in range(rounds)]


def round_seed(seed: int, k: int) -> int:
    """The sampling seed of round ``k`` of a run seeded ``seed``."""
    return int(np.random.SeedSequence([int(seed), int(k)]).generate_state(1, np.uint64)[0])


def density_fingerprint(d: SE3Density) -> str:
    """SHA-256 of a density's particles, weights, bandwidths and kernel (run identity)."""
    h = hashlib.sha256()
    for a in (d.particles, d.weights, np.array([d.position_bandwidth, d.orientation_bandwidth, d.cutoff])):
        h.update(np.ascontiguousarray(a, dtype=np.float64).tobytes())
    h.update(d.kernel.encode())
    return h.hexdigest()


@dataclass(frozen=True)
class RoundSummary:
    """One round: its trials and successes, its proposal, and the density learned after it."""

    round: int
    trials: int
    successes: int
    proposal: str
    evaluation: bool = False
    learned_particles: int = 0
    bandwidths: BandwidthChoice | None = None
    success_integral: tuple[float, float] | None = None
    seconds: float = 0.0

    @property
    def success_rate(self) -> float:
        return self.successes / self.trials if self.trials else float("nan")

    def to_dict(self) -> dict:
        d = {"round": self.round, "trials": self.trials, "successes": self.successes,
             "success_rate": self.success_rate, "proposal": self.proposal, "evaluation": self.evaluation,
             "learned_particles": self.learned_particles, "seconds": round(self.seconds, 3)}
        if self.bandwidths is not None:
            d["bandwidths"] = self.bandwidths.to_dict()
        if self.success_integral is not None:
            d["success_integral"] = {"estimate": self.success_integral[0], "stderr": self.success_integral[1]}
        return d


@dataclass
class ExplorationResult:
    """The learned density (None if no trial succeeded), every trial, and per-round summaries."""

    density: SE3Density | None
    trials: Trials
    rounds: list[RoundSummary]
    densities: list[SE3Density | None] = field(default_factory=list)
    seconds: float = 0.0

    @property
    def evaluation(self) -> RoundSummary | None:
        return next((r for r in self.rounds if r.evaluation), None)

    def summary(self) -> dict:
        learning = [r for r in self.rounds if not r.evaluation]
        ev = self.evaluation
        return {"rounds": [r.to_dict() for r in self.rounds],
                "trials": int(sum(r.trials for r in learning)),
                "successes": int(sum(r.successes for r in learning)),
                "initial_success_rate": learning[0].success_rate if learning else None,
                "last_round_success_rate": learning[-1].success_rate if learning else None,
                "learned_success_rate": ev.success_rate if ev else None,
                "learned_particles": len(self.density) if self.density is not None else 0,
                "seconds": round(self.seconds, 3)}


def _check_count(x, name: str, lo: int, hi: int) -> int:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(x).__name__}")
    if not lo <= x <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {x}")
    return int(x)


class _Learner:
    """The proposals and successes so far, and the KDE of the successes (importance-weighted).

    A learned proposal is built on earlier successes, so at a success ``x_i`` it holds a kernel
    centred on ``x_i`` itself. Counting that self-kernel in ``q̄(x_i)`` would tie ``x_i``'s weight
    to its own outcome (adaptive importance sampling's bias: measured here on an oracle, the
    success integral came out 25 % low). Each proposal is therefore evaluated at its own
    particles leaving their own kernel out (``q_j^{−i}``, renormalised), which restores an
    unbiased estimate (tests/test_learning.py checks it against an analytic success set).
    """

    def __init__(self, fallback: tuple[float, float], seed: int, method: str):
        self.fallback, self.seed, self.method = fallback, seed, method
        self.proposals: list[tuple[SE3Density, int]] = []   # (density, its particles = successes[:m])
        self.counts: list[int] = []
        self.poses = np.zeros((0, 7))      # the successes so far, in trial order

    def log_q_at(self, j: int, poses: NDArray[np.float64], ids: NDArray[np.int64]) -> NDArray[np.float64]:
        """``ln q_j`` at ``poses``, leaving out the kernel of success ``ids[i]`` (−1: none)."""
        q, m = self.proposals[j]
        lq = log_proposal_density(q, poses)
        own = (ids >= 0) & (ids < m)
        if m and own.any():
            w = q.weights[ids[own]]
            peak = SE3Density(q.particles[:1], position_bandwidth=q.position_bandwidth,
                              orientation_bandwidth=q.orientation_bandwidth).evaluate(
                q.particles[:1], normalized=True, method="linear")[0]
            rest = np.maximum(np.exp(lq[own]) - w * peak, 0.0)
            with np.errstate(divide="ignore", invalid="ignore"):
                # A proposal whose only particle is x_i has nothing left once it is removed.
                lq[own] = np.where(w < 1.0, np.log(rest) - np.log1p(-np.where(w < 1.0, w, 0.0)), -np.inf)
        return lq

    def add_round(self, proposal: SE3Density, own: int, n: int, successes: NDArray[np.float64]) -> None:
        """Round drew ``n`` trials from ``proposal`` (whose particles are the first ``own``
        successes) and these ``successes`` came out."""
        self.proposals.append((proposal, own))
        self.counts.append(n)
        self.poses = np.vstack([self.poses, successes])

    def trial_log_q(self, poses: NDArray[np.float64], success: NDArray[np.bool_]) -> NDArray[np.float64]:
        """Every trial's log density under every proposal; successes are the ``poses[success]``
        in order, i.e. success ids ``0, 1, ...``."""
        ids = np.full(len(poses), -1)
        ids[success] = np.arange(int(success.sum()))
        return np.vstack([self.log_q_at(j, poses, ids) for j in range(len(self.proposals))])

    def density(self, k: int, trial_log_q: NDArray, poses: NDArray, ok: NDArray
                ) -> tuple[SE3Density | None, BandwidthChoice | None]:
        """The density learned after round ``k`` from every trial so far (``trial_log_q``: their
        log densities under every proposal, :meth:`trial_log_q`)."""
        if len(self.poses) == 0:
            return None, None
        lw = truncate_log_weights(balance_log_weights(trial_log_q[:, ok], self.counts))
        if self.method == "success":
            density_lw = np.zeros(len(poses))
            density_lw[ok] = lw           # successes in trial order = self.poses in order
            current = self.proposals[-1][0]
            choice = select_bandwidths_by_success(
                poses, ok, log_mixture(trial_log_q, self.counts), log_weights=density_lw,
                fallback=(current.position_bandwidth, current.orientation_bandwidth),
                seed=round_seed(self.seed, k))
        else:
            choice = select_bandwidths(self.poses, lw, fallback=self.fallback, seed=round_seed(self.seed, k))
        w = np.exp(lw - lw.max())
        return SE3Density(self.poses, w, position_bandwidth=choice.position_bandwidth,
                          orientation_bandwidth=choice.orientation_bandwidth), choice


def _progress(total: int, done: int, enabled: bool, desc: str):
    from tqdm.auto import tqdm

    return tqdm(total=total, initial=done, disable=not enabled, desc=desc, unit="trial", smoothing=0.1)


def explore(initial: SE3Density, runner, *, trials: int, rounds: int = 5, seed: int = 0,
            out: str | Path | None = None, evaluation: int = 0, progress: bool = True,
            bandwidth: str = "success", name: str = "exploration",
            extra_config: dict | None = None) -> ExplorationResult:
    """Learn a grasp density by ``rounds`` rounds of exploration over ``trials`` trials in all.

    ``initial``: the first proposal (an :class:`~graspdens.SE3Density` of hand → object poses).
    ``runner``: executes grasps (:mod:`.runners`; a :class:`~.runners.SimulatorRunner` for
    MuJoCo). ``out``: the run directory (resumable, :mod:`.store`); None keeps everything in
    memory. ``evaluation``: trials drawn from the final density to measure its success rate.
    ``bandwidth``: how the learned density's bandwidths are chosen from the trials —
    ``"success"`` (default; the predicted success rate of its draws, from all trials, failures
    included: :func:`~.bandwidth.select_bandwidths_by_success`) or ``"likelihood"`` (held-out
    likelihood of the successes: :func:`~.bandwidth.select_bandwidths`).
    Deterministic for ``seed`` whatever the number of workers.
    """
    if bandwidth not in ("success", "likelihood"):
        raise ValueError(f"bandwidth must be 'success' or 'likelihood', got {bandwidth!r}")
    if not isinstance(initial, SE3Density):
        raise TypeError(f"initial must be an SE3Density of grasp poses, got {type(initial).__name__}")
    trials = _check_count(trials, "trials", 1, MAX_TRIALS)
    rounds = _check_count(rounds, "rounds", 1, min(MAX_ROUNDS, trials))
    evaluation = _check_count(evaluation, "evaluation", 0, MAX_TRIALS)
    seed = _check_count(seed, "seed", 0, 2**63 - 1)
    sizes = round_sizes(trials, rounds) + ([evaluation] if evaluation else [])
    offsets = np.concatenate([[0], np.cumsum(sizes)]).astype(int)
    config = {"format": _FORMAT, "trials": trials, "rounds": rounds, "evaluation": evaluation,
              "seed": seed, "bandwidth": bandwidth, "initial": density_fingerprint(initial), "runner": runner.describe(),
              **(extra_config or {})}
    store = TrialStore(out) if out is not None else None
    if store is not None:
        store.bind(config)
    stored = store.load() if store is not None else None
    previous = _previous_seconds(store)

    learner = _Learner((initial.position_bandwidth, initial.orientation_bandwidth), seed, bandwidth)
    learned: SE3Density | None = None
    summaries: list[RoundSummary] = []
    densities: list[SE3Density | None] = []
    done_total = int(np.sum(stored.index < offsets[-1])) if stored is not None else 0
    all_trials: list[Trials] = []
    with runner, _progress(int(offsets[-1]), done_total, progress, name) as bar:
        bar_ok = [int(stored.success.sum()) if stored is not None else 0, done_total]
        for k, n in enumerate(sizes):
            is_eval = evaluation and k == len(sizes) - 1
            if is_eval and learned is None:
                break
            t0 = time.perf_counter()
            proposal = learned if learned is not None else initial
            label = f"learned after round {k - 1}" if learned is not None else "initial"
            poses = proposal.sample(n, seed=round_seed(seed, k))
            log_q = log_proposal_density(proposal, poses)
            have = stored.select((stored.round == k)) if stored is not None else None
            t = _run_round(runner, store, k, int(offsets[k]), poses, log_q, have, bar, bar_ok)
            all_trials.append(t)
            ok = t.success
            if is_eval:
                summaries.append(RoundSummary(k, n, int(ok.sum()), label, evaluation=True,
                                              seconds=previous.get(k, time.perf_counter() - t0)))
                break
            learner.add_round(proposal, len(learned) if learned is not None else 0, n, poses[ok])
            all_poses = np.concatenate([a.pose for a in all_trials])
            all_ok = np.concatenate([a.success for a in all_trials])
            trial_lq = learner.trial_log_q(all_poses, all_ok)
            learned, choice = learner.density(k, trial_lq, all_poses, all_ok)
            densities.append(learned)
            summaries.append(RoundSummary(
                k, n, int(ok.sum()), label, learned_particles=len(learned) if learned is not None else 0,
                bandwidths=choice,
                success_integral=success_integral(trial_lq, learner.counts, all_ok),
                seconds=previous.get(k, time.perf_counter() - t0)))
            if store is not None:
                if learned is not None:
                    learned.save(store.root / "rounds" / f"density-{k:03d}.npz")
                _write_summary(store, config, summaries, learned)
    result = ExplorationResult(learned, _concat(all_trials), summaries, densities,
                               seconds=sum(r.seconds for r in summaries))
    if store is not None:
        if learned is not None:
            learned.save(store.root / "density.npz")
        _write_summary(store, config, summaries, learned, result)
    return result


def _run_round(runner, store, k, offset, poses, log_q, have: Trials | None, bar, bar_ok) -> Trials:
    n = len(poses)
    success = np.zeros(n, dtype=bool)
    epsilon = np.zeros(n)
    reason = np.full(n, "", dtype="<U20")
    done = np.zeros(n, dtype=bool)
    if have is not None and len(have):
        local = have.index - offset
        if np.any(local < 0) or np.any(local >= n) or not np.array_equal(have.pose, poses[local]):
            raise RunConfigError(f"round {k}: the stored trials are not the poses this run draws "
                                 f"(was the directory written by another version or edited?)")
        success[local], epsilon[local], reason[local] = have.success, have.epsilon, have.reason
        done[local] = True
    todo = np.flatnonzero(~done)
    # Missing trials run in runs of consecutive indices, so each chunk maps to one file.
    for run in np.split(todo, np.flatnonzero(np.diff(todo) != 1) + 1) if len(todo) else []:
        for where, ok, eps, why in runner.run(poses[run]):
            idx = run[np.asarray(where)] if np.ndim(where) else run[where:where + len(ok)]
            success[idx], epsilon[idx], reason[idx] = ok, eps, why
            if store is not None and len(idx):
                store.write_chunk(k, offset + int(idx[0]), {
                    "index": offset + idx, "pose": poses[idx], "success": ok, "epsilon": eps,
                    "round": np.full(len(idx), k), "reason": np.asarray(why, dtype="<U20"),
                    "log_proposal": log_q[idx]})
            bar_ok[0] += int(ok.sum())
            bar_ok[1] += len(ok)
            bar.set_postfix_str(f"round {k}, success {bar_ok[0] / max(1, bar_ok[1]):.1%}", refresh=False)
            bar.update(len(ok))
    if store is not None and len(todo):
        store.merge_round(k)
    return Trials(offset + np.arange(n), poses, success, epsilon, np.full(n, k), reason, log_q)


def _concat(parts: list[Trials]) -> Trials:
    if not parts:
        from .store import _empty
        return _empty()
    return Trials(*(np.concatenate([getattr(p, f) for p in parts]) for f in
                    ("index", "pose", "success", "epsilon", "round", "reason", "log_proposal")))


def _previous_seconds(store: TrialStore | None) -> dict[int, float]:
    """Seconds of the rounds a previous (interrupted) process finished, from its summary."""
    if store is None:
        return {}
    try:
        old = json.loads((store.root / "summary.json").read_text())
        return {int(r["round"]): float(r["seconds"]) for r in old.get("rounds", [])}
    except (OSError, ValueError, KeyError, TypeError):
        return {}


def _write_summary(store: TrialStore, config: dict, summaries, learned, result=None) -> None:
    body = {"config": config, **(result.summary() if result is not None else
                                 {"rounds": [r.to_dict() for r in summaries], "complete": False})}
    if result is not None:
        body["complete"] = True
    atomic_write_text(store.root / "summary.json", json.dumps(body, indent=2))
