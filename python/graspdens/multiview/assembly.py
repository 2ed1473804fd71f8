"""Global choice of view poses from pairwise hypotheses (the view graph of :func:`learn_model`).

Input: for view pairs, the verified placements of :mod:`.pairwise` (several per pair when the
pair alone is ambiguous). Output: one pose per view in a common frame for the largest set of
views that fit together.

A single pair cannot tell a right placement from a wrong turn of a body of revolution (the
wrong one often overlaps more), and greedy joining commits to the first. So the assembly is a
consensus search:

* **grow** a set from a *seed* — one pair hypothesis, placing its two views — by adding one
  view at a time. Each outside view's proposals (a hypothesis between it and a member,
  composed with the member's pose) are ranked by how many members **confirm** them (their own
  hypothesis with the view agrees, :func:`.pairwise.same_placement`: a consistent cycle), then
  by mutual overlap; the ``per_view`` best are tested against every member for free-space
  conflict (:func:`.measures.pair_free_space`: the fraction of points one sensor saw through)
  and dropped if any exceeds ``max_free_space``; of all views' surviving placements the one
  whose worst conflict is least joins;
* **seeds**: every hypothesis, the most distinctive first (its mutual overlap minus that of
  the best other hypothesis of the same pair), except those that a grown set already agrees
  with (they would grow the same set), at most ``max_seeds``;
* **choose** the grown set with the most views, then the smallest mean free-space conflict
  over all its pairs of views. Right placements leave only sensor noise at silhouettes (mean
  0.0014–0.0025, largest single pair 0.005–0.024 over the benchmark objects), while a wrong
  turn of a view puts its distinctive part where other sensors saw empty space — not always
  over the limit for any one pair, but everywhere a little (mean 0.003–0.03 on the mug).

* **complete** up to ``complete_sets`` grown sets whose mean conflict is under half the chosen
  one's: their outside views are seated against the set's union wherever they are least
  contradicted (:func:`.reseat.complete`), the set descends on its summed conflict
  (:func:`.reseat.reseat` without a limit), views still over the limit are dropped, and the
  result competes with the chosen set. A clean set is often small only because a view's right
  pair hypotheses are missing, or because a wrong member is contradicted only by the views it
  keeps out;

* **repair** the chosen set by local search: each view in turn moves to the placement (among
  those its hypotheses with the other members propose) with the least total conflict with all
  of them, and views left out join where they fit; rounds stop when nothing moves.

Agreement between pair hypotheses (consistent cycles) decides the growth order only: counting
agreeing pairs to choose between sets misleads, because an ambiguous pair (a cylinder against
a cylinder) has hypotheses at many turns, one of which agrees with almost any placement.
"""
from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from .measures import View, pair_free_space
from .pairwise import PairHypothesis, same_placement
from .reseat import check_settings, complete, reseat

__all__ = ["assemble"]


class _Graph:
    def __init__(self, views, hypotheses, voxel, max_free_space):
        self.views = {v.index: v for v in views}
        self.voxel = voxel
        self.max_free_space = max_free_space
        self.hyps: dict[tuple[int, int], list[PairHypothesis]] = {}
        for (a, b), hs in hypotheses.items():
            if hs:
                self.hyps[(a, b)] = list(hs)
                self.hyps[(b, a)] = [h.inverse() for h in hs]
        self.centroid = {v.index: v.fine.mean(axis=0) for v in views}

    def agrees(self, a, b, m_ab) -> bool:
        """Whether some hypothesis of (a, b) places ``a`` in ``b``'s frame like ``m_ab``."""
        return any(same_placement(m_ab, h.matrix, self.centroid[a], self.voxel) for h in self.hyps.get((a, b), ()))

    def conflicts(self, v, pose_v, members, pose) -> list[float] | None:
        """Free-space conflicts of ``v`` placed at ``pose_v`` with each member, or None as soon
        as one exceeds the limit."""
        out = []
        for u in members:
            c = pair_free_space(self.views[v], self.views[u], np.linalg.inv(pose[u]) @ pose_v, self.voxel)
            if c > self.max_free_space:
                return None
            out.append(c)
        return out

    def grow(self, seed: PairHypothesis, per_view: int):
        """The set grown from ``seed``: poses, joining order, and the conflict of every pair.

        Each step ranks every outside view's proposals by confirmations, then mutual overlap,
        measures the conflicts of its ``per_view`` best (0: all) with every member (cached: a
        member added later only adds its own), and adds the placement whose worst conflict is
        least. Testing all matters: a right placement of a near-symmetric body often has less
        overlap than several wrong turns."""
        pose = {seed.b: np.eye(4), seed.a: seed.matrix.copy()}
        order = [seed.b, seed.a]
        first = self.conflicts(seed.a, pose[seed.a], [seed.b], pose)
        if first is None:
            return None
        conflicts = list(first)
        cache: dict[tuple, list[float] | None] = {}     # (v, u, k) -> conflicts with order[:len]
        while True:
            best = None
            for v in self.views:
                if v in pose:
                    continue
                proposals = []
                for u in order:
                    for k, h in enumerate(self.hyps.get((v, u), ())):
                        if cache.get((v, u, k), ()) is None:
                            continue            # refused: conflicts with a member
                        placed = pose[u] @ h.matrix
                        confirmations = sum(self.agrees(v, w, np.linalg.inv(pose[w]) @ placed) for w in order)
                        proposals.append((confirmations, h.mutual, u, k, placed))
                proposals.sort(key=lambda p: p[:2], reverse=True)
                for confirmations, _, u, k, placed in proposals[:per_view or None]:
                    known = cache.get((v, u, k), [])
                    more = self.conflicts(v, placed, order[len(known):], pose)
                    if more is None:
                        cache[(v, u, k)] = None
                        continue
                    cache[(v, u, k)] = known + more
                    worst = max(cache[(v, u, k)])
                    if best is None or worst < best[0]:
                        best = (worst, v, placed, cache[(v, u, k)])
            if best is None:
                break
            _, v, placed, found = best
            pose[v] = placed
            order.append(v)
            conflicts += found
        return pose, order, conflicts


    def repair(self, pose, order, rounds: int = 3):
        """Local search after growth: each view in turn (and each view left out) is moved to the
        placement, among those its hypotheses with the other members propose, with the least
        total free-space conflict with all of them (every conflict within the limit); rounds
        stop when nothing moves. The growth order commits early; this undoes it."""
        for _ in range(rounds):
            moved_any = False
            for v in list(self.views):
                others = [u for u in order if u != v]
                if not others:
                    continue
                options = [pose[v]] if v in pose else []
                options += [pose[u] @ h.matrix for u in others for h in self.hyps.get((v, u), ())]
                best, current = None, None
                for i, placed in enumerate(options):
                    found = self.conflicts(v, placed, others, pose)
                    if found is None:
                        continue
                    total = float(np.sum(found))
                    if v in pose and i == 0:
                        current = total
                    if best is None or total < best[0]:
                        best = (total, placed)
                if best is None:
                    continue
                if v not in pose:
                    pose[v] = best[1]
                    order.append(v)
                    moved_any = True
                elif current is None or best[0] < current - 1e-3 * len(others):
                    pose[v] = best[1]
                    moved_any = True
            if not moved_any:
                break
        return pose, order, self.pair_conflicts(pose, order)

    def pair_conflicts(self, pose, order) -> list[float]:
        """Free-space conflict of every pair of views of the set."""
        return [pair_free_space(self.views[a], self.views[b], np.linalg.inv(pose[b]) @ pose[a], self.voxel)
                for i, a in enumerate(order) for b in order[i + 1:]]

    def mean_conflict(self, pose, order) -> float:
        return float(np.mean(self.pair_conflicts(pose, order)))

    def same_set(self, pose_a, pose_b) -> bool:
        """Whether two sets place their common views (at least two) alike, relative to one of them."""
        common = [v for v in pose_a if v in pose_b]
        if len(common) < 2:
            return False
        r = common[0]
        ia, ib = np.linalg.inv(pose_a[r]), np.linalg.inv(pose_b[r])
        return all(same_placement(ia @ pose_a[v], ib @ pose_b[v], self.centroid[v], self.voxel) for v in common[1:])

    def prune(self, pose, order) -> list[int]:
        """``order`` without the views that still conflict with a member beyond the limit: the
        one with the largest summed conflict goes first, until no pair is over."""
        order = list(order)
        c = np.zeros((len(order), len(order)))
        c[np.triu_indices(len(order), 1)] = self.pair_conflicts(pose, order)
        c += c.T
        # Measured once: dropping a view leaves the other pairs' conflicts as they are.
        while len(order) > 2 and c.max() > self.max_free_space:
            worst = int(np.argmax(c.sum(axis=1)))
            order.pop(worst)
            c = np.delete(np.delete(c, worst, axis=0), worst, axis=1)
        return order


def assemble(views: Sequence[View], hypotheses: Mapping[tuple[int, int], Sequence[PairHypothesis]],
             voxel: float, limits, *, max_seeds: int = 24, per_view: int = 0, turns: int = 24,
             complete_sets: int = 3, trace: list | None = None
             ) -> tuple[dict[int, np.ndarray], list[int]]:
    """Poses (4 × 4, view → frame of the set) of the chosen set and its views in joining order.

    ``hypotheses[(a, b)]``: placements of view ``a`` in ``b``'s frame; ``limits``:
    ``(min_overlap, max_rms, max_free_space)``; ``turns``: probe steps of the completion
    (:func:`.reseat.complete`; 0: none); ``complete_sets``: most grown sets completed;
    ``trace``: if given, each grown set is appended as a dict (``seed`` ``(a, b, k)``,
    ``order``, ``score``), each completed one as ``completed``, ``score``."""
    check_settings(limits, turns=turns, max_seeds=max_seeds, complete_sets=complete_sets)
    graph = _Graph(views, hypotheses, voxel, limits[2])
    # Distinctive seeds first: a pair's hypothesis ranked by its lead over the pair's best rival
    # (a cylinder against a cylinder has many rivals as good, a handle against a handle none).
    seeds = []
    for (a, b), hs in graph.hyps.items():
        if a < b:
            for k, h in enumerate(hs):
                rival = max((g.mutual for j, g in enumerate(hs) if j != k), default=0.0)
                seeds.append((h.mutual - rival, h.mutual, a, b, k))
    seeds.sort(reverse=True)
    sets = []
    tried = 0
    for _, _, a, b, k in seeds:
        if tried >= max_seeds:
            break
        h = graph.hyps[(a, b)][k]
        # A seed that a grown set already agrees with would grow the same set again.
        if any(a in pose and b in pose and
               same_placement(np.linalg.inv(pose[b]) @ pose[a], h.matrix, graph.centroid[a], voxel)
               for _, pose, _ in sets):
            continue
        tried += 1
        out = graph.grow(h, per_view)
        if out is None:
            continue
        pose, order, conflicts = out
        # More views first; then the set whose sensors contradict each other least.
        score = (len(order), -float(np.mean(conflicts)))
        if trace is not None:
            trace.append({"seed": (a, b, k), "order": list(order), "score": score})
        sets.append((score, pose, order))
    if not sets:
        first = views[0].index
        return {first: np.eye(4)}, [first]
    best = max(sets, key=lambda s: s[0])
    # A smaller set that contradicts itself far less (under half the mean conflict) may only
    # lack views whose right pair hypotheses are missing, or hold a wrong view that only the
    # missing ones would contradict (mug, seed 5): seat the outside views against its union
    # wherever they are least contradicted, descend on the summed conflict, and drop the views
    # still over the limit.
    cleaner = sorted((s for s in sets if -s[0][1] < -best[0][1] / 2 and len(s[2]) < len(views)),
                     key=lambda s: s[0][1], reverse=True)[:complete_sets]
    done: list[dict] = []
    for score, pose, order in cleaner if turns else ():
        if any(graph.same_set(pose, other) for other in done):
            continue    # grown from another seed, but the same placements: same completion
        done.append(pose)
        pose, order = complete(graph.views, graph.hyps, pose, order, voxel, limits, turns=turns, force=True)
        pose = reseat(graph.views, pose, order, voxel, limits, turns=turns, rounds=3, cap=np.inf)
        order = graph.prune(pose, order)
        score = (len(order), -graph.mean_conflict(pose, order))
        if trace is not None:
            trace.append({"completed": list(order), "score": score})
        if score > best[0]:
            best = (score, pose, order)
    pose, order, conflicts = graph.repair(dict(best[1]), list(best[2]))
    if trace is not None:
        trace.append({"repaired": list(order), "score": (len(order), -float(np.mean(conflicts)))})
    return pose, order
