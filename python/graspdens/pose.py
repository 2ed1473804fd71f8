"""6-DoF pose estimation and recognition with visual models (thesis Chapter 3, SPEC §4).

:func:`estimate_pose` finds the largest mode of the model/scene cross-correlation by annealed
MCMC with parallel chains in the Rust core. Three presets:

* ``method="reference"`` — Nuklei's algorithm and defaults (8 chains, n = min(|model|, 1000)
  particles per score, 10·n steps, 75 % single-point independent proposals, T from 0.5 to 0.05
  over the first 20 % of the chain);
* ``method="fast"`` (default) — point-pair-vote hypotheses ranked by segment-coverage
  verification (:func:`pose_verification`), chains started from the best of them with robust
  scores (each model particle contributes ``min(s(x)/s_sat, 1)``, ``s_sat`` half the scene's
  median self-density, so the score is the fraction of the model the scene supports and dense
  clutter cannot outweigh a partly seen object), delayed acceptance on a 48-particle screen,
  150 particles per score, 400 steps per chain, then the chains' bests and the 8 best
  hypotheses polished by point-to-plane ICP and ordered by verification (``verify=False`` skips
  it); no greedy refinement of the chains (the ICP polish supersedes it; ``refine_steps=300``
  restores it). ``docs/vision.md`` explains each stage and why;
* ``method="thorough"`` — ``fast`` as it was before its speed-up (600 steps per chain, a greedy
  refinement of the two best chains, a point-pair table with both signs of every partner
  normal): kept for comparison (``benches/bench_pose.py``).

:attr:`PoseEstimate.stage_seconds` tells where a search's time went.

Every preset value can be overridden by keyword (``steps=``, ``model_points=``, …). Results are
identical for a seed whatever the number of threads. Integer settings must lie in the ranges of
:data:`COUNT_LIMITS` (e.g. ``chains`` in [1, 1024], ``steps`` in [1, 10⁷]): a mistyped count is
refused at once rather than left to run for days or to exhaust memory. Models need at least
:data:`MIN_MODEL_PARTICLES` particles at distinct positions.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from . import _core
from .conventions import real_scalar, real_array
from .density import R3S2Density, _seed, as_rows

__all__ = ["COUNT_LIMITS", "MIN_MODEL_PARTICLES", "PoseEstimate", "Recognition", "estimate_pose", "point_pair_hypotheses", "pose_scores", "pose_verification",
           "recognize"]

_OVERRIDES = {"steps", "model_points", "screen_points", "independent_fraction", "temperature", "anneal_fraction",
              "local_position", "local_orientation", "proposals", "refine_steps", "saturation", "anchors", "pool_size", "viewpoint", "free_space_weight", "icp_iterations",
              "verify", "model_references", "partners", "rank_points", "fine_rank_points", "verified_hypotheses",
              "canonical_partner_sign"}

#: The presets of :func:`estimate_pose`.
METHODS = ("fast", "thorough", "reference")
#: Inclusive ``(min, max)`` of each integer setting of :func:`estimate_pose` (from the core).
COUNT_LIMITS: dict[str, tuple[int, int]] = dict(_core.POSE_COUNT_LIMITS)
#: Fewest particles a model (or scene) of a pose search may have.
MIN_MODEL_PARTICLES: int = _core.MIN_MODEL_PARTICLES
_REAL_SETTINGS = {"independent_fraction", "anneal_fraction", "saturation", "free_space_weight"}
_PAIR_SETTINGS = {"temperature", "local_position", "local_orientation"}
_BOOL_SETTINGS = {"verify", "canonical_partner_sign"}


def _checked_settings(kw: dict) -> dict:
    """Type- and range-check the keyword settings in Python, so that every mistake is a precise
    ``TypeError``/``ValueError`` (never an integer-conversion error from the bindings)."""
    out = dict(kw)
    for name, v in kw.items():
        if v is None:
            continue
        if name in COUNT_LIMITS:
            lo, hi = COUNT_LIMITS[name]
            if isinstance(v, (bool, np.bool_)) or not isinstance(v, (int, np.integer)):
                raise TypeError(f"{name} must be an int, got {type(v).__name__} {v!r}"[:200])
            if not lo <= v <= hi:
                raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {v}")
            out[name] = int(v)
        elif name in _REAL_SETTINGS:
            out[name] = real_scalar(v, name)
        elif name in _PAIR_SETTINGS:
            if isinstance(v, (str, bytes)) or np.ndim(v) != 1 or len(v) != 2:
                raise TypeError(f"{name} must be a pair (start, end) of numbers, got {v!r}"[:200])
            out[name] = tuple(real_scalar(x, name) for x in v)
        elif name == "proposals" and not isinstance(v, str):
            raise TypeError(f"proposals must be a str, got {type(v).__name__}")
        elif name in _BOOL_SETTINGS:
            if not isinstance(v, (bool, np.bool_)):
                raise TypeError(f"{name} must be a bool, got {type(v).__name__}")
            out[name] = bool(v)
    return out


def _check_size(d: R3S2Density, name: str) -> None:
    if len(d) < MIN_MODEL_PARTICLES:
        raise ValueError(f"the {name} has {len(d)} particle{'s' if len(d) != 1 else ''}: pose "
                         f"estimation needs at least {MIN_MODEL_PARTICLES}")


@dataclass(frozen=True)
class PoseEstimate:
    """Result of :func:`estimate_pose`.

    ``pose``: ``(7,)`` model frame → scene frame ``[x y z qw qx qy qz]``; ``score``: the search's
    objective at that pose — with ``method="fast"`` the fraction of model particles the scene
    supports (``pose_scores(..., saturation=0.5)``), with ``"reference"`` the mean unnormalised
    scene density (``saturation=0``); ``settings["saturation"]`` says which; ``chains``: every
    chain's best pose ``(c, 7)`` and ``chain_scores`` ``(c,)``, best first — with verification
    (``method="fast"``) the candidates are the chains' bests and the best point-pair hypotheses,
    ordered by ``chain_verification``, their segment-coverage scores (:func:`pose_verification`;
    NaN without verification); ``verification`` is the best one's; ``seconds``: wall time;
    ``stage_seconds``: wall time of each stage of the search (``setup``, ``voting``, ``ranking``,
    ``annealing``, ``refinement``, ``polish``; ``docs/vision.md``) — the only fields a seed does
    not determine.
    """

    pose: NDArray[np.float64]
    score: float
    chains: NDArray[np.float64]
    chain_scores: NDArray[np.float64]
    seconds: float
    method: str
    settings: dict = field(default_factory=dict)
    chain_verification: NDArray[np.float64] | None = None
    stage_seconds: dict[str, float] = field(default_factory=dict)

    @property
    def verification(self) -> float:
        """Segment-coverage score of the estimate (NaN when the search did not verify)."""
        v = self.chain_verification
        return float(v[0]) if v is not None and len(v) else float("nan")

    @property
    def matrix(self) -> NDArray[np.float64]:
        from .conventions import matrix_from_pose

        return matrix_from_pose(self.pose)


def _check_models(model: object, scene: object) -> None:
    for name, d in (("model", model), ("scene", scene)):
        if not isinstance(d, R3S2Density):
            raise TypeError(f"{name} must be an R3S2Density (a visual model), got {type(d).__name__}")


def estimate_pose(model: R3S2Density, scene: R3S2Density, *, chains: int = 8, seed: int | None = None,
                  method: str = "fast", refine: bool = True, **overrides) -> PoseEstimate:
    """Pose of ``model`` in ``scene`` (both R³×S² visual models, metres) by annealed MCMC.

    Scores include the colour appearance factor when both model and scene carry colours
    (``appearance``; see ``docs/vision.md``), else they are purely geometric. A
    :class:`graspdens.hierarchy.HierarchicalModel` is located by belief propagation on its tree
    instead (:func:`graspdens.hierarchy.estimate_pose_hierarchical`, ``docs/hierarchy.md``;
    ``chains``, ``method`` and ``refine`` then apply to its optional flat search).
    ``refine=False`` sets ``refine_steps=0`` (the ``fast`` preset has no refinement already)."""
    from .hierarchy.model import HierarchicalModel

    if isinstance(model, HierarchicalModel):
        from .hierarchy.inference import estimate_pose_hierarchical

        return estimate_pose_hierarchical(model, scene, seed=seed, chains=chains, method=method, refine=refine,
                                          **overrides)
    _check_models(model, scene)
    unknown = set(overrides) - _OVERRIDES
    if unknown:
        raise TypeError(f"estimate_pose got unknown settings {sorted(unknown)}; known: {sorted(_OVERRIDES)}")
    if not isinstance(method, str) or method not in METHODS:
        raise ValueError(f"method must be one of {', '.join(map(repr, METHODS))}, got {method!r}")
    _check_size(model, "model")
    _check_size(scene, "scene")
    kw = _checked_settings({**overrides, "chains": chains})
    chains = kw.pop("chains")
    if not refine:
        kw["refine_steps"] = 0
    if "viewpoint" in kw and kw["viewpoint"] is not None:
        vp = real_array(kw["viewpoint"], "viewpoint")
        if vp.shape != (3,) or not np.all(np.isfinite(vp)):
            raise ValueError(f"viewpoint must be a finite (3,) point in the scene frame, got {kw['viewpoint']!r}")
        kw["viewpoint"] = tuple(float(c) for c in vp)
    t0 = time.perf_counter()
    poses, scores, verification, stages = _core.estimate_pose(model._impl, scene._impl, preset=method,
                                                              seed=_seed(seed), chains=int(chains), **kw)
    # Record the scoring so scores can be compared with pose_scores(..., saturation=...).
    verified = method != "reference"
    settings = {"saturation": 0.5 if verified else 0.0, "verify": verified, **kw}
    return PoseEstimate(pose=poses[0], score=float(scores[0]), chains=poses, chain_scores=scores,
                        seconds=time.perf_counter() - t0, method=method, settings=settings,
                        chain_verification=verification, stage_seconds=dict(stages))


def pose_scores(model: R3S2Density, scene: R3S2Density, poses, *, saturation: float = 0.0) -> NDArray[np.float64]:
    """Score of each pose ``(m, 7)``: the mean scene density at the moved model particles
    (``saturation=0``, the cross-correlation of Eq. 2.25), or the fraction of model particles the
    scene supports (``saturation > 0``, contributions ``min(s/s_sat, 1)``)."""
    _check_models(model, scene)
    return _core.pose_scores(model._impl, scene._impl, as_rows(poses, 7, "poses"),
                             real_scalar(saturation, "saturation"))


def pose_verification(model: R3S2Density, scene: R3S2Density, poses, *, return_segments: bool = False):
    """Segment-coverage verification score ``V`` of each pose ``(m, 7)`` (``graspdens_core::verify``).

    The scene is cut into smooth segments (neighbours within 1.5 σ_t whose normals differ by
    less than 10°). A moved model particle is explained by the segment of its nearest scene
    particle when that lies within 1.5 σ_t with normals within 1.5 σ_r (and colours within
    1.5 σ_c when both carry colours). With ``e_s`` the model particles explained by segment ``s``
    and ``u_s`` the distinct scene particles they land on,
    ``V = (1/|model|) Σ_s e_s · min(1, u_s / |s|)``: the
    fraction of the model the scene supports, each segment counted in the proportion the model
    covers it — so a model laid over part of a large clutter surface scores little, while a
    partly occluded object whose visible surface it explains whole scores its visible fraction.
    ``return_segments=True`` also returns the scene particles' segment labels ``(n,)``.
    """
    _check_models(model, scene)
    v, labels = _core.pose_verification(model._impl, scene._impl, as_rows(poses, 7, "poses"))
    return (v, np.asarray(labels, dtype=np.int64)) if return_segments else v


@dataclass(frozen=True)
class Recognition:
    """Result of :func:`recognize`: ``best`` is a model name or ``None`` ("none of them");
    ``ranking`` lists ``(name, normalised score, PoseEstimate)`` best first."""

    best: str | None
    ranking: list


def recognize(models: dict, scene: R3S2Density, *, threshold: float = 0.2,
              seed: int | None = None, **kw) -> Recognition:
    """Rank ``models`` by their normalised pose likelihood in ``scene``; ``best`` is ``None`` when
    no model reaches ``threshold``.

    The normalised likelihood of a model is its segment-coverage score :func:`pose_verification`
    at its estimated pose: the fraction of its particles the scene supports, each smooth scene
    surface counted in the proportion the model covers it (1 for a complete view, the visible
    fraction under occlusion, near 0 when absent), which compares models of any size and density
    on one scale. A flat face of a box model laid on part of the table plane is discounted by the
    small part of the table it covers, so the support plane may stay in the scene (measured on
    the tests' tabletop views: the right model ranks first with the table kept or removed).
    """
    if not isinstance(models, dict) or not models:
        raise ValueError("recognize needs a non-empty dict {name: model}")
    if not 0.0 < threshold < 1.0:
        raise ValueError(f"threshold must lie in (0, 1), got {threshold}")
    s = _seed(seed)
    ranking = []
    for i, (name, model) in enumerate(models.items()):
        est = estimate_pose(model, scene, seed=(s + i) % 2**64, **kw)
        flat = getattr(model, "flat", model)  # a hierarchical model is judged by its flat model
        explained = float(pose_verification(flat, scene, est.pose[None])[0])
        ranking.append((name, explained, est))
    ranking.sort(key=lambda r: -r[1])
    best = ranking[0][0] if ranking[0][1] >= threshold else None
    return Recognition(best=best, ranking=ranking)


def point_pair_hypotheses(model: R3S2Density, scene: R3S2Density, anchors, *, seed: int | None = None):
    """The point-pair-vote pose hypotheses the ``fast`` search starts from (for diagnosis): for each
    scene particle index in ``anchors``, up to three poses voted by its partners.

    Returns ``(anchor (k,), poses (k, 7), votes (k,))``.
    """
    _check_models(model, scene)
    idx = np.asarray(anchors)
    if idx.ndim != 1 or (idx.size and (not np.issubdtype(idx.dtype, np.integer) or idx.min() < 0)):
        raise ValueError("anchors must be a 1-D array of non-negative scene particle indices")
    a, poses, votes = _core.vote_hypotheses(model._impl, scene._impl, [int(i) for i in idx], _seed(seed))
    return np.asarray(a, dtype=np.int64), poses, np.asarray(votes, dtype=np.int64)
