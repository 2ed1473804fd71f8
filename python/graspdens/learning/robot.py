"""The robot scenario in simulation (thesis Chapter 4, SPEC §10).

One *attempt*, world frame with the table top the plane ``z = 0``:

1. **drop** — the object is released upright, a little askew (axis within 20° of vertical,
   uniform yaw; ``drop_options={"tilt": math.pi}`` for a uniformly random orientation), falls
   onto the table and settles (:func:`~graspdens.learning.drop.drop_object`); its resting pose
   ``P`` (object → world) is the truth, never shown to the robot;
2. **scan** — a depth view of the table with clutter and range noise
   (:func:`graspdens.scenes.make_cluttered_scene` with the target fixed at ``P``);
3. **pose estimate** — ``P̂`` by :func:`~graspdens.learning.support.estimate_pose_on_table`:
   the pose search with the object's mesh visual model (voxel = diameter / 40), the scan's
   model with the table plane removed and the camera position (free space), its candidates
   re-ranked under the support prior — resting on the table (``"plane"``) or, for the default
   upright drop, standing on it (``"upright"``, a yaw sweep of upright candidates);
4. **alignment** — ``density.transformed(P̂)`` is the grasp density over hand → world poses;
   ``candidates`` (1 000) grasps are drawn from it and each gets its log density;
5. **reach** — candidates the arm cannot execute are rejected
   (:mod:`graspdens.learning.reach`: approach cone, workspace, no start-pose penetration of the
   table or of the object *as estimated*);
6. **choice** — the feasible candidate of highest aligned density *under pose uncertainty*:
   the density convolved with an isotropic pose-error kernel (``choice_uncertainty``, default
   3 mm / 0.04 rad; ``None`` is the thesis' plain maximum likelihood) — see
   :func:`choose_grasp`;
7. **execution** — the trial of SPEC §6 with the table, in the object frame of the *true* pose:
   ``g_obj = inv(P) ∘ g_world`` and table ``T = inv(P)`` (the world frame seen from the object).
   The outcome is recorded in the object frame, ready to be learned from.

``attempt(density, seed, pose_given=True)`` skips 2–3 and uses ``P`` itself: the same
constraints with a perfect pose, the baseline of the issue's "within 10 points" target.
Everything is a pure function of ``seed``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from ..conventions import IDENTITY_POSE, as_pose, compose_poses, invert_pose, rotation_distance
from ..grasp.objects import load_object
from ..grasp.simulator import GraspSimulator, TrialResult
from .drop import DEFAULT_TILT, DropResult, drop_object
from .reach import ReachModel, feasible_grasps
from .rehearsal import REHEARSAL_DRAWS, REHEARSAL_ERROR, Rehearsal, check_error_pair, check_rehearsal
from .rehearsal import rehearse as rehearse_grasps

__all__ = ["RobotScenario", "RobotAttempt", "GraspChoice", "Perception", "NO_FEASIBLE_GRASP", "NEAR_FAILED",
           "CHOICE_UNCERTAINTY", "REHEARSE", "choose_grasp", "near_any"]

#: ``RobotAttempt.reason`` when every candidate was rejected (no trial is run).
NO_FEASIBLE_GRASP = "no feasible grasp"

#: Rejection reason of candidates near a grasp that already failed on the same resting object.
NEAR_FAILED = "near a failed grasp"
#: Pose-error kernel of the choice (σ_t m, σ_r rad). Why (docs/robot.md): the learned densities'
#: kernels are ≈ 1 mm / 0.01 rad, their highest peaks sit on the edge of the success set (most
#: of the chosen grasps' ε within 0.005 of the 0.05 threshold), and a 0.3 mm, any-yaw pose error
#: turns such a grasp into a failure. Maximising the density smoothed by the estimate's error
#: prefers the interior of a wide successful region: measured on the goblet's table-learned
#: density (150 choices, true pose), 84 % → 94 % exact and 74 % → 91 % under a 0.3 mm / random
#: yaw perturbation; 3–5 mm / 0.04–0.06 rad is a plateau, 8 mm / 0.1 rad starts to lose.
CHOICE_UNCERTAINTY = (0.003, 0.04)

#: Candidates rehearsed by default in the robot scenario (:class:`RobotScenario`, the grasp CLI);
#: :func:`choose_grasp` itself does not rehearse unless asked. See docs/robot.md.
REHEARSE = 0

#: Default exclusion radius around a failed grasp: 1 cm and 0.2 rad (about the learned
#: densities' kernel widths, so that the next choice is a genuinely different grasp).
EXCLUSION = (0.01, 0.2)

#: Largest release tilt (rad) for which the ``"auto"`` pose prior assumes the object stands
#: upright: every built-in object released within 20° of vertical settled on its base in 40
#: of 40 drops (at 30° the wine glass fell over 6 times; ``docs/robot.md``).
UPRIGHT_TILT = DEFAULT_TILT

#: Scan settings of the scenario: a camera 0.5–0.8 m away, 35–65° above the table (a robot's
#: head camera looking down at the table), 3–5 clutter objects, any occlusion up to 80 %
#: (self-occlusion of a lying mug alone is about 50 %).
SCENE_OPTIONS = dict(occlusion_range=(0.3, 0.8), elevation_range=(np.radians(35.0), np.radians(65.0)),
                     n_points=20000, noise=0.001)


@dataclass(frozen=True)
class GraspChoice:
    """The chosen grasp and why the others were not.

    ``grasp_world`` ``(7,)`` hand → world (NaN if nothing was feasible); ``log_density`` its
    normalised aligned log density (−inf if none); ``candidates`` drawn; ``feasible`` how many
    passed; ``rejections`` count per reason (:data:`~graspdens.learning.reach.REJECTIONS`);
    ``rehearsal`` what rehearsing the best candidates found (:mod:`.rehearsal`), when asked.
    """

    grasp_world: np.ndarray
    log_density: float
    candidates: int
    feasible: int
    rejections: dict
    rehearsal: Rehearsal | None = None

    @property
    def found(self) -> bool:
        return self.feasible > 0


@dataclass(frozen=True)
class RobotAttempt:
    """One drop–scan–estimate–grasp cycle.

    ``true_pose``/``object_pose``: true and believed object → world poses (equal when
    ``pose_given``); ``pose_error`` (metres, radians) between them; ``grasp_world`` the executed
    hand → world pose and ``grasp_object = inv(true_pose) ∘ grasp_world`` the same grasp in the
    object frame (what exploration learns from); ``success``, ``epsilon``, ``reason`` the trial's
    outcome (``reason`` = :data:`NO_FEASIBLE_GRASP` when nothing could be tried);
    ``seconds`` wall time per phase.
    """

    seed: int
    pose_given: bool
    drop: DropResult
    true_pose: np.ndarray
    object_pose: np.ndarray
    pose_error: tuple
    choice: GraspChoice
    grasp_world: np.ndarray
    grasp_object: np.ndarray
    success: bool
    epsilon: float
    reason: str
    trial: TrialResult | None = None
    seconds: dict = field(default_factory=dict)

    @property
    def rejections(self) -> dict:
        return self.choice.rejections


def log_density(density, poses) -> np.ndarray:
    """Normalised log density at ``poses``: ``ln(unnormalised value) + log_normalizer``."""
    with np.errstate(divide="ignore"):
        return np.log(density.evaluate(poses)) + density.log_normalizer


def near_any(grasps, others, position: float, orientation: float) -> np.ndarray:
    """``(n,)`` bool: ``grasps`` ``(n, 7)`` within ``position`` (m) *and* ``orientation`` (rad)
    of at least one of ``others`` ``(m, 7)`` (same frame)."""
    g = np.asarray(grasps, dtype=np.float64).reshape(-1, 7)
    o = np.asarray(others, dtype=np.float64).reshape(-1, 7)
    out = np.zeros(len(g), dtype=bool)
    for x in o:
        close = np.linalg.norm(g[:, :3] - x[:3], axis=1) <= position
        out |= close & (rotation_distance(g[:, 3:], x[3:]) <= orientation)
    return out


def choose_grasp(density, object_pose, *, obj, reach: ReachModel, candidates: int = 1000,
                 seed: int = 0, table_world=IDENTITY_POSE, simulator_options=None,
                 exclude=None, exclusion=EXCLUSION,
                 uncertainty=CHOICE_UNCERTAINTY, symmetric: bool = False,
                 rehearse: int = 0, rehearsal_error=REHEARSAL_ERROR) -> GraspChoice:
    """Steps 4–6 of the module doc: the most likely achievable grasp given ``object_pose``.

    Candidates are drawn from the aligned density; the choice maximises, among the feasible
    ones, the aligned density *convolved with the pose estimate's error*: a Gaussian error of
    σ_u per axis (``uncertainty = (σ_u m, σ_ur rad)``) on a KDE of kernel σ is the same KDE
    with kernel ``√(σ² + σ_u²)`` — exact in position, the small-angle equivalent for the
    orientation kernel. ``uncertainty=None`` chooses by the density itself (the thesis'
    maximum likelihood). ``log_density`` of the result is the aligned density's own.

    ``symmetric``: the object is a solid of revolution about its +z axis, so the estimate's yaw
    about that axis is arbitrary (uniform) — the score is then also averaged over
    :data:`SYMMETRY_YAWS` turns of the grasp about the axis, ``mean_k p(R_z(2πk/K) ∘ g_obj)``
    with ``g_obj = inv(object_pose) ∘ g``: the expected density over the yaw error.

    ``density``: grasp density in the object frame (:class:`~graspdens.SE3Density`);
    ``object_pose`` ``(7,)`` believed object → world; ``table_world`` ``(7,)`` the believed
    table frame → world (identity: the table top is ``z = 0``); ``obj`` the object for the
    collision test. ``exclude`` ``(m, 7)`` hand → world grasps already tried and failed on
    the object where it lies: candidates within ``exclusion = (metres, radians)`` of one of
    them are rejected first, as :data:`NEAR_FAILED` (the key appears only with ``exclude``).

    ``rehearse = k > 0``: the ``k`` best-scoring feasible candidates are simulated on the
    believed scene under :data:`~graspdens.learning.rehearsal.REHEARSAL_DRAWS` planar pose
    errors of ``rehearsal_error = (σ_t m, σ_r rad)`` and the one with the most rehearsed
    successes is chosen (:mod:`graspdens.learning.rehearsal`); ``0`` (default) does not.
    """
    from ..density import SE3Density

    if not isinstance(density, SE3Density):
        raise TypeError(f"density must be an SE3Density (a grasp density), got {type(density).__name__}")
    if isinstance(candidates, bool) or not isinstance(candidates, (int, np.integer)) \
            or not 1 <= candidates <= 1_000_000:
        raise ValueError(f"candidates must be an int within [1, 1000000], got {candidates!r}")
    pose = as_pose(object_pose, "object_pose")
    uncertainty = check_uncertainty(uncertainty)      # before any draw or collision test
    symmetric = check_flag(symmetric, "symmetric")
    k_rehearse, rehearsal_error = check_rehearsal(rehearse, rehearsal_error)
    table_world = as_pose(table_world, "table_world")
    aligned = density.transformed(pose)
    g = aligned.sample(int(candidates), seed=seed)
    sim = GraspSimulator(obj, table=compose_poses(invert_pose(pose), table_world),
                         **(simulator_options or {}))
    ok, counts = feasible_grasps(g, reach, sim, pose)
    if exclude is not None and len(np.asarray(exclude).reshape(-1, 7)):
        near = ok & near_any(g, exclude, *exclusion)
        ok &= ~near
        counts = {NEAR_FAILED: int(near.sum()), **counts}
    elif exclude is not None:
        counts = {NEAR_FAILED: 0, **counts}
    if not ok.any():
        return GraspChoice(np.full(7, np.nan), float("-inf"), len(g), 0, counts)
    idx = np.flatnonzero(ok)
    if symmetric:
        score = _yaw_averaged(_smoothed(density, uncertainty), compose_poses(invert_pose(pose)[None, :], g[idx]))
    else:
        score = log_density(_smoothed(aligned, uncertainty), g[idx])
    if k_rehearse:
        top = idx[np.argsort(-score, kind="stable")[:k_rehearse]]
        tried = rehearse_grasps(sim, g[top], pose, table_world, error=rehearsal_error,
                                draws=REHEARSAL_DRAWS, seed=seed)
        best = top[tried.chosen]
    else:
        tried, best = None, idx[int(np.argmax(score))]
    return GraspChoice(g[best], float(log_density(aligned, g[best][None])[0]), len(g), len(idx), counts,
                       tried)


def check_flag(value, name: str) -> bool:
    """``value`` as a bool, else TypeError naming ``name``."""
    if not isinstance(value, (bool, np.bool_)):
        raise TypeError(f"{name} must be a bool, got {type(value).__name__}")
    return bool(value)


def check_uncertainty(uncertainty) -> tuple[float, float] | None:
    """``None`` or a pair ``(σ_t m, σ_r rad)`` of finite numbers ≥ 0 (σ_r ≤ π)."""
    if uncertainty is None:
        return None
    return check_error_pair(uncertainty, "uncertainty", "None or a pair (metres, radians)")


#: Turns about the axis of an object of revolution averaged by a symmetric choice (5° apart:
#: finer than the smoothed kernels' ≈ 0.1 rad angular width at the objects' 3–4 cm radius).
SYMMETRY_YAWS = 72


def _yaw_averaged(density, grasps_object) -> np.ndarray:
    """``log mean_k density(R_z(2πk/K) ∘ g)`` for object-frame grasps ``(n, 7)``."""
    k = np.arange(SYMMETRY_YAWS)
    half = np.pi * k / SYMMETRY_YAWS
    turns = np.zeros((SYMMETRY_YAWS, 7))
    turns[:, 3], turns[:, 6] = np.cos(half), np.sin(half)
    n = len(grasps_object)
    turned = compose_poses(np.repeat(turns, n, axis=0), np.tile(grasps_object, (SYMMETRY_YAWS, 1)))
    values = density.evaluate(turned).reshape(SYMMETRY_YAWS, n).mean(axis=0)
    with np.errstate(divide="ignore"):
        return np.log(values)


def _smoothed(density, uncertainty):
    """The density whose kernels are widened by the (checked) pose-error kernel ``uncertainty``
    (:func:`choose_grasp`)."""
    u = uncertainty
    if u is None or (u[0] == 0 and u[1] == 0):
        return density
    return density.with_bandwidths(
        position_bandwidth=math.hypot(density.position_bandwidth, u[0]),
        orientation_bandwidth=min(math.pi, math.hypot(density.orientation_bandwidth, u[1])))


class RobotScenario:
    """The simulated robot of SPEC §10 for one object (module doc).

    Parameters: ``obj`` built-in name, mesh path or GraspObject; ``reach`` the
    :class:`ReachModel`; ``candidates`` grasps drawn per attempt; ``chains`` pose-search chains;
    ``scene_options`` overrides of :data:`SCENE_OPTIONS` (keywords of
    :func:`graspdens.scenes.make_cluttered_scene`); ``drop_options`` keywords of
    :func:`drop_object`; ``simulator_options`` keywords of :class:`GraspSimulator` (not ``table``);
    ``choice_uncertainty`` the pose-error kernel of the grasp choice (:func:`choose_grasp`,
    default :data:`CHOICE_UNCERTAINTY`, ``None`` for plain maximum likelihood);
    ``symmetric`` the object is a solid of revolution about its +z axis (its estimated yaw is
    arbitrary: the choice averages over it, :func:`choose_grasp`);
    ``rehearse`` how many of the best feasible candidates are rehearsed on the believed scene
    under planar pose errors of ``rehearsal_error`` before one is executed (0: none;
    :mod:`graspdens.learning.rehearsal`);
    ``pose_prior`` the support prior of the pose estimate
    (:data:`~graspdens.learning.support.SUPPORT_PRIORS`, or ``"auto"``: ``"upright"`` when the
    drop's release tilt is at most :data:`UPRIGHT_TILT` — such drops settle on the base — else
    ``"plane"``).
    """

    def __init__(self, obj, *, reach: ReachModel | None = None, candidates: int = 1000,
                 chains: int = 8, scene_options: dict | None = None, drop_options: dict | None = None,
                 simulator_options: dict | None = None, pose_prior: str = "auto",
                 choice_uncertainty=CHOICE_UNCERTAINTY, symmetric: bool = False,
                 rehearse: int = REHEARSE, rehearsal_error=REHEARSAL_ERROR):
        from .. import visual
        from .support import SUPPORT_PRIORS

        self.object = load_object(obj)
        self.reach = ReachModel() if reach is None else reach
        if not isinstance(self.reach, ReachModel):
            raise TypeError(f"reach must be a ReachModel, got {type(self.reach).__name__}")
        self.candidates = candidates
        self.chains = chains
        self.choice_uncertainty = check_uncertainty(choice_uncertainty)
        self.symmetric = check_flag(symmetric, "symmetric")
        self.rehearse, self.rehearsal_error = check_rehearsal(rehearse, rehearsal_error)
        self.scene_options = {**SCENE_OPTIONS, **(scene_options or {})}
        self.drop_options = dict(drop_options or {})
        self.simulator_options = dict(simulator_options or {})
        if "table" in self.simulator_options:
            raise ValueError("simulator_options must not set 'table': the scenario places it")
        if pose_prior == "auto":
            tilt = float(self.drop_options.get("tilt", DEFAULT_TILT))
            pose_prior = "upright" if tilt <= UPRIGHT_TILT else "plane"
        if pose_prior not in SUPPORT_PRIORS:
            raise ValueError(f"pose_prior must be 'auto' or one of {SUPPORT_PRIORS}, got {pose_prior!r}")
        self.pose_prior = pose_prior
        self.mesh = self.object.trimesh()
        self.voxel = visual.default_voxel(visual.cloud_diameter(self.object.vertices))
        self.model = visual.mesh_surface_model(self.mesh, voxel=self.voxel, seed=0)

    # ------------------------------------------------------------------ steps
    def drop(self, seed: int) -> DropResult:
        return drop_object(self.object, seed, **self.drop_options)

    def scan(self, drop: DropResult, seed: int):
        """A :class:`graspdens.scenes.Scene` of the dropped object among clutter."""
        from ..scenes import make_cluttered_scene

        return make_cluttered_scene(self.mesh, target_pose=drop.pose,
                                    seed=np.random.SeedSequence([int(seed), 1]), **self.scene_options)

    def estimate_pose(self, points, *, seed: int = 0, viewpoint=None, table_world=IDENTITY_POSE):
        """Pose estimate of the object (object → world) in world-frame ``points``: a
        :class:`~graspdens.learning.support.TablePoseEstimate` (``.pose``), found in the table
        frame ``table_world`` (table frame → world; identity: the table top is ``z = 0``) under
        :attr:`pose_prior`, with free-space reasoning when ``viewpoint`` (world) is given."""
        from dataclasses import replace

        from .. import visual
        from ..conventions import transform_points
        from .support import estimate_pose_on_table

        table_world = as_pose(table_world, "table_world")
        to_table = invert_pose(table_world)
        pts = transform_points(to_table, np.asarray(points, dtype=np.float64))
        vp = None if viewpoint is None else transform_points(to_table, np.asarray(viewpoint, dtype=np.float64))
        scene = visual.scene_model(pts, voxel=self.voxel, viewpoint=vp, remove_plane=True)
        est = estimate_pose_on_table(self.model, scene, self.object.vertices, prior=self.pose_prior,
                                     chains=self.chains, seed=seed, viewpoint=vp,
                                     scan_points=None if vp is None else pts, voxel=self.voxel)
        return replace(est, pose=compose_poses(table_world, est.pose))

    def choose(self, density, object_pose, *, seed: int = 0, table_world=IDENTITY_POSE,
               exclude=None, exclusion=EXCLUSION) -> GraspChoice:
        return choose_grasp(density, object_pose, obj=self.object, reach=self.reach,
                            candidates=self.candidates, seed=seed, table_world=table_world,
                            simulator_options=self.simulator_options, exclude=exclude,
                            exclusion=exclusion, uncertainty=self.choice_uncertainty,
                            symmetric=self.symmetric, rehearse=self.rehearse,
                            rehearsal_error=self.rehearsal_error)

    def execute(self, grasp_world, true_pose) -> tuple[TrialResult, np.ndarray]:
        """The trial in the true object frame: ``(result, grasp_object)``."""
        inv = invert_pose(as_pose(true_pose, "true_pose"))
        g_obj = compose_poses(inv, as_pose(grasp_world, "grasp_world"))
        sim = GraspSimulator(self.object, table=inv, **self.simulator_options)
        return sim.trial(g_obj), g_obj

    # ------------------------------------------------------------------ one attempt
    def perceive(self, seed: int, *, pose_given: bool = False) -> Perception:
        """Steps 1–3: drop (seed ``seed``), scan and estimate (or take the true pose)."""
        t = {}
        t0 = time.perf_counter()
        drop = self.drop(seed)
        true_pose = drop.pose
        t["drop"] = time.perf_counter() - t0
        if pose_given:
            pose = true_pose.copy()
        else:
            t1 = time.perf_counter()
            scene = self.scan(drop, seed)
            t["scan"] = time.perf_counter() - t1
            t1 = time.perf_counter()
            pose = self.estimate_pose(scene.points, seed=_derived(seed, 2),
                                      viewpoint=scene.camera_pose[:3]).pose
            t["pose"] = time.perf_counter() - t1
        err = (float(np.linalg.norm(pose[:3] - true_pose[:3])),
               float(rotation_distance(pose[3:], true_pose[3:])))
        return Perception(int(seed), bool(pose_given), drop, pose, err, t)

    def act(self, density, seen: Perception, *, seed: int, exclude=None,
            exclusion=EXCLUSION) -> RobotAttempt:
        """Steps 4–7 on a perceived resting object: choose (candidates drawn with ``seed``,
        those near ``exclude`` rejected) and execute."""
        t = dict(seen.seconds)
        t0 = time.perf_counter()
        true_pose, pose = seen.drop.pose, seen.object_pose
        choice = self.choose(density, pose, seed=seed, exclude=exclude, exclusion=exclusion)
        t["choice"] = time.perf_counter() - t0
        if not choice.found:
            nan = np.full(7, np.nan)
            t["total"] = sum(t.values())
            return RobotAttempt(seen.seed, seen.pose_given, seen.drop, true_pose, pose, seen.pose_error,
                                choice, nan, nan, False, 0.0, NO_FEASIBLE_GRASP, None, t)
        t1 = time.perf_counter()
        result, g_obj = self.execute(choice.grasp_world, true_pose)
        t["trial"] = time.perf_counter() - t1
        t["total"] = sum(v for k, v in t.items() if k != "total")
        return RobotAttempt(seen.seed, seen.pose_given, seen.drop, true_pose, pose, seen.pose_error,
                            choice, choice.grasp_world, g_obj, result.success, result.epsilon,
                            result.reason, result, t)

    def attempt(self, density, seed: int, *, pose_given: bool = False) -> RobotAttempt:
        """Drop, (scan, estimate,) choose and execute; see the module doc."""
        return self.act(density, self.perceive(seed, pose_given=pose_given), seed=_derived(seed, 3))


@dataclass(frozen=True)
class Perception:
    """Steps 1–3 of an attempt: the drop, the believed pose ``object_pose`` (object → world)
    and its error ``(metres, radians)`` from the truth, wall ``seconds`` per phase."""

    seed: int
    pose_given: bool
    drop: DropResult
    object_pose: np.ndarray
    pose_error: tuple
    seconds: dict


def _derived(seed: int, stream: int) -> int:
    """An independent 63-bit seed for one step of attempt ``seed``."""
    return int(np.random.SeedSequence([int(seed), stream]).generate_state(1, np.uint64)[0] >> 1)
