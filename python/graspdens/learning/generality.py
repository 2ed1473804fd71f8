"""How well a part predicts the grasps of other objects (thesis Eq. 5.5–5.6, SPEC §7).

* Eq. 5.5 — ``f(p, o) = ∫ √(h o_g) dx``, the Bhattacharyya coefficient of the transferred
  density ``h`` (:func:`graspdens.learning.transfer.transfer_density`) and the object's learned
  grasp density ``o_g``, both *normalised* on R³ × S³. Estimated (:func:`bhattacharyya`) by
  ``(1/N) Σ √(o_g(xᵢ)/h(xᵢ))``, ``xᵢ ~ h``: each term has mean ``f`` and second moment
  ``∫ o_g = 1``, so the standard error is ``√((1 − f²)/N)`` at most, reported from the sample.
* Eq. 5.6 — the generality ``m(p, L)``: the mean of ``f(p, o)`` over the objects of ``L`` other
  than the part's own (:func:`generality`), its standard error ``√(Σ se²)/(N − 1)``.

A part that no sampled pose aligns with an object (:class:`~.transfer.NoAlignmentError`)
predicts nothing there: ``f = 0`` exactly.
"""
from __future__ import annotations

import zlib
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
from numpy.typing import NDArray

from ..density import R3S2Density, SE3Density
from .initial import check_count, check_seed
from .parts import LearnedObject, Part
from .transfer import DEFAULT_C, NoAlignmentError, align_part, alignment_mixture

__all__ = ["Estimate", "Generality", "PairScore", "bhattacharyya", "generality", "rank_parts", "part_object_score"]


@dataclass(frozen=True)
class Estimate:
    """A Monte Carlo estimate: ``value`` ± ``stderr`` (one standard error) from ``n`` draws."""

    value: float
    stderr: float
    n: int


def bhattacharyya(h: SE3Density | R3S2Density, g: SE3Density | R3S2Density, *, n_samples: int = 2000,
                  seed: int = 0) -> Estimate:
    """``∫ √(h g)`` of the normalised densities (Eq. 5.5) from ``n_samples`` draws of ``h``.

    Both densities use their default evaluation (kd-tree truncation, bias ≤ ``truncation_bound``
    relative), and an exact linear scan at the draws where the truncated ``h`` reads 0."""
    if not isinstance(h, (SE3Density, R3S2Density)):
        raise TypeError(f"h must be an SE3Density or R3S2Density, got {type(h).__name__}")
    if type(g) is not type(h):
        raise TypeError(f"h and g must be densities of the same space, got {type(h).__name__} and {type(g).__name__}")
    n = check_count(n_samples, "n_samples", lo=2, hi=10_000_000)
    x = h.sample(n, seed=check_seed(seed))
    hx = h.evaluate(x, normalized=True)
    gx = g.evaluate(x, normalized=True)
    # A draw beyond h's kd-tree cutoff reads 0: evaluate both densities exactly there.
    far = hx <= 0
    if far.any():
        hx[far] = h.evaluate(x[far], normalized=True, method="linear")
        gx[far] = g.evaluate(x[far], normalized=True, method="linear")
    terms = np.sqrt(gx / hx)
    return Estimate(float(terms.mean()), float(terms.std(ddof=1) / np.sqrt(n)), n)


@dataclass(frozen=True)
class PairScore:
    """``f(p, o)`` for one object ``name``, with the alignment's effective sample size ``ess``
    (0 when nothing aligned) and the part's maximum-likelihood pose ``best_pose`` there."""

    name: str
    score: Estimate
    ess: float
    best_pose: NDArray[np.float64] | None


@dataclass(frozen=True)
class Generality:
    """``m(p, L)`` (Eq. 5.6) of ``part``: ``value`` ± ``stderr`` and the scores per object."""

    part: Part
    value: float
    stderr: float
    per_object: dict[str, PairScore] = field(default_factory=dict)


def _key(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


def _derived(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([check_seed(seed), *keys]).generate_state(1, dtype=np.uint64)[0] % 2**63)


def part_object_score(part: Part, obj: LearnedObject, *, c: float = DEFAULT_C, n_particles: int = 2000,
                      n_samples: int = 2000, seed: int = 0, **alignment_options) -> PairScore:
    """``f(p, o)`` (Eq. 5.5): the part aligned on ``obj.visual`` (:func:`~.transfer.align_part`
    with ``alignment_options``), ``h`` with ``n_particles`` particles, Bhattacharyya against
    ``obj.grasp`` with ``n_samples`` draws."""
    if not isinstance(part, Part):
        raise TypeError(f"part must be a Part, got {type(part).__name__}")
    if not isinstance(obj, LearnedObject):
        raise TypeError(f"obj must be a LearnedObject, got {type(obj).__name__}")
    try:
        al = align_part(part, obj.visual, c=c, seed=_derived(seed, 0), **alignment_options)
    except NoAlignmentError:
        return PairScore(obj.name, Estimate(0.0, 0.0, 0), 0.0, None)
    h = alignment_mixture([al], n_particles=n_particles, seed=_derived(seed, 1))
    return PairScore(obj.name, bhattacharyya(h, obj.grasp, n_samples=n_samples, seed=_derived(seed, 2)),
                     al.ess, al.best_pose)


def _library(library: LearnedObject | Sequence[LearnedObject]) -> list[LearnedObject]:
    objs = [library] if isinstance(library, LearnedObject) else list(library)
    for o in objs:
        if not isinstance(o, LearnedObject):
            raise TypeError(f"library must hold LearnedObject instances, got {type(o).__name__}")
    names = [o.name for o in objs]
    if len(set(names)) != len(names):
        raise ValueError(f"library has repeated object names: {names}")
    return objs


def generality(part: Part, library: Sequence[LearnedObject], *, c: float = DEFAULT_C, seed: int = 0,
               **score_options) -> Generality:
    """``m(p, L)`` (Eq. 5.6): the mean of ``f(p, o)`` over the objects of ``library`` whose name is
    not ``part.source``. Each object's seed derives from ``seed`` and its name, so the score of a
    pair does not depend on the library's order. ``score_options`` go to :func:`part_object_score`."""
    if not isinstance(part, Part):
        raise TypeError(f"part must be a Part, got {type(part).__name__}")
    others = [o for o in _library(library) if o.name != part.source]
    if not others:
        raise ValueError(f"the library holds no object other than the part's own ({part.source!r}): "
                         f"generality needs at least one other object")
    scores = {o.name: part_object_score(part, o, c=c, seed=_derived(seed, _key(o.name)), **score_options)
              for o in others}
    values = np.array([s.score.value for s in scores.values()])
    errors = np.array([s.score.stderr for s in scores.values()])
    return Generality(part, float(values.mean()), float(np.sqrt(np.sum(errors**2)) / len(values)), scores)


def rank_parts(parts: Sequence[Part], library: Sequence[LearnedObject], *, c: float = DEFAULT_C,
               seed: int = 0, **score_options) -> list[Generality]:
    """The generality of every part (Eq. 5.6), best first (ties keep the parts' order). Part ``i``
    is scored with a seed derived from ``(seed, i)``."""
    ps = list(parts)
    if not ps:
        raise ValueError("parts is empty")
    lib = _library(library)
    out = [generality(p, lib, c=c, seed=_derived(seed, 7, i), **score_options) for i, p in enumerate(ps)]
    order = sorted(range(len(out)), key=lambda i: -out[i].value)
    return [out[i] for i in order]
