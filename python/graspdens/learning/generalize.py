"""Generalisation across objects (thesis Chapter 5, SPEC §7): the public face of
:mod:`.parts` (Section 5.3.1), :mod:`.transfer` (Eq. 5.2, 5.4) and :mod:`.generality`
(Eq. 5.5, 5.6), and the initial grasp density of a novel object from the best parts (Eq. 5.7);
and :mod:`.selection`'s criteria for choosing those parts beyond Eq. 5.6.

>>> from graspdens.learning.generalize import LearnedObject, candidate_parts, rank_parts, generalized_density
>>> # library = [LearnedObject.builtin(name, learned_grasp_density) for ...]
>>> # ranked = rank_parts(candidate_parts(library, 100, seed=0), library)
>>> # initial = generalized_density(ranked, novel_visual_model, k=1)

Method and measurements: ``docs/generalization.md``.
"""
from __future__ import annotations

from typing import Mapping, Sequence

import numpy as np

from ..density import R3S2Density, SE3Density
from .generality import Estimate, Generality, PairScore, bhattacharyya, generality, part_object_score, rank_parts
from .initial import check_count, check_seed, check_visual_model
from .refine import refine_alignment
from .selection import (SELECTIONS, TransferOutcome, VisualFit, executed_transfer, library_alignments, library_trials,
                        refined_generality, selection_value, visual_fit)
from .parts import LearnedObject, Part, candidate_parts, max_distance, segment_part
from .transfer import (DEFAULT_C, NoAlignmentError, PartAlignment, align_part, alignment_mixture,
                       part_pose_likelihood, pose_hypotheses, transfer_density)

__all__ = [
    "DEFAULT_C", "Estimate", "Generality", "LearnedObject", "NoAlignmentError", "PairScore", "Part",
    "PartAlignment", "align_part", "alignment_mixture", "bhattacharyya", "candidate_parts", "generality",
    "generalized_density", "max_distance", "part_object_score", "part_pose_likelihood", "rank_parts",
    "pose_hypotheses", "refine_alignment", "segment_part", "transfer_density",
    # Part selection beyond the thesis' Eq. 5.6 (learning/selection.py).
    "SELECTIONS", "TransferOutcome", "VisualFit", "executed_transfer", "library_alignments", "library_trials",
    "refined_generality", "selection_value", "visual_fit",
]


def _best_parts(parts: Sequence[Part | Generality], k: int) -> list[Part]:
    items = list(parts)
    if not items:
        raise ValueError("parts is empty: Eq. 5.7 needs at least one part")
    if all(isinstance(p, Generality) for p in items):
        # Best first; a stable sort keeps the given order among equal scores.
        items = sorted(items, key=lambda g: -g.value)
        chosen = [g.part for g in items[:k]]
    elif all(isinstance(p, Part) for p in items):
        chosen = items[:k]
    else:
        kinds = sorted({type(p).__name__ for p in items})
        raise TypeError(f"parts must be all Part (taken in the given order) or all Generality (ranked by "
                        f"value), got {kinds}")
    if len(chosen) < k:
        raise ValueError(f"k = {k} but only {len(chosen)} parts were given")
    return chosen


def generalized_density(parts: Sequence[Part | Generality], visual_model: R3S2Density, *, k: int = 1,
                        c: float = DEFAULT_C, n: int = 2000, seed: int = 0,
                        refine: bool | Mapping[str, object] = False, **alignment_options) -> SE3Density:
    """Initial grasp density of a novel object (Eq. 5.7), a normalised
    :class:`~graspdens.SE3Density` of ``n`` particles, hand → object frame of ``visual_model``:

        ``h(x; K, o_v) = (1/Z) ∫ Σ_{p∈K} d_v(y; p_v, o_v)^c p_g(x − y) dy``

    ``K`` = the ``k`` best of ``parts``: the first ``k`` of a list of :class:`Part` (give them best
    first), or the ``k`` of highest ``value`` in a list of :class:`Generality` (from
    :func:`rank_parts`). Each part is aligned on ``visual_model`` by importance sampling
    (:func:`align_part` with ``c``, ``alignment_options`` and a seed derived from ``(seed, i)``);
    its share of ``h`` is its ``Z_p = ∫ d_v^c`` (its visual resemblance with the object), and
    ``h``'s particles are the sampled poses composed with the parts' grasp particles
    (:func:`alignment_mixture`), with the parts' common grasp bandwidths. With ``k = 1`` this is
    Eq. 5.4 (:func:`transfer_density`). A part that no sampled pose aligns (every ``d̂_v = 0``)
    gets no share; :class:`NoAlignmentError` if none aligns. ``visual_model`` is R³×S², object frame, metres.

    ``refine`` (beyond the thesis): each part's alignment is refined
    (:func:`~graspdens.learning.refine.refine_alignment`: ICP of its heaviest poses, weights
    ``d̃_v^c`` at fine visual kernels, the part's share kept at ``Z_p``); ``True`` for the
    defaults, or a mapping of that function's keyword arguments.
    """
    k = check_count(k, "k", lo=1, hi=10_000)
    check_visual_model(visual_model)
    seed = check_seed(seed)
    chosen = _best_parts(parts, k)

    if isinstance(refine, Mapping):
        refine_options = dict(refine)
    elif isinstance(refine, (bool, np.bool_)):
        refine_options = {} if refine else None
    else:
        raise TypeError(f"refine must be a bool or a mapping of refine_alignment options, got {type(refine).__name__}")

    def part_seed(i: int) -> int:
        return int(np.random.SeedSequence([seed, 100 + i]).generate_state(1, dtype=np.uint64)[0] % 2**63)

    alignments = []
    for i, p in enumerate(chosen):
        try:
            al = align_part(p, visual_model, c=c, seed=part_seed(i), **alignment_options)
            if refine_options is not None:
                al = refine_alignment(al, visual_model, **{"seed": part_seed(i), **refine_options})
            alignments.append(al)
        except NoAlignmentError:
            if len(chosen) == 1:
                raise
            # A part that nothing aligns has Z_p ≈ 0: no share of h.
    if not alignments:
        raise NoAlignmentError(f"none of the {len(chosen)} parts aligned with the visual model")
    return alignment_mixture(alignments, n_particles=check_count(n, "n", hi=1_000_000), seed=seed)
