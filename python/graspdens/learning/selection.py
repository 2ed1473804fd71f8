"""Which candidate part to transfer to a novel object (stage iv of thesis Section 5.4.2; beyond
the thesis' Eq. 5.6). docs/generalization.md, "Part selection", has the method and measurements.

Every criterion here uses only what a robot has before it touches the novel object: the library
objects (visual models, learned densities, and grasp *trials on library objects*, which are known
and explored) and the novel object's visual model. None runs a trial on the novel object; one
(``rehearsed``) runs trials on a body rebuilt from its visual model.

* :func:`executed_transfer` — the transfer stage v executes, as one function: Eq. 5.7 with each
  part's alignment refined by upright ICP (:func:`~.refine.refine_alignment`, ``upright=True``)
  and every grasp settled along its approach (:func:`~.settle.settled_density`); or Eq. 5.4 as
  the thesis writes it (``refined=False``). The criteria below score *this* density, not Eq. 5.4's
  raw ``h`` (which the thesis' generality scores).
* :func:`refined_generality` — Eq. 5.5–5.6 on the executed transfer: the mean over the library
  objects other than the part's source of ``f = ∫ √(h̃ o_g)``, ``h̃`` the refined and settled
  transferred density, both at the comparison kernels.
* :func:`library_trials` — generality by trials: the executed transfer's grasps simulated on each
  library object other than the part's source, ``n_trials`` each; the success rate, with the
  trial counts (they are part of the experiment's budget).
* :func:`visual_fit` — the part's fit to the novel object's visual model at its refined poses:
  ``coverage`` = the weight of the part's visual points that have a model point within ``tol``
  (2 mm) with normals within 30°, averaged over the refined poses by their weights (the mixture
  the transferred grasps are drawn from); ``residual`` = the RMS point-to-plane distance of the
  covered points (m).
* :func:`visual_rehearsal` — the executed transfer onto the novel object's visual model, its
  grasps simulated on the body :func:`~graspdens.grasp.visual_body.body_from_visual_model` rebuilds
  from that visual model: the robot rehearsing the part's grasps on what it sees (the finger
  contacts on the seen surface, which coverage does not model).
"""
from __future__ import annotations

import math
import zlib
from dataclasses import dataclass
from typing import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from ..density import R3S2Density, SE3Density
from .generality import Estimate, bhattacharyya
from .initial import check_bandwidth_pair, check_count, check_positive, check_seed, check_visual_model
from .parts import LearnedObject, Part
from .refine import refine_alignment
from .settle import settled_density
from .transfer import DEFAULT_C, NoAlignmentError, PartAlignment, align_part, alignment_mixture

__all__ = ["FIT_MAX_ANGLE", "FIT_MIN_POINTS", "FIT_TOLERANCE", "SELECTION_VERSION", "SELECTIONS", "TransferOutcome", "VisualFit", "executed_transfer",
           "library_alignments", "library_trials", "refined_alignment_of", "refined_generality", "selection_value", "visual_fit",
           "visual_rehearsal"]

#: Selection criteria of the experiment's stage iv (``--selection``): ``generality`` = Eq. 5.6 as
#: the thesis writes it (Eq. 5.4's raw h); ``refined`` = Eq. 5.6 on the executed transfer;
#: ``trials`` = success of the executed transfer simulated on the library objects; ``fit`` = the
#: part's visual coverage of the novel object; ``trials_fit`` = trials × coverage; ``covered`` =
#: coverage × √(the part's visual particles), the covered surface rather than its fraction;
#: ``rehearsed`` = success of the executed transfer simulated on the body rebuilt from the novel
#: object's visual model (:func:`visual_rehearsal`).
SELECTIONS = ("generality", "refined", "trials", "fit", "trials_fit", "covered", "rehearsed")
#: Version of the criteria's definitions (recorded by the experiment; 2: parts with fewer than
#: FIT_MIN_POINTS visual particles score 0 under ``fit`` and ``trials_fit``).
SELECTION_VERSION = 2
#: Fewest visual particles for a part's coverage to count: a handful of points passes the 2 mm /
#: 30° test by chance on any smooth surface (a 6-point, 7 mm part covered 87 % of its points on the
#: goblet and transferred at 0 %); with n points a coverage's standard error is up to 0.5/√n
#: (0.09 at 30), the scale of the differences between candidates (docs/generalization.md).
FIT_MIN_POINTS = 30
#: A part's visual point is covered by a model point within this distance (m) ...
FIT_TOLERANCE = 0.002
#: ... whose normal is within this angle (rad) of the point's.
FIT_MAX_ANGLE = math.radians(30.0)


def _derived(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([check_seed(seed), *keys]).generate_state(1, dtype=np.uint64)[0] % 2**63)


def _object_seed(seed: int, name: str) -> int:
    """The seed of a part's transfer onto library object ``name`` (independent of the library's order)."""
    return _derived(seed, 11, zlib.crc32(name.encode("utf-8")))


def _options(options: Mapping | None) -> tuple[dict, dict]:
    """``options`` = ``{"align": {align_part kwargs}, "refine": {refine_alignment kwargs}}``."""
    if options is None:
        return {}, {}
    if not isinstance(options, Mapping) or not set(options) <= {"align", "refine"}:
        raise ValueError(f"transfer options must be a mapping with keys 'align' and/or 'refine', got {options!r}")
    return dict(options.get("align", {})), dict(options.get("refine", {}))


def _aligned(part: Part, visual_model: R3S2Density, c: float, part_seed: int, refined: bool,
             options: Mapping | None) -> PartAlignment:
    align_opts, refine_opts = _options(options)
    al = align_part(part, visual_model, c=c, seed=part_seed, **align_opts)
    if not refined:
        return al
    return refine_alignment(al, visual_model, **{"upright": True, "seed": part_seed, **refine_opts})


def refined_alignment_of(part: Part, visual_model: R3S2Density, *, c: float = DEFAULT_C, seed: int = 0,
                         refined: bool = True, options: Mapping | None = None) -> PartAlignment:
    """``part`` aligned on ``visual_model`` as stage v aligns it (seed streams of
    :func:`~.generalize.generalized_density` for a single part): :func:`~.transfer.align_part`, then,
    with ``refined``, :func:`~.refine.refine_alignment` with ``upright=True``. ``options``:
    ``{"align": {...}, "refine": {...}}``, keyword arguments of those two (sample sizes)."""
    return _aligned(part, visual_model, c, _derived(seed, 100), refined, options)


def executed_transfer(parts: Part | Sequence[Part] | Sequence[PartAlignment], visual_model: R3S2Density, *,
                      bandwidths: tuple[float, float] | None = None, c: float = DEFAULT_C, n: int = 2000,
                      seed: int = 0, settle_seed: int | None = None, refined: bool = True,
                      options: Mapping | None = None) -> SE3Density:
    """The generalisation-based density of ``visual_model``'s object as stage v builds it: Eq. 5.7
    over ``parts`` (given best first; or their alignments, from :func:`refined_alignment_of`, to
    reuse them), ``n`` particles at ``bandwidths`` (σ_t m, σ_r rad; None: the first part's grasp
    kernels), with ``refined`` each alignment refined by upright ICP and every grasp settled along
    its approach (seed ``settle_seed``, default derived from ``seed``); ``options`` as in
    :func:`refined_alignment_of`. With one part and the same
    ``seed`` the density equals :func:`~.generalize.generalized_density` ``([part], ...)``'s
    (refined: ``refine={"upright": True}``) followed by the same settle.
    """
    check_visual_model(visual_model)
    seed = check_seed(seed)
    items = [parts] if isinstance(parts, (Part, PartAlignment)) else list(parts)
    if not items:
        raise ValueError("parts is empty: a transfer needs at least one part")
    if all(isinstance(p, PartAlignment) for p in items):
        alignments = items
    elif all(isinstance(p, Part) for p in items):
        alignments = []
        for i, p in enumerate(items):
            try:
                alignments.append(_aligned(p, visual_model, c, _derived(seed, 100 + i), refined, options))
            except NoAlignmentError:
                if len(items) == 1:
                    raise
        if not alignments:
            raise NoAlignmentError(f"none of the {len(items)} parts aligned with the visual model")
    else:
        raise TypeError(f"parts must be all Part or all PartAlignment, got {sorted({type(p).__name__ for p in items})}")
    h = alignment_mixture(alignments, n_particles=check_count(n, "n", hi=1_000_000), seed=seed)
    if bandwidths is not None:
        t, r = check_bandwidth_pair(bandwidths, "bandwidths")
        h = h.with_bandwidths(position_bandwidth=t, orientation_bandwidth=r)
    if refined:
        h = settled_density(h, visual_model, seed=_derived(seed, 6) if settle_seed is None else check_seed(settle_seed))
    return h


@dataclass(frozen=True)
class TransferOutcome:
    """Simulated trials of a part's executed transfer on one library object ``name`` (or on the
    body rebuilt from the novel object's visual model, ``"visual body"``)."""

    name: str
    trials: int
    successes: int

    @property
    def rate(self) -> float:
        return self.successes / self.trials if self.trials else 0.0


def _others(part: Part, library: Sequence[LearnedObject]) -> list[LearnedObject]:
    if not isinstance(part, Part):
        raise TypeError(f"part must be a Part, got {type(part).__name__}")
    lib = list(library)
    for o in lib:
        if not isinstance(o, LearnedObject):
            raise TypeError(f"library must hold LearnedObject instances, got {type(o).__name__}")
    others = [o for o in lib if o.name != part.source]
    if not others:
        raise ValueError(f"the library holds no object other than the part's own ({part.source!r})")
    return others


def _alignment_on(part: Part, o: LearnedObject, alignments: Mapping[str, PartAlignment | None] | None,
                  *, c: float, seed: int, refined: bool) -> PartAlignment | None:
    """The given alignment of ``part`` on ``o`` (from :func:`library_alignments`), else a fresh
    one with ``seed``; None where the part aligns nowhere on ``o``."""
    if alignments is not None and o.name in alignments:
        return alignments[o.name]
    try:
        return refined_alignment_of(part, o.visual, c=c, seed=seed, refined=refined)
    except NoAlignmentError:
        return None


def library_alignments(part: Part, library: Sequence[LearnedObject], *, c: float = DEFAULT_C,
                       seed: int = 0, refined: bool = True,
                       options: Mapping | None = None) -> dict[str, PartAlignment | None]:
    """``part``'s refined alignment (:func:`refined_alignment_of`) on each object of ``library``
    other than its source, by name (None where nothing aligned), with the seeds that
    :func:`refined_generality` and :func:`library_trials` use: compute once, pass to both."""
    out: dict[str, PartAlignment | None] = {}
    for o in _others(part, library):
        try:
            out[o.name] = refined_alignment_of(part, o.visual, c=c, seed=_object_seed(seed, o.name), refined=refined,
                                               options=options)
        except NoAlignmentError:
            out[o.name] = None
    return out


def refined_generality(part: Part, library: Sequence[LearnedObject], *, c: float = DEFAULT_C, seed: int = 0,
                       n: int = 2000, n_samples: int = 2000, refined: bool = True,
                       alignments: Mapping[str, PartAlignment | None] | None = None) -> Estimate:
    """Eq. 5.6 on the executed transfer: the mean over ``library``'s objects other than
    ``part.source`` of ``f(h̃, o_g)`` (Eq. 5.5, :func:`~.generality.bhattacharyya`, ``n_samples``
    draws), ``h̃`` = :func:`executed_transfer` of ``part`` onto the object at the part's (comparison)
    kernels (``refined=False``: Eq. 5.4's h, as stage v's ``thesis`` transfer). ``alignments`` (by
    object name, from :func:`library_alignments`; None = nothing aligned) reuses the alignments.
    A part that aligns nowhere on an object scores 0 there. Standard error ``√(Σ se²)/N``."""
    values, errors = [], []
    for o in _others(part, library):
        s = _object_seed(seed, o.name)
        al = _alignment_on(part, o, alignments, c=c, seed=s, refined=refined)
        if al is None:
            values.append(0.0)
            errors.append(0.0)
            continue
        h = executed_transfer([al], o.visual, n=n, seed=s, refined=refined)
        e = bhattacharyya(h, o.grasp, n_samples=n_samples, seed=_derived(s, 2))
        values.append(e.value)
        errors.append(e.stderr)
    return Estimate(float(np.mean(values)), float(np.sqrt(np.sum(np.square(errors))) / len(values)), n_samples)


def library_trials(part: Part, library: Sequence[LearnedObject], simulate: Callable[[str, NDArray[np.float64]], NDArray[np.bool_]],
                   *, bandwidths: tuple[float, float], n_trials: int = 100, c: float = DEFAULT_C, seed: int = 0,
                   n: int = 2000, refined: bool = True,
                   alignments: Mapping[str, PartAlignment | None] | None = None) -> list[TransferOutcome]:
    """Generality by trials: ``n_trials`` grasps drawn from :func:`executed_transfer` of ``part``
    onto each object of ``library`` other than its source (kernels ``bandwidths``, the
    execution kernels), run by ``simulate(object name, poses (m, 7)) → successes (m,) bool``.
    A part that aligns nowhere on an object records 0 trials there (rate 0)."""
    n_trials = check_count(n_trials, "n_trials", hi=1_000_000)
    out = []
    for o in _others(part, library):
        s = _object_seed(seed, o.name)
        al = _alignment_on(part, o, alignments, c=c, seed=s, refined=refined)
        if al is None:
            out.append(TransferOutcome(o.name, 0, 0))
            continue
        h = executed_transfer([al], o.visual, bandwidths=bandwidths, n=n, seed=s, refined=refined)
        ok = np.asarray(simulate(o.name, h.sample(n_trials, seed=_derived(s, 3))), dtype=bool)
        if ok.shape != (n_trials,):
            raise ValueError(f"simulate returned shape {ok.shape}, expected ({n_trials},)")
        out.append(TransferOutcome(o.name, n_trials, int(ok.sum())))
    return out


def visual_rehearsal(alignment: PartAlignment, visual_model: R3S2Density,
                     simulate: Callable[[NDArray[np.float64]], NDArray[np.bool_]], *, bandwidths: tuple[float, float],
                     n_trials: int = 100, c: float = DEFAULT_C, seed: int = 0, settle_seed: int | None = None,
                     draw_seed: int | None = None, n: int = 2000, refined: bool = True) -> TransferOutcome:
    """Rehearsal of a part on the novel object's visual model: ``n_trials`` grasps drawn (seed
    ``draw_seed``, default derived from ``seed``) from :func:`executed_transfer` of ``alignment``
    (from :func:`refined_alignment_of`, same ``seed``) onto ``visual_model`` — with one part, the
    density stage v would execute — at the execution kernels ``bandwidths``, run by
    ``simulate(poses (m, 7)) → successes (m,) bool``, a simulator of the body rebuilt from
    ``visual_model`` (:func:`~graspdens.grasp.visual_body.body_from_visual_model`). The outcome is
    named ``"visual body"``: these trials touch no real object."""
    if not isinstance(alignment, PartAlignment):
        raise TypeError(f"alignment must be a PartAlignment, got {type(alignment).__name__}")
    n_trials = check_count(n_trials, "n_trials", hi=1_000_000)
    h = executed_transfer([alignment], visual_model, bandwidths=bandwidths, c=c, n=n, seed=seed,
                          settle_seed=settle_seed, refined=refined)
    draws = h.sample(n_trials, seed=_derived(seed, 9) if draw_seed is None else check_seed(draw_seed))
    ok = np.asarray(simulate(draws), dtype=bool)
    if ok.shape != (n_trials,):
        raise ValueError(f"simulate returned shape {ok.shape}, expected ({n_trials},)")
    return TransferOutcome("visual body", n_trials, int(ok.sum()))


@dataclass(frozen=True)
class VisualFit:
    """Fit of a part's visual points to a visual model at its refined poses: ``coverage`` ∈ [0, 1]
    (weight-averaged over the poses), ``best_coverage`` at the heaviest pose, ``residual`` (m,
    RMS point-to-plane distance of the covered points, weight-averaged; nan if none covered)."""

    coverage: float
    best_coverage: float
    residual: float


def visual_fit(alignment: PartAlignment, visual_model: R3S2Density, *, tol: float = FIT_TOLERANCE,
               max_angle: float = FIT_MAX_ANGLE, top: int = 64) -> VisualFit:
    """How much of ``alignment.part``'s visual model lies on ``visual_model`` at the ``top``
    heaviest poses of ``alignment`` (module docstring). Cheap: one kd-tree query per pose."""
    from ..conventions import matrix_from_quat

    if not isinstance(alignment, PartAlignment):
        raise TypeError(f"alignment must be a PartAlignment, got {type(alignment).__name__}")
    model = check_visual_model(visual_model)
    tol = check_positive(tol, "tol (m)", hi=1.0)
    max_angle = check_positive(max_angle, "max_angle (rad)", hi=math.pi)
    top = check_count(top, "top", hi=100_000)
    lw = alignment.log_weights
    finite = np.flatnonzero(np.isfinite(lw))
    if len(finite) == 0:
        return VisualFit(0.0, 0.0, float("nan"))
    order = finite[np.argsort(-lw[finite], kind="stable")][:top]
    w = np.exp(lw[order] - lw[order[0]])
    w /= w.sum()
    part = alignment.part
    pts, nrm, pw = part.visual.positions, part.visual.particles[:, 3:], part.visual.weights / part.visual.weights.sum()
    tree = cKDTree(model.positions)
    tgt_n = model.particles[:, 3:]
    min_cos = math.cos(max_angle)
    cover, resid = np.empty(len(order)), np.full(len(order), np.nan)
    for j, i in enumerate(order):
        rot = matrix_from_quat(alignment.poses[i, 3:])
        p = pts @ rot.T + alignment.poses[i, :3]
        n_ = nrm @ rot.T
        dist, idx = tree.query(p, distance_upper_bound=tol)
        ok = np.isfinite(dist)
        ok[ok] &= np.einsum("ij,ij->i", n_[ok], tgt_n[idx[ok]]) >= min_cos
        cover[j] = float(pw[ok].sum())
        if ok.any():
            plane = np.einsum("ij,ij->i", p[ok] - model.positions[idx[ok]], tgt_n[idx[ok]])
            resid[j] = float(np.sqrt(np.sum(pw[ok] * plane**2) / pw[ok].sum()))
    has = np.isfinite(resid)
    residual = float(np.sum(w[has] * resid[has]) / w[has].sum()) if has.any() else float("nan")
    return VisualFit(float(np.sum(w * cover)), float(cover[0]), residual)


def selection_value(record: Mapping, selection: str) -> float:
    """The score a part record of the experiment is ranked by under ``selection`` (larger is
    better): ``generality`` (Eq. 5.6), ``refined`` (:func:`refined_generality`), ``trials`` (the
    pooled success rate of :func:`library_trials`), ``fit`` (:func:`visual_fit`'s coverage on the
    novel object; 0 for a part of fewer than :data:`FIT_MIN_POINTS` visual particles,
    ``record["visual_particles"]``), ``trials_fit`` (their product), ``covered`` (that coverage
    × √(visual particles): a small part covers a smooth surface by chance — its coverage of n
    points has a standard error up to 0.5/√n — so the fraction alone favours tiny parts; the
    square root weighs how much surface is covered without letting the largest parts, which
    cover little, win on size), ``rehearsed`` (the success rate of :func:`visual_rehearsal`,
    ``record["selection"]["rehearsal"]``)."""
    if selection not in SELECTIONS:
        raise ValueError(f"selection must be one of {', '.join(SELECTIONS)}, got {selection!r}")
    if selection == "generality":
        return float(record["generality"])
    sel = record.get("selection")
    if not isinstance(sel, Mapping):
        raise ValueError(f"part record {record.get('index')} has no selection scores (needed for {selection!r})")
    try:
        if selection == "refined":
            return float(sel["refined_generality"])
        if selection == "rehearsed":
            rehearsal = sel["rehearsal"]
            return rehearsal["successes"] / rehearsal["trials"] if rehearsal["trials"] else 0.0
        if selection == "trials" or selection == "trials_fit":
            trials = sum(o["trials"] for o in sel["library_trials"].values())
            rate = sum(o["successes"] for o in sel["library_trials"].values()) / trials if trials else 0.0
            if selection == "trials":
                return rate
        n_visual = int(record["visual_particles"])
        coverage = float(sel["fit"]["coverage"]) if n_visual >= FIT_MIN_POINTS else 0.0
        if selection == "covered":
            return coverage * math.sqrt(n_visual)
        return coverage if selection == "fit" else rate * coverage
    except KeyError as exc:
        raise ValueError(f"part record {record.get('index')} has no {exc.args[0]!r} score (needed for "
                         f"{selection!r})") from None
