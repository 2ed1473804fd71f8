"""The generalisation experiment of thesis Section 5.4.2 (i–vi), one resumable run directory.

For the objects ``O`` (default: goblet, mug, teapot, wine glass):

i.   each object's vision-based initial density (:func:`~graspdens.learning.object_initial_density`)
     and an exploration from it (:func:`~graspdens.learning.learn`) → its learned density;
ii.  leave-one-out: for each *novel* object ``o``, the library ``L = O \\ {o}`` of learned objects
     (visual model from the mesh, learned grasp density at the *comparison* bandwidths);
iii. ``parts`` candidate parts cut from ``L`` (Section 5.3.1), each scored by its generality
     ``m(p, L)`` (Eq. 5.6, ``c = 5``);
iv.  the part of highest generality (``k = 1``; ``selection="generality"``, the thesis') — by
     default (``selection="rehearsed"``, beyond the thesis) the part whose transferred grasps
     succeed most often when the robot rehearses them on a body rebuilt from the novel object's
     visual model (:func:`~graspdens.grasp.visual_body.body_from_visual_model`); or another
     criterion of :mod:`graspdens.learning.selection` (visual coverage, library trials, refined
     generality);
v.   ``o``'s generalisation-based initial density from it (Eq. 5.7 = Eq. 5.4 with one part), with
     the *execution* bandwidths (the source object's learned kernels); by default (``transfer =
     "refined"``, beyond the thesis) the part's alignment refined by upright ICP and its grasps
     settled along their approach (:mod:`graspdens.learning.refine`, :mod:`graspdens.learning.settle`);
     optionally (``snap``, beyond the thesis) its approaches turned onto ``o``'s normals (:mod:`.snap`);
vi.  an exploration of ``o`` from that density.

The success rates compared (Table 5.3) are those of the trials drawn from each initial density:
round 0 of the two explorations of each object.

Layout of ``DIR`` (every file written atomically; a rerun skips what exists and resumes the rest)::

    config.json                          the experiment's configuration (a rerun must match it)
    <object>/vision_initial.npz          vision-based initial density (gd.load_density, hand → object)
    <object>/learn/                      exploration from it (a graspdens.learning run directory)
    <object>/parts-<key>/part-NNNN.json  candidate part NNNN of the leave-<object>-out library and
                                         its generality; <key> hashes everything the score depends on
    <object>/selection-<key>/part-NNNN-<component>.json
                                         the other selection criteria's scores of that part (only
                                         with selection != generality): fit, rehearsed, trials, refined
    <object>/generalization_initial.npz  generalisation-based initial density
    <object>/generalization/             exploration from it
    results.json, report.md, figures/    the tables and figures (rewritten by every run)
"""
from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
import zlib
from dataclasses import asdict, dataclass, field
from functools import partial
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from ..density import R3S2Density, SE3Density, load_density
from ..learning.explore import density_fingerprint
from ..learning.generality import Generality, generality
from ..learning.initial import object_initial_density
from ..learning.parts import LearnedObject, Part, candidate_parts
from ..learning.session import learn
from .._atomic import atomic_write_text
from ..learning.store import RunConfigError
from ..learning.transfer import ALIGNMENT_VERSION, DEFAULT_C, NoAlignmentError
from ..learning.refine import REFINE_VERSION
from ..learning.selection import (SELECTION_VERSION, SELECTIONS, executed_transfer, library_alignments, library_trials,
                                  refined_alignment_of, refined_generality, selection_value, visual_fit,
                                  visual_rehearsal)
from .snap import snapped_density

__all__ = ["DEFAULT_OBJECTS", "DEFAULT_PARTS", "DEFAULT_TRIALS", "DEFAULT_ROUNDS", "DEFAULT_EVALUATION",
           "COMPARISON_BANDWIDTHS", "EXECUTION_SCALE", "SELECTIONS", "TRANSFERS", "GeneralizationConfig", "GeneralizationResult", "ObjectRun",
           "run_generalization"]

DEFAULT_OBJECTS = ("goblet", "mug", "teapot", "wine_glass")
#: The thesis scores 100 parts per training triple. Stage iv's rehearsal refines one alignment and
#: runs 100 trials per part (1–8 s), so 40 parts keep the issue's full-count run near 20 minutes on
#: 2 cores; more candidates give a better best one (the teapot's transferable parts are 2 of 40 at
#: seed 0, docs/generalization.md).
#: ``--parts 100`` is the thesis' size.
DEFAULT_PARTS = 40
#: Trials per exploration, split over ``DEFAULT_ROUNDS`` rounds: round 0 (the trials drawn from
#: the initial density, the ones Table 5.3 compares) holds ``trials / rounds`` of them.
DEFAULT_TRIALS = 6000
DEFAULT_ROUNDS = 3
DEFAULT_EVALUATION = 1000
#: Kernels (σ_t m, σ_r rad) of the learned densities when parts are compared (Eq. 5.5): learned
#: kernels are ≈ 1 mm / 0.01 rad, at which almost every transferred density scores f ≈ 0
#: (docs/generalization.md); 1 cm / 0.3 rad are the project's default grasp kernels.
COMPARISON_BANDWIDTHS = (0.01, 0.3)
#: Factor on the selected part's source kernels in the generalisation-based density (when no
#: ``execution_bandwidths`` are given). Its particles are settled grasps, each 1–4 mm from the
#: novel surface; the source's learned kernels (0.75–1.5 mm, 0.0075–0.01 rad) blur them into the
#: surface or off the millimetre-thin success set, so narrower kernels succeed more often
#: (docs/generalization.md, "Execution kernels"). 1 = the source's kernels as learned.
EXECUTION_SCALE = 0.25
_FORMAT = "graspdens.experiment.generalization/1"
#: Stage v's transfer methods: Eq. 5.4 as the thesis writes it, or refined and settled (default).
TRANSFERS = ("thesis", "refined")


@dataclass(frozen=True)
class GeneralizationConfig:
    """What an experiment is (everything its results depend on; worker counts are not).

    ``objects``: at least 3 (a part's generality needs a training object other than its source).
    ``trials``, ``rounds``, ``evaluation``: of each of the ``2·len(objects)`` explorations.
    ``parts``: candidate parts per leave-one-out library. ``c``: Eq. 5.4's exponent. ``k``: parts
    in Eq. 5.7. ``comparison_bandwidths``: (σ_t m, σ_r rad) of the learned densities in Eq. 5.5.
    ``execution_bandwidths``: kernels of the generalisation-based density, None for the learned
    kernels of the selected part's source object times ``execution_scale`` (in (0, 1]; default
    :data:`EXECUTION_SCALE`). ``density_particles``: particles of that
    density. ``score_options``: keyword arguments of
    :func:`~graspdens.learning.generality.part_object_score` (sample sizes of the estimators).
    ``snap``: settle the transferred grasps on the novel object's surface
    (:func:`~.snap.snapped_density`; an extension, not the thesis' method).
    ``transfer``: how stage v moves the selected part's grasps onto the novel object —
    ``"thesis"`` (Eq. 5.4's importance sample as written) or ``"refined"`` (the default, beyond
    the thesis: each heavy pose refined by upright point-to-plane ICP and weighted ``d̃_v^c`` at
    fine visual kernels, :func:`~graspdens.learning.refine.refine_alignment` with
    ``upright=True``; then every grasp settled along its approach to 1–4 mm from the surface,
    :func:`~graspdens.learning.settle.settled_density`). It does not change the ranking.
    ``selection``: stage iv's criterion (:data:`~graspdens.learning.selection.SELECTIONS`):
    ``"rehearsed"`` (the default, beyond the thesis: the success of ``selection_trials`` grasps of
    the part's executed transfer simulated on a body rebuilt from the novel object's visual model,
    :func:`~graspdens.learning.selection.visual_rehearsal`; docs/generalization.md, "Rehearsal on
    the visual model"), ``"covered"`` (the part's visual coverage of the novel object at its
    refined poses × √(its visual particles)), ``"fit"`` (the coverage alone), ``"generality"``
    (Eq. 5.6, the thesis'), ``"refined"`` (Eq. 5.6 on the executed transfer),
    ``"trials"`` (the executed transfer's success simulated on the library objects,
    ``selection_trials`` trials per part and library object — counted in ``results.json``),
    or ``"trials_fit"`` (library trials × coverage).
    ``transfer_options``: ``{"align": {...}, "refine": {...}}``, keyword arguments of
    :func:`~graspdens.learning.transfer.align_part` and :func:`~graspdens.learning.refine.refine_alignment`
    in stage v and the selection criteria (their sample sizes; empty: the defaults).
    """

    objects: tuple[str, ...] = DEFAULT_OBJECTS
    trials: int = DEFAULT_TRIALS
    rounds: int = DEFAULT_ROUNDS
    evaluation: int = DEFAULT_EVALUATION
    parts: int = DEFAULT_PARTS
    seed: int = 0
    c: float = DEFAULT_C
    k: int = 1
    comparison_bandwidths: tuple[float, float] = COMPARISON_BANDWIDTHS
    execution_bandwidths: tuple[float, float] | None = None
    execution_scale: float = EXECUTION_SCALE
    density_particles: int = 2000
    score_options: Mapping[str, int | float] = field(default_factory=dict)
    snap: bool = False
    transfer: str = "refined"
    selection: str = "rehearsed"
    selection_trials: int = 100
    transfer_options: Mapping[str, Mapping[str, int | float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        objs = (self.objects,) if isinstance(self.objects, str) else tuple(self.objects)
        if len(objs) < 3 or len(set(objs)) != len(objs) or not all(isinstance(o, str) and o for o in objs):
            raise ValueError(f"objects must be at least 3 distinct object names (leave-one-out needs two "
                             f"training objects, one the part's source), got {list(objs)}")
        object.__setattr__(self, "objects", objs)
        for name, lo, hi in (("trials", 1, 10_000_000), ("rounds", 1, 1000), ("evaluation", 0, 10_000_000),
                             ("parts", 1, 100_000), ("seed", 0, 2**63 - 1), ("k", 1, 1000),
                             ("density_particles", 1, 1_000_000), ("selection_trials", 1, 1_000_000)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.rounds > self.trials:
            raise ValueError(f"rounds ({self.rounds}) must not exceed trials ({self.trials})")
        if self.k > self.parts:
            raise ValueError(f"k ({self.k}) must not exceed parts ({self.parts})")
        if isinstance(self.c, bool) or not isinstance(self.c, (int, float)) or not 1 <= self.c <= 1000:
            raise ValueError(f"c must be a number in [1, 1000], got {self.c!r}")
        object.__setattr__(self, "c", float(self.c))
        sc = self.execution_scale
        if isinstance(sc, bool) or not isinstance(sc, (int, float, np.floating)) or not 0 < sc <= 1:
            raise ValueError(f"execution_scale must be a number in (0, 1], got {sc!r}")
        object.__setattr__(self, "execution_scale", float(sc))
        for name in ("comparison_bandwidths", "execution_bandwidths"):
            bw = getattr(self, name)
            if bw is None and name == "execution_bandwidths":
                continue
            try:
                t, r = (float(x) for x in bw)
            except (TypeError, ValueError):
                raise ValueError(f"{name} must be a pair (σ_t m, σ_r rad), got {bw!r}") from None
            if not (0 < t <= 1 and 0 < r <= math.pi):
                raise ValueError(f"{name} must be (0 < σ_t ≤ 1 m, 0 < σ_r ≤ π rad), got {bw!r}")
            object.__setattr__(self, name, (t, r))
        object.__setattr__(self, "score_options", dict(self.score_options))
        if not isinstance(self.transfer_options, Mapping) or not set(self.transfer_options) <= {"align", "refine"}:
            raise ValueError(f"transfer_options must be a mapping with keys 'align' and/or 'refine', "
                             f"got {self.transfer_options!r}")
        object.__setattr__(self, "transfer_options", {k: dict(v) for k, v in self.transfer_options.items()})
        if not isinstance(self.snap, (bool, np.bool_)):
            raise TypeError(f"snap must be a bool, got {type(self.snap).__name__}")
        object.__setattr__(self, "snap", bool(self.snap))
        if self.transfer not in TRANSFERS:
            raise ValueError(f"transfer must be one of {', '.join(TRANSFERS)}, got {self.transfer!r}")
        if self.selection not in SELECTIONS:
            raise ValueError(f"selection must be one of {', '.join(SELECTIONS)}, got {self.selection!r}")

    def to_dict(self) -> dict:
        d = asdict(self)
        d["objects"] = list(self.objects)
        d["comparison_bandwidths"] = list(self.comparison_bandwidths)
        d["execution_bandwidths"] = list(self.execution_bandwidths) if self.execution_bandwidths else None
        # The estimators' versions: a directory made by other sampler or refinement code is refused.
        d["alignment_version"] = ALIGNMENT_VERSION
        d["refine_version"] = REFINE_VERSION if self.transfer == "refined" else None
        d["selection_version"] = SELECTION_VERSION if self.selection != "generality" else None
        return {"format": _FORMAT, **d}


@dataclass
class ObjectRun:
    """Outputs of one object: its two explorations' summaries (``summary.json`` of the run
    directories), its learned density, the scored candidates of its leave-one-out library (by
    candidate index), the selected part, the two initial densities and its visual model."""

    name: str
    vision_initial: SE3Density
    vision: dict
    learned: SE3Density
    candidates: list[Part] = field(default_factory=list)
    scores: list[dict] = field(default_factory=list)
    selected: int | None = None
    generalization_initial: SE3Density | None = None
    generalization: dict | None = None
    visual: R3S2Density | None = None
    #: Stage iv's criterion, its library trials and seconds; the indices of the ``k`` chosen parts.
    selection: dict = field(default_factory=dict)
    chosen: list[int] = field(default_factory=list)


@dataclass
class GeneralizationResult:
    """``results`` is the content of ``DIR/results.json``; ``runs`` the per-object outputs."""

    out: Path
    config: GeneralizationConfig
    results: dict
    runs: dict[str, ObjectRun]
    #: Figure name → path relative to ``out`` (filled by the report).
    figures: dict[str, str] = field(default_factory=dict)

    def success_rates(self) -> dict[str, tuple[float, float]]:
        """``{object: (vision-based rate, generalisation-based rate)}`` of the initial densities."""
        return {name: (o["vision"]["rate"], o["generalization"]["rate"])
                for name, o in self.results["objects"].items()}


def _say(progress: bool, msg: str) -> None:
    if progress:
        print(f"[experiment generalization] {msg}", file=sys.stderr, flush=True)


def _derived(seed: int, *keys: int) -> int:
    return int(np.random.SeedSequence([seed, *keys]).generate_state(1, dtype=np.uint64)[0] % 2**63)


def _key(name: str) -> int:
    return zlib.crc32(name.encode("utf-8"))


# --- stage helpers -------------------------------------------------------------------------------
def _cached_density(path: Path, make) -> SE3Density:
    """The density at ``path`` if it exists, else ``make()`` saved there atomically."""
    if path.exists():
        d = load_density(path)
        if not isinstance(d, SE3Density):
            raise ValueError(f"{path} holds a {type(d).__name__}, not a grasp density (SE3Density)")
        return d
    d = make()
    d.save(path)
    return d


def _finished_run(name: str, run_dir: Path, initial: SE3Density, cfg: GeneralizationConfig) -> dict | None:
    """The summary of a complete exploration of ``name`` from ``initial`` with ``cfg``'s sizes and
    the default simulator in ``run_dir``, or None (then :func:`learn` runs or resumes it — it
    also refuses a directory of another run)."""
    try:
        s = json.loads((run_dir / "summary.json").read_text())
    except (OSError, ValueError):
        return None
    c = s.get("config", {})
    same = (c.get("initial") == density_fingerprint(initial) and c.get("trials") == cfg.trials
            and c.get("rounds") == cfg.rounds and c.get("seed") == cfg.seed
            and c.get("evaluation") == cfg.evaluation and c.get("bandwidth") == "success")
    if same:  # the same simulator settings (a copied run may come from another configuration)
        from ..grasp import GraspSimulator
        from ..learning.runners import SimulatorRunner

        same = c.get("runner") == SimulatorRunner(GraspSimulator(name)).describe()
    # A complete run whose trials all failed has no density.npz: a valid outcome (rate 0).
    return s if same and s.get("complete") else None


def _explore(name: str, initial: SE3Density, run_dir: Path, cfg: GeneralizationConfig,
             workers: int | None, progress: bool) -> tuple[dict, SE3Density | None]:
    s = _finished_run(name, run_dir, initial, cfg)
    if s is None:
        learn(name, trials=cfg.trials, rounds=cfg.rounds, out=run_dir, seed=cfg.seed, workers=workers,
              evaluation=cfg.evaluation, initial=initial, progress=progress)
        s = json.loads((run_dir / "summary.json").read_text())
    dpath = run_dir / "density.npz"
    return s, (load_density(dpath) if dpath.exists() else None)


def _visual_model(name: str, seed: int) -> R3S2Density:
    """The object's surface-point visual model, as :meth:`LearnedObject.builtin` builds it."""
    from ..grasp.objects import load_object
    from ..visual import mesh_surface_model

    return mesh_surface_model(load_object(name).trimesh(), seed=seed, appearance=False)


def _ranking_key(cfg: GeneralizationConfig, novel: str, library: Sequence[LearnedObject]) -> str:
    """Hash of everything a leave-``novel``-out score depends on: the sizes and seeds, the
    estimator options and each training object's visual model and comparison grasp density."""
    h = hashlib.sha256()
    h.update(json.dumps({"novel": novel, "parts": cfg.parts, "seed": cfg.seed, "c": cfg.c,
                         "score_options": cfg.score_options, "alignment": ALIGNMENT_VERSION},
                        sort_keys=True).encode())
    for o in library:
        h.update(o.name.encode())
        h.update(density_fingerprint(o.grasp).encode())
        h.update(np.ascontiguousarray(o.visual.particles).tobytes())
        h.update(np.ascontiguousarray(o.visual.weights).tobytes())
    return h.hexdigest()[:16]


def _score_record(i: int, part: Part, g: Generality, seconds: float) -> dict:
    return {"index": i, "source": part.source, "centre": [float(v) for v in part.centre],
            "radius": part.radius, "span": part.span, "visual_particles": len(part.visual),
            "grasp_particles": len(part.grasp), "generality": g.value, "stderr": g.stderr,
            "per_object": {n: {"f": s.score.value, "stderr": s.score.stderr, "n": s.score.n, "ess": s.ess,
                               "best_pose": None if s.best_pose is None else [float(v) for v in s.best_pose]}
                           for n, s in g.per_object.items()},
            "seconds": round(seconds, 3)}


def _rank(cfg: GeneralizationConfig, root: Path, novel: str, library: list[LearnedObject],
          progress: bool) -> tuple[list[Part], list[dict]]:
    """Stage iii: the candidates of the leave-``novel``-out library and their generality, one
    JSON file per part (a rerun scores only the missing parts)."""
    parts = candidate_parts(library, cfg.parts, seed=_derived(cfg.seed, _key(novel)))
    folder = root / novel / f"parts-{_ranking_key(cfg, novel, library)}"
    scores = []
    for i, p in enumerate(parts):
        path = folder / f"part-{i:04d}.json"
        if path.exists():
            rec = json.loads(path.read_text())
            if rec.get("source") != p.source or not np.allclose(rec.get("centre"), p.centre, atol=1e-12):
                raise RunConfigError(f"{path} is not candidate {i} of this configuration; delete {folder}")
        else:
            t0 = time.perf_counter()
            g = generality(p, library, c=cfg.c, seed=_derived(cfg.seed, _key(novel), 7, i), **cfg.score_options)
            rec = _score_record(i, p, g, time.perf_counter() - t0)
            atomic_write_text(path, json.dumps(rec, indent=1))
            _say(progress, f"{novel}: part {i + 1}/{cfg.parts} from {p.source}, r = {p.radius * 1e3:.0f} mm, "
                           f"m = {g.value:.3f} ± {g.stderr:.3f} ({rec['seconds']:.1f} s)")
        scores.append(rec)
    return parts, scores


#: Which cached components (files ``part-NNNN-<component>.json``) each selection criterion needs.
_COMPONENTS = {"generality": (), "refined": ("refined",), "trials": ("trials",), "fit": ("fit",),
               "trials_fit": ("trials", "fit"), "covered": ("fit",), "rehearsed": ("rehearsed",)}


#: Name under which stage iv simulates the body rebuilt from the novel object's visual model.
VISUAL_BODY = "visual body"


class _Simulate:
    """``simulate(object name, poses) → successes``: trials on the built-in object ``name``, or on
    the object ``bodies[name]()`` makes (e.g. a body rebuilt from a visual model); each simulator
    is built on first use and kept."""

    def __init__(self, workers: int | None, bodies: Mapping[str, Callable[[], object]] | None = None):
        self.workers, self.sims, self.bodies = workers, {}, dict(bodies or {})

    def __call__(self, name: str, poses) -> np.ndarray:
        from ..grasp import GraspSimulator

        if name not in self.sims:
            self.sims[name] = GraspSimulator(self.bodies[name]() if name in self.bodies else name)
        return np.array([r.success for r in self.sims[name].trials(poses, workers=self.workers, progress=False)])


def _selection_key(cfg: GeneralizationConfig, ranking_folder: str, novel_visual: R3S2Density,
                   exec_kernels: Mapping[str, tuple[float, float]]) -> str:
    """Hash of everything the selection scores depend on beyond the ranking's key: the refinement's
    version, the library trial count, the simulators (collision geometry) of the library objects,
    the execution kernels, the construction of the body rehearsals run on, and the novel object's
    visual model."""
    from ..grasp import GraspSimulator
    from ..grasp.visual_body import VISUAL_BODY_DEFAULTS, VISUAL_BODY_VERSION
    from ..learning.runners import SimulatorRunner

    h = hashlib.sha256()
    h.update(json.dumps({"ranking": ranking_folder, "refine": REFINE_VERSION, "transfer": cfg.transfer, "trials": cfg.selection_trials,
                         "transfer_options": cfg.transfer_options,
                         "kernels": {k: list(v) for k, v in sorted(exec_kernels.items())},
                         "simulators": {n: SimulatorRunner(GraspSimulator(n)).describe() for n in sorted(exec_kernels)},
                         "visual_body": {**VISUAL_BODY_DEFAULTS, "version": VISUAL_BODY_VERSION}},
                        sort_keys=True, default=str).encode())
    h.update(np.ascontiguousarray(novel_visual.particles).tobytes())
    return h.hexdigest()[:16]


def _selection_scores(cfg: GeneralizationConfig, folder: Path, novel: str, i: int, part: Part,
                      library: list[LearnedObject], novel_visual: R3S2Density, exec_bw: tuple[float, float],
                      simulate: _Simulate) -> dict:
    """The components of part ``i``'s selection scores that ``cfg.selection`` needs, each cached in
    its own file (a rerun, or another criterion using the same component, reads it back)."""
    sel_seed = _derived(cfg.seed, _key(novel), 8, i)
    refined = cfg.transfer == "refined"  # the criteria score the transfer stage v executes
    out: dict = {}
    alignments = None
    align_seed = _derived(cfg.seed, _key(novel), 5)  # stage v's streams: the density it would execute
    on_novel: list = []  # the part's alignment on the novel object (None: none), shared by fit and rehearsal

    def novel_alignment():
        if not on_novel:
            try:
                on_novel.append(refined_alignment_of(part, novel_visual, c=cfg.c, seed=align_seed, refined=refined,
                                                     options=cfg.transfer_options))
            except NoAlignmentError:
                on_novel.append(None)
        return on_novel[0]

    for comp in _COMPONENTS[cfg.selection]:
        path = folder / f"part-{i:04d}-{comp}.json"
        if path.exists():
            out.update(json.loads(path.read_text()))
            continue
        t0 = time.perf_counter()
        if comp in ("refined", "trials") and alignments is None:
            alignments = library_alignments(part, library, c=cfg.c, seed=sel_seed, refined=refined,
                                            options=cfg.transfer_options)
        if comp == "refined":
            rec = {"refined_generality": refined_generality(part, library, c=cfg.c, seed=sel_seed, refined=refined,
                                                            alignments=alignments).value}
        elif comp == "trials":
            lt = library_trials(part, library, simulate, bandwidths=exec_bw, n_trials=cfg.selection_trials, c=cfg.c,
                                seed=sel_seed, refined=refined, alignments=alignments)
            rec = {"library_trials": {o.name: {"trials": o.trials, "successes": o.successes} for o in lt}}
        elif comp == "rehearsed":
            al = novel_alignment()
            if al is None:
                rec = {"rehearsal": {"trials": 0, "successes": 0}}
            else:
                r = visual_rehearsal(al, novel_visual, partial(simulate, VISUAL_BODY), bandwidths=exec_bw,
                                     n_trials=cfg.selection_trials, c=cfg.c, seed=align_seed, settle_seed=_derived(cfg.seed, _key(novel), 6),
                                     draw_seed=_derived(cfg.seed, _key(novel), 9, i), n=cfg.density_particles,
                                     refined=refined)
                rec = {"rehearsal": {"trials": r.trials, "successes": r.successes}}
        else:
            al = novel_alignment()
            if al is None:
                rec = {"fit": {"coverage": 0.0, "best_coverage": 0.0, "residual": None}}
            else:
                fit = visual_fit(al, novel_visual)
                rec = {"fit": {"coverage": fit.coverage, "best_coverage": fit.best_coverage,
                               "residual": None if not math.isfinite(fit.residual) else fit.residual}}
        rec[f"{comp}_seconds"] = round(time.perf_counter() - t0, 3)
        atomic_write_text(path, json.dumps(rec, indent=1))
        out.update(rec)
    return out


def _select(cfg: GeneralizationConfig, root: Path, novel: str, library: list[LearnedObject], parts: list[Part],
            scores: list[dict], novel_visual: R3S2Density, exec_kernels: Mapping[str, tuple[float, float]],
            workers: int | None, progress: bool) -> dict:
    """Stage iv with ``cfg.selection``: each candidate's selection scores, attached to its record
    as ``record["selection"]``; returns the stage's library trials and seconds."""
    if cfg.selection == "generality":
        return {"criterion": "generality", "library_trials": 0, "seconds": 0.0}
    ranking_folder = f"parts-{_ranking_key(cfg, novel, library)}"
    folder = root / novel / f"selection-{_selection_key(cfg, ranking_folder, novel_visual, exec_kernels)}"
    from ..grasp.visual_body import body_from_visual_model

    simulate = _Simulate(workers, {VISUAL_BODY: lambda: body_from_visual_model(novel_visual)})
    for i, (part, rec) in enumerate(zip(parts, scores)):
        rec["selection"] = _selection_scores(cfg, folder, novel, i, part, library, novel_visual,
                                             exec_kernels[part.source], simulate)
        _say(progress, f"{novel}: part {i + 1}/{len(parts)} ({part.source}) {cfg.selection} = "
                       f"{selection_value(rec, cfg.selection):.3f}")
    trials = sum(o["trials"] for r in scores for o in r["selection"].get("library_trials", {}).values())
    rehearsals = sum(r["selection"].get("rehearsal", {}).get("trials", 0) for r in scores)
    seconds = sum(v for r in scores for k, v in r["selection"].items() if k.endswith("_seconds"))
    return {"criterion": cfg.selection, "library_trials": int(trials), "rehearsal_trials": int(rehearsals),
            "seconds": round(float(seconds), 1)}


def _selected(scores: list[dict], k: int, selection: str = "generality") -> list[int]:
    """Indices of the ``k`` highest scores under ``selection`` (ties: lower index first)."""
    value = [selection_value(r, selection) for r in scores]
    return sorted(range(len(scores)), key=lambda i: (-value[i], i))[:k]


# --- the experiment ------------------------------------------------------------------------------
#: Configuration fields added after the first experiments, with the value a directory without them ran.
_ADDED_FIELDS = {"selection": "generality", "selection_trials": 100, "transfer_options": {}, "selection_version": None,
                 "execution_scale": 1.0}


def execution_kernels(cfg: GeneralizationConfig, source_learned: SE3Density) -> tuple[float, float]:
    """(σ_t m, σ_r rad) of a generalisation-based density whose part comes from an object with
    learned density ``source_learned``: ``cfg.execution_bandwidths``, or that density's kernels
    times ``cfg.execution_scale``."""
    if cfg.execution_bandwidths:
        return cfg.execution_bandwidths
    return (cfg.execution_scale * source_learned.position_bandwidth,
            cfg.execution_scale * source_learned.orientation_bandwidth)


def _bind(root: Path, cfg: GeneralizationConfig) -> None:
    path = root / "config.json"
    want = cfg.to_dict()
    if path.exists():
        # Fields added after a directory was made hold their defaults there.
        have = {**_ADDED_FIELDS, **json.loads(path.read_text())}
        diff = sorted(k for k in set(want) | set(have) if want.get(k) != have.get(k))
        if diff:
            raise RunConfigError(f"{root} holds an experiment with another configuration (differs in "
                                 f"{', '.join(diff)}); use another --out or delete it")
    else:
        atomic_write_text(path, json.dumps(want, indent=2))


def _rate(successes: int, trials: int) -> dict:
    p = successes / trials if trials else float("nan")
    return {"trials": int(trials), "successes": int(successes), "rate": p,
            "stderr": math.sqrt(p * (1 - p) / trials) if trials else float("nan")}


def _exploration_record(summary: dict) -> dict:
    """Round 0 (trials from the initial density) plus the whole exploration's totals."""
    learning = [r for r in summary["rounds"] if not r["evaluation"]]
    ev = next((r for r in summary["rounds"] if r["evaluation"]), None)
    rec = _rate(learning[0]["successes"], learning[0]["trials"])
    rec["exploration"] = {"trials": int(sum(r["trials"] for r in learning)),
                          "successes": int(sum(r["successes"] for r in learning)),
                          "rounds": [_rate(r["successes"], r["trials"])["rate"] for r in learning],
                          "learned": _rate(ev["successes"], ev["trials"]) if ev else None}
    return rec


def run_generalization(out: str | os.PathLike[str], config: GeneralizationConfig | None = None, *,
                       workers: int | None = None, progress: bool = True, figures: bool = True,
                       **options) -> GeneralizationResult:
    """Run (or resume) the experiment of Section 5.4.2 into ``out`` (layout in the module doc).

    ``config`` or ``options`` (the fields of :class:`GeneralizationConfig`, e.g. ``trials=``,
    ``parts=``, ``seed=``); ``workers`` trial processes (None: one per core) never change the
    results. Returns the content of ``out/results.json`` and the per-object outputs; writes
    ``out/report.md`` and (with ``figures``; a few seconds of matplotlib) ``out/figures/``. Raises :class:`~graspdens.learning.RunConfigError`
    when ``out`` holds an experiment of another configuration.
    """
    if config is not None and options:
        raise TypeError(f"give config or options, not both (got options {sorted(options)})")
    cfg = config if config is not None else GeneralizationConfig(**options)
    if not isinstance(cfg, GeneralizationConfig):
        raise TypeError(f"config must be a GeneralizationConfig, got {type(cfg).__name__}")
    from ..grasp.objects import load_object

    for name in cfg.objects:  # fail before any work on an unknown object
        load_object(name)
    root = Path(out)
    root.mkdir(parents=True, exist_ok=True)
    _bind(root, cfg)
    t_start = time.perf_counter()

    # (i) vision-based initial densities and exploration.
    runs: dict[str, ObjectRun] = {}
    for name in cfg.objects:
        _say(progress, f"{name}: vision-based initial density and exploration")
        q0 = _cached_density(root / name / "vision_initial.npz",
                             lambda: object_initial_density(name, seed=cfg.seed))
        summary, learned = _explore(name, q0, root / name / "learn", cfg, workers, progress)
        if learned is None:
            raise RuntimeError(f"{name}: no trial of the vision-based exploration succeeded "
                               f"({cfg.trials} trials); no learned density to cut parts from — use more trials")
        runs[name] = ObjectRun(name, q0, summary, learned)

    visual = {name: _visual_model(name, cfg.seed) for name in cfg.objects}
    for name in cfg.objects:
        runs[name].visual = visual[name]
    st, sr = cfg.comparison_bandwidths
    library_all = {name: LearnedObject(name, visual[name], runs[name].learned.with_bandwidths(
        position_bandwidth=st, orientation_bandwidth=sr)) for name in cfg.objects}

    for novel in cfg.objects:
        run = runs[novel]
        library = [library_all[n] for n in cfg.objects if n != novel]
        # (ii–iv) candidates from the other objects, ranked by generality over them.
        _say(progress, f"{novel}: scoring {cfg.parts} parts of {', '.join(o.name for o in library)}")
        run.candidates, run.scores = _rank(cfg, root, novel, library, progress)
        exec_kernels = {o.name: execution_kernels(cfg, runs[o.name].learned) for o in library}
        run.selection = _select(cfg, root, novel, library, run.candidates, run.scores, visual[novel], exec_kernels,
                                workers, progress)
        best = _selected(run.scores, cfg.k, cfg.selection)
        run.selected = best[0]
        run.chosen = best

        # (v) the generalisation-based initial density, at the execution kernels: the transfer the
        # selection criteria score (learning.selection.executed_transfer).
        def make(best=best, novel=novel) -> SE3Density:
            chosen = [run.candidates[i] for i in best]
            h = executed_transfer(chosen, visual[novel], bandwidths=exec_kernels[chosen[0].source], c=cfg.c,
                                  n=cfg.density_particles, seed=_derived(cfg.seed, _key(novel), 5),
                                  settle_seed=_derived(cfg.seed, _key(novel), 6), refined=cfg.transfer == "refined",
                                  options=cfg.transfer_options)
            return snapped_density(h, visual[novel]) if cfg.snap else h

        run.generalization_initial = _cached_density(root / novel / "generalization_initial.npz", make)
        # (vi) exploration from it.
        _say(progress, f"{novel}: exploration from the generalisation-based initial density")
        run.generalization, _ = _explore(novel, run.generalization_initial, root / novel / "generalization",
                                         cfg, workers, progress)

    results = _results(cfg, runs, time.perf_counter() - t_start, root)
    atomic_write_text(root / "results.json", json.dumps(results, indent=2))
    result = GeneralizationResult(root, cfg, results, runs)
    from .report import write_report

    write_report(result, figures=figures)
    _say(progress, f"wrote {root / 'results.json'} and {root / 'report.md'}")
    return result


def _results(cfg: GeneralizationConfig, runs: dict[str, ObjectRun], seconds: float, root: Path) -> dict:
    objects = {}
    total = 0.0
    for name, run in runs.items():
        part = dict(run.scores[run.selected])
        part["candidates"] = len(run.scores)
        g = run.generalization_initial
        part["execution_bandwidths"] = [g.position_bandwidth, g.orientation_bandwidth]
        objects[name] = {"vision": _exploration_record(run.vision),
                         "generalization": _exploration_record(run.generalization),
                         "part": part, "selection": {**run.selection, "chosen": run.chosen}}
        total += run.vision.get("seconds", 0.0) + run.generalization.get("seconds", 0.0)
        total += sum(s["seconds"] for s in run.scores) + run.selection.get("seconds", 0.0)
    return {"objects": objects, "config": cfg.to_dict(),
            "comparison_bandwidths": {"position_bandwidth": cfg.comparison_bandwidths[0],
                                      "orientation_bandwidth": cfg.comparison_bandwidths[1]},
            # Compute time of all stages (explorations and part scores, as recorded when they ran,
            # so a resumed experiment reports the work of all its runs) and of this invocation.
            "seconds": round(total, 1), "wall_seconds": round(seconds, 1), "out": str(root)}
