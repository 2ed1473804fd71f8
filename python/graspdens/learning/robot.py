"""The robot scenario in simulation (thesis Chapter 4, SPEC §10).

One *attempt*, world frame with the table top the plane ``z = 0``:

1. **drop** — the object falls onto the table from a random orientation and settles
   (:func:`~graspdens.learning.drop.drop_object`); its resting pose ``P`` (object → world) is
   the truth, never shown to the robot;
2. **scan** — a depth view of the table with clutter and range noise
   (:func:`graspdens.scenes.make_cluttered_scene` with the target fixed at ``P``);
3. **pose estimate** — ``P̂ = estimate_pose(model, scene)`` with the object's mesh visual model
   (:func:`graspdens.visual.mesh_surface_model`, voxel = diameter / 40) and the scan's model
   with the table plane removed;
4. **alignment** — ``density.transformed(P̂)`` is the grasp density over hand → world poses;
   ``candidates`` (1 000) grasps are drawn from it and each gets its log density;
5. **reach** — candidates the arm cannot execute are rejected
   (:mod:`graspdens.learning.reach`: approach cone, workspace, no start-pose penetration of the
   table or of the object *as estimated*);
6. **choice** — the feasible candidate of highest aligned density;
7. **execution** — the trial of SPEC §6 with the table, in the object frame of the *true* pose:
   ``g_obj = inv(P) ∘ g_world`` and table ``T = inv(P)`` (the world frame seen from the object).
   The outcome is recorded in the object frame, ready to be learned from.

``attempt(density, seed, pose_given=True)`` skips 2–3 and uses ``P`` itself: the same
constraints with a perfect pose, the baseline of the issue's "within 10 points" target.
Everything is a pure function of ``seed``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from ..conventions import IDENTITY_POSE, as_pose, compose_poses, invert_pose, rotation_distance
from ..grasp.objects import load_object
from ..grasp.simulator import GraspSimulator, TrialResult
from .drop import DropResult, drop_object
from .reach import ReachModel, feasible_grasps

__all__ = ["RobotScenario", "RobotAttempt", "GraspChoice", "NO_FEASIBLE_GRASP", "choose_grasp"]

#: ``RobotAttempt.reason`` when every candidate was rejected (no trial is run).
NO_FEASIBLE_GRASP = "no feasible grasp"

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
    passed; ``rejections`` count per reason (:data:`~graspdens.learning.reach.REJECTIONS`).
    """

    grasp_world: np.ndarray
    log_density: float
    candidates: int
    feasible: int
    rejections: dict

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


def choose_grasp(density, object_pose, *, obj, reach: ReachModel, candidates: int = 1000,
                 seed: int = 0, table_world=IDENTITY_POSE, simulator_options=None) -> GraspChoice:
    """Steps 4–6 of the module doc: the most likely achievable grasp given ``object_pose``.

    ``density``: grasp density in the object frame (:class:`~graspdens.SE3Density`);
    ``object_pose`` ``(7,)`` believed object → world; ``table_world`` ``(7,)`` the believed
    table frame → world (identity: the table top is ``z = 0``); ``obj`` the object for the
    collision test.
    """
    from ..density import SE3Density

    if not isinstance(density, SE3Density):
        raise TypeError(f"density must be an SE3Density (a grasp density), got {type(density).__name__}")
    if isinstance(candidates, bool) or not isinstance(candidates, (int, np.integer)) \
            or not 1 <= candidates <= 1_000_000:
        raise ValueError(f"candidates must be an int within [1, 1000000], got {candidates!r}")
    pose = as_pose(object_pose, "object_pose")
    table_world = as_pose(table_world, "table_world")
    aligned = density.transformed(pose)
    g = aligned.sample(int(candidates), seed=seed)
    sim = GraspSimulator(obj, table=compose_poses(invert_pose(pose), table_world),
                         **(simulator_options or {}))
    ok, counts = feasible_grasps(g, reach, sim, pose)
    if not ok.any():
        return GraspChoice(np.full(7, np.nan), float("-inf"), len(g), 0, counts)
    idx = np.flatnonzero(ok)
    logp = log_density(aligned, g[idx])
    best = idx[int(np.argmax(logp))]
    return GraspChoice(g[best], float(logp.max()), len(g), len(idx), counts)


class RobotScenario:
    """The simulated robot of SPEC §10 for one object (module doc).

    Parameters: ``obj`` built-in name, mesh path or GraspObject; ``reach`` the
    :class:`ReachModel`; ``candidates`` grasps drawn per attempt; ``chains`` pose-search chains;
    ``scene_options`` overrides of :data:`SCENE_OPTIONS` (keywords of
    :func:`graspdens.scenes.make_cluttered_scene`); ``drop_options`` keywords of
    :func:`drop_object`; ``simulator_options`` keywords of :class:`GraspSimulator` (not ``table``).
    """

    def __init__(self, obj, *, reach: ReachModel | None = None, candidates: int = 1000,
                 chains: int = 8, scene_options: dict | None = None, drop_options: dict | None = None,
                 simulator_options: dict | None = None):
        from .. import visual

        self.object = load_object(obj)
        self.reach = ReachModel() if reach is None else reach
        if not isinstance(self.reach, ReachModel):
            raise TypeError(f"reach must be a ReachModel, got {type(self.reach).__name__}")
        self.candidates = candidates
        self.chains = chains
        self.scene_options = {**SCENE_OPTIONS, **(scene_options or {})}
        self.drop_options = dict(drop_options or {})
        self.simulator_options = dict(simulator_options or {})
        if "table" in self.simulator_options:
            raise ValueError("simulator_options must not set 'table': the scenario places it")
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

    def estimate_pose(self, points, *, seed: int = 0, viewpoint=None):
        """Pose estimate (:class:`graspdens.PoseEstimate`) of the object in world-frame points."""
        from .. import visual
        from ..pose import estimate_pose

        scene = visual.scene_model(points, voxel=self.voxel, viewpoint=viewpoint, remove_plane=True)
        return estimate_pose(self.model, scene, chains=self.chains, seed=seed)

    def choose(self, density, object_pose, *, seed: int = 0, table_world=IDENTITY_POSE) -> GraspChoice:
        return choose_grasp(density, object_pose, obj=self.object, reach=self.reach,
                            candidates=self.candidates, seed=seed, table_world=table_world,
                            simulator_options=self.simulator_options)

    def execute(self, grasp_world, true_pose) -> tuple[TrialResult, np.ndarray]:
        """The trial in the true object frame: ``(result, grasp_object)``."""
        inv = invert_pose(as_pose(true_pose, "true_pose"))
        g_obj = compose_poses(inv, as_pose(grasp_world, "grasp_world"))
        sim = GraspSimulator(self.object, table=inv, **self.simulator_options)
        return sim.trial(g_obj), g_obj

    # ------------------------------------------------------------------ one attempt
    def attempt(self, density, seed: int, *, pose_given: bool = False) -> RobotAttempt:
        """Drop, (scan, estimate,) choose and execute; see the module doc."""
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
        t1 = time.perf_counter()
        choice = self.choose(density, pose, seed=_derived(seed, 3))
        t["choice"] = time.perf_counter() - t1
        if not choice.found:
            nan = np.full(7, np.nan)
            t["total"] = time.perf_counter() - t0
            return RobotAttempt(int(seed), pose_given, drop, true_pose, pose, err, choice, nan, nan,
                                False, 0.0, NO_FEASIBLE_GRASP, None, t)
        t1 = time.perf_counter()
        result, g_obj = self.execute(choice.grasp_world, true_pose)
        t["trial"] = time.perf_counter() - t1
        t["total"] = time.perf_counter() - t0
        return RobotAttempt(int(seed), pose_given, drop, true_pose, pose, err, choice,
                            choice.grasp_world, g_obj, result.success, result.epsilon,
                            result.reason, result, t)


def _derived(seed: int, stream: int) -> int:
    """An independent 63-bit seed for one step of attempt ``seed``."""
    return int(np.random.SeedSequence([int(seed), stream]).generate_state(1, np.uint64)[0] >> 1)
