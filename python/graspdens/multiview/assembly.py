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
        conflicts = [pair_free_space(self.views[a], self.views[b], np.linalg.inv(pose[b]) @ pose[a], self.voxel)
                     for i, a in enumerate(order) for b in order[i + 1:]]
        return pose, order, conflicts


def assemble(views: Sequence[View], hypotheses: Mapping[tuple[int, int], Sequence[PairHypothesis]],
             voxel: float, max_free_space: float, *, max_seeds: int = 24, per_view: int = 0,
             trace: list | None = None
             ) -> tuple[dict[int, np.ndarray], list[int]]:
    """Poses (4 × 4, view → frame of the set) of the chosen set and its views in joining order.

    ``hypotheses[(a, b)]``: placements of view ``a`` in ``b``'s frame; ``trace``: if given,
    each grown set is appended as a dict (``seed`` ``(a, b, k)``, ``order``, ``score``)."""
    graph = _Graph(views, hypotheses, voxel, max_free_space)
    # Distinctive seeds first: a pair's hypothesis ranked by its lead over the pair's best rival
    # (a cylinder against a cylinder has many rivals as good, a handle against a handle none).
    seeds = []
    for (a, b), hs in graph.hyps.items():
        if a < b:
            for k, h in enumerate(hs):
                rival = max((g.mutual for j, g in enumerate(hs) if j != k), default=0.0)
                seeds.append((h.mutual - rival, h.mutual, a, b, k))
    seeds.sort(reverse=True)
    best = None
    grown = []
    tried = 0
    for _, _, a, b, k in seeds:
        if tried >= max_seeds:
            break
        h = graph.hyps[(a, b)][k]
        # A seed that a grown set already agrees with would grow the same set again.
        if any(a in pose and b in pose and
               same_placement(np.linalg.inv(pose[b]) @ pose[a], h.matrix, graph.centroid[a], voxel)
               for pose in grown):
            continue
        tried += 1
        out = graph.grow(h, per_view)
        if out is None:
            continue
        pose, order, conflicts = out
        grown.append(pose)
        # More views first; then the set whose sensors contradict each other least.
        score = (len(order), -float(np.mean(conflicts)))
        if trace is not None:
            trace.append({"seed": (a, b, k), "order": list(order), "score": score})
        if best is None or score > best[0]:
            best = (score, pose, order)
    if best is None:
        first = views[0].index
        return {first: np.eye(4)}, [first]
    pose, order, conflicts = graph.repair(dict(best[1]), list(best[2]))
    if trace is not None:
        trace.append({"repaired": list(order), "score": (len(order), -float(np.mean(conflicts)))})
    return pose, order
