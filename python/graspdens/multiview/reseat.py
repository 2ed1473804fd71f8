"""Reseating assembled views against the union of the others (the last step of the assembly).

The assembly (:mod:`.assembly`) can only place a view where some *pair* hypothesis puts it, and
a pair sees little: on a body of revolution a view's right turn relative to one other view is
often missing from that pair's hypotheses, because wrong turns overlap a cylinder more and the
pair's polish budget goes to them (mug, seed 3, ``docs/views.md``: view 5 ended 140° off with
every one of its pairwise conflicts just under the limit). The union of all other views is far
better evidence. So each assembled view, the most contradicted first, is

1. **probed**: its placement turned about the axis of revolution of the *others'* union
   (:func:`.revolution.turn_probes`, every ``360° / turns`` step, with and without a flip
   across the axis), each probe refined by a coarse ICP pass (a two-voxel grid of the view,
   pairs within 2 voxels) against that union;
2. **scored**: by the sum of its free-space conflicts with every other member
   (:func:`.measures.pair_free_space`, the quantity the assembly's repair minimises), a probe
   dropped as soon as one conflict exceeds the limit or the sum exceeds the current one;
3. **polished and tested**: the ``polish`` least contradicted probes get narrow ICP passes and
   the fit test against the union (overlap, rms, every conflict within the limit);
4. **moved** when the best one is a different placement whose conflict sum is lower than the
   current one by more than :data:`MARGIN` per other member (sensor noise at silhouettes
   leaves 0.001–0.005 per pair at the truth).

Rounds repeat while a view moves (a wrong view raises its neighbours' conflicts too).

These are stages of :func:`.fusion.learn_model` and :func:`.assembly.assemble`; called directly,
they refuse bad settings by name.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from .icp import icp_point_to_plane
from .measures import View, moved, overlap_rms, pair_free_space
from .pairwise import same_placement
from .revolution import fit_revolution_axis, turn_probes

__all__ = ["reseat", "seat", "complete", "check_settings", "MARGIN"]

#: A move must lower a view's summed conflict by this much per other member.
MARGIN = 1e-3


def check_settings(limits, **counts) -> None:
    """Refuse a ``limits`` that is not ``(min_overlap in (0, 1], max_rms > 0, max_free_space in
    [0, 1])`` and any count (``turns``, ``polish``, ``rounds``, ...) that is not an int in
    [0, 360] (``polish`` and ``rounds`` at least 1)."""
    try:
        min_overlap, max_rms, max_free = (float(x) for x in limits)
    except (TypeError, ValueError):
        raise ValueError(f"limits must be (min_overlap, max_rms, max_free_space), got {limits!r}") from None
    if not (0.0 < min_overlap <= 1.0 and max_rms > 0.0 and 0.0 <= max_free <= 1.0):
        raise ValueError(f"limits must be (min_overlap in (0, 1], max_rms > 0 m, max_free_space in [0, 1]), "
                         f"got {limits!r}")
    for name, val in counts.items():
        lo = 0 if name == "turns" else 1
        if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or not lo <= val <= 360:
            raise ValueError(f"{name} must be an int in [{lo}, 360], got {val!r}")


def _conflict_sum(view: View, placed, others, views, pose, voxel, limit, bound=np.inf):
    """Sum of ``view``'s pair conflicts at ``placed`` with ``others``, or None once one pair
    exceeds ``limit`` or the sum exceeds ``bound``."""
    total = 0.0
    for u in others:
        c = pair_free_space(view, views[u], np.linalg.inv(pose[u]) @ placed, voxel)
        total += c
        if c > limit or total > bound:
            return None
    return total


def _union(views, pose, others, voxel):
    """Half-voxel grid of the others' points and normals (set frame) and its kd-tree."""
    from .. import visual

    moved_all = [moved(pose[u], views[u].fine, views[u].fine_normals) for u in others]
    pts = np.vstack([p for p, _ in moved_all])
    nrm = np.vstack([n for _, n in moved_all])
    fine, fine_n = visual.voxel_downsample(pts, voxel / 2, nrm)
    return fine, fine_n, cKDTree(fine)


def seat(view: View, views, pose, others, voxel, limits, start, *, turns: int = 24, polish: int = 3,
         bound: float = np.inf, exclude=None, cap: float | None = None):
    """Least contradicted placement of ``view`` among ``start`` and its turns about the axis of
    the union of ``others`` (placed by ``pose``): ``(conflict sum, 4 × 4)``, or None when no
    placement passes the fit test with every pair conflict within ``cap`` (default: the limit,
    ``limits[2]``; probes are screened at twice that) and the sum below ``bound``.
    ``exclude``: a placement not to return (the current one)."""
    from .. import visual

    check_settings(limits, turns=turns, polish=polish)
    cap = limits[2] if cap is None else cap
    fine, fine_n, tree = _union(views, pose, others, voxel)
    axis = fit_revolution_axis(fine, fine_n)
    placed = view.fine @ start[:3, :3].T + start[:3, 3]
    centroid = view.fine.mean(axis=0)
    # Probes are screened on a two-voxel grid of the view (a quarter of its one-voxel points).
    sparse, sparse_n = visual.voxel_downsample(view.points, 2.0 * voxel, view.normals)
    scored = []
    for probe in [start] + turn_probes(placed, axis, start, turns):
        r = icp_point_to_plane(sparse, sparse_n, fine, fine_n, probe, max_distance=2.0 * voxel,
                               iterations=8, tree=tree)
        if r.inlier_fraction < 0.5 * limits[0]:
            continue
        if exclude is not None and same_placement(r.matrix, exclude, centroid, voxel):
            continue
        if any(same_placement(r.matrix, m, centroid, voxel) for _, m in scored):
            continue
        total = _conflict_sum(view, r.matrix, others, views, pose, voxel, 2.0 * cap, bound)
        if total is not None:
            scored.append((total, r.matrix))
    scored.sort(key=lambda s: s[0])
    best = None
    for _, m in scored[:polish]:
        for dmax in (1.0, 0.5):
            m = icp_point_to_plane(view.fine, view.fine_normals, fine, fine_n, m, max_distance=dmax * voxel,
                                   iterations=20, tree=tree).matrix
        overlap, rms = overlap_rms(view, m, tree, fine, fine_n, voxel)
        if overlap < limits[0] or rms > limits[1]:
            continue
        if exclude is not None and same_placement(m, exclude, centroid, voxel):
            continue
        total = _conflict_sum(view, m, others, views, pose, voxel, cap, bound if best is None else best[0])
        if total is not None:
            best = (total, m)
    return best


def complete(views: dict[int, View], hyps, pose: dict[int, np.ndarray], order: list[int], voxel: float, limits,
             *, turns: int = 24, polish: int = 3, force: bool = False) -> tuple[dict[int, np.ndarray], list[int]]:
    """The set ``order`` (poses ``pose``) with the views outside it seated where they fit: each
    outside view starts from its best pair hypothesis with a member (``hyps[(v, u)]``, most
    mutual overlap), composed with the member's pose, and is seated (:func:`seat`) among that
    placement's turns about the members' axis; passes repeat while a view joins. ``force``:
    seat them where they are least contradicted even beyond the free-space limit (a wrong
    member may be what contradicts them; :func:`reseat` then moves whichever is wrong)."""
    check_settings(limits, turns=turns, polish=polish)
    pose, order = dict(pose), list(order)
    if turns == 0:
        return pose, order
    joined = True
    while joined:
        joined = False
        for v in views:
            if v in pose:
                continue
            proposals = [(h.mutual, pose[u] @ h.matrix) for u in order for h in hyps.get((v, u), ())]
            if not proposals:
                continue
            start = max(proposals, key=lambda p: p[0])[1]
            found = seat(views[v], views, pose, order, voxel, limits, start, turns=turns, polish=polish,
                         cap=np.inf if force else None)
            if found is not None:
                pose[v] = found[1]
                order.append(v)
                joined = True
    return pose, order


def reseat(views: dict[int, View], pose: dict[int, np.ndarray], order: list[int], voxel: float, limits,
           *, turns: int = 24, polish: int = 3, rounds: int = 2, cap: float | None = None,
           trace: list | None = None) -> dict[int, np.ndarray]:
    """Poses (4 × 4, view → frame of the set) after reseating the members of ``order``.

    ``views``: every view by index; ``pose``: the assembly's poses (not modified);
    ``limits``: ``(min_overlap, max_rms, max_free_space)``; ``turns``: probe steps about the
    axis; ``polish``: probes refined and tested per view; ``cap``: largest pair conflict a new
    placement may have (default: the limit; ``inf`` for a descent on the summed conflict
    alone); ``trace``: if given, each move is appended as a dict (``reseated`` view, conflict
    sum ``before`` and ``after``)."""
    check_settings(limits, turns=turns, polish=polish, rounds=rounds)
    pose = dict(pose)
    if len(order) < 3 or turns == 0:
        return pose   # a pair has nothing beyond its own hypotheses
    for _ in range(rounds):
        sums = {v: _conflict_sum(views[v], pose[v], [u for u in order if u != v], views, pose, voxel, np.inf)
                for v in order}
        moved_any = False
        for v in sorted(order, key=lambda v: -sums[v]):
            others = [u for u in order if u != v]
            # Until a view moves, the sums measured for the order are current.
            now = _conflict_sum(views[v], pose[v], others, views, pose, voxel, np.inf) if moved_any else sums[v]
            found = seat(views[v], views, pose, others, voxel, limits, pose[v], turns=turns, polish=polish,
                         bound=now, exclude=pose[v], cap=cap)
            if found is not None and found[0] < now - MARGIN * len(others):
                pose[v] = found[1]
                moved_any = True
                if trace is not None:
                    trace.append({"reseated": v, "before": now, "after": found[0]})
        if not moved_any:
            break
    return pose
