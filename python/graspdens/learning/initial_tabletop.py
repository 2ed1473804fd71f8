"""Initial grasp densities for an object standing on a table: vision under reaching constraints.

The vision-based initial density (:mod:`.initial`) approaches every surface point along its
inward normal. For an object standing on a table most of those grasps cannot be executed:

* the arm reaches the object from above and from the side, never from below the table top
  (the approach cone of :class:`~.reach.ReachModel`); a bowl's outer wall faces *down*, so its
  inward normals point up and out of the cone;
* the open Barrett hand is a 30 cm star of fingers around a 44.5 mm palm: a side approach
  low on a 10 cm object puts palm or fingers into the table.

Measured (``docs/robot.md``): of 60 000 draws from the vision-based densities of the goblet,
the wine glass and the teapot, 735 / 1 558 / 784 pass the cone and start free of table and
object, and 0 / 2 / 0 of those succeed — exploration seeded there learns nothing. The thesis'
robot combines its grasp density with reaching constraints; a tabletop initial density does
the same from the start: each particle is

1. a surface point ``p`` of the visual model (systematic resampling, ∝ its weights);
2. an approach axis ``a`` uniform on the arm's cone — the spherical cap of half-angle
   ``max_tilt`` around the table's downward normal — instead of the inward normal (the surface
   normal says little about which side approaches clear the table; measured on the goblet,
   uniform random approaches through surface points succeed 1.3 % of the feasible ones);
3. a spin about ``a`` uniform in ``[0, 2π)``;
4. the palm centre at ``p − s·a``, ``s ~ U[standoff]`` behind the surface point along the
   approach (the successful random grasps of the goblet start 3–16 mm short of the point);
5. kept only if the open hand at that pose penetrates neither the object nor the table
   (:meth:`GraspSimulator.initial_collision`), which also enforces the reach cone exactly.

Candidates are drawn in batches until ``n`` are feasible; the density is the KDE of the first
``n`` feasible candidates with narrow kernels (σ_t 1 mm, σ_r 0.01 rad) so that its own draws
stay feasible. Deterministic for a given seed.
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import NDArray

from ..conventions import matrix_from_quat
from ..density import R3S2Density, SE3Density
from ..grasp.density import approach_poses
from .initial import check_count, check_positive, check_seed, check_standoff, check_visual_model, _object_mesh

__all__ = [
    "TABLETOP_STANDOFF",
    "TABLETOP_POSITION_BANDWIDTH",
    "TABLETOP_ORIENTATION_BANDWIDTH",
    "cone_directions",
    "tabletop_density",
    "object_tabletop_density",
]

#: Range (m) of the palm centre's distance behind its surface point, along the approach axis.
TABLETOP_STANDOFF = (0.0, 0.02)
#: Kernel bandwidths: σ_t (m) and σ_r (rad).
TABLETOP_POSITION_BANDWIDTH = 0.001
TABLETOP_ORIENTATION_BANDWIDTH = 0.01
#: Candidates tested per batch (at most; 25 per grasp still missing, at least 500 — a few
#: percent are feasible), and the most tested before giving up.
BATCH = 20_000
MIN_BATCH = 500
MAX_CANDIDATES = 4_000_000


def cone_directions(axis: NDArray[np.float64], half_angle: float, n: int,
                    rng: np.random.Generator) -> NDArray[np.float64]:
    """``n`` unit vectors uniform on the spherical cap ``{u : u·axis ≥ cos half_angle}``.

    Uniform on the cap ⇔ ``cos θ ~ U[cos half_angle, 1]`` (Archimedes) and the azimuth uniform.
    """
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis)
    c = rng.uniform(math.cos(half_angle), 1.0, n)
    phi = rng.uniform(0.0, 2.0 * math.pi, n)
    s = np.sqrt(np.clip(1.0 - c * c, 0.0, None))
    helper = np.array([1.0, 0.0, 0.0]) if abs(axis[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    return c[:, None] * axis + s[:, None] * (np.cos(phi)[:, None] * e1 + np.sin(phi)[:, None] * e2)


def tabletop_density(visual_model: R3S2Density, simulator, *, max_tilt: float = math.pi / 2,
                     n: int = 3000, standoff: tuple[float, float] | float = TABLETOP_STANDOFF,
                     position_bandwidth: float = TABLETOP_POSITION_BANDWIDTH,
                     orientation_bandwidth: float = TABLETOP_ORIENTATION_BANDWIDTH,
                     seed: int = 0, max_candidates: int = MAX_CANDIDATES,
                     progress: bool = False) -> SE3Density:
    """Initial density of feasible grasps around an object on a table (module doc).

    ``simulator``: a :class:`~graspdens.grasp.GraspSimulator` of the object *with its table*
    (``table=T``, the table's frame in the object frame); the arm's cone is the cap of
    half-angle ``max_tilt`` (rad) around the table's downward normal ``−R(T)·e_z``.
    ``visual_model``: the surface-point model (object frame) whose points anchor the grasps.
    Raises ``ValueError`` when fewer than ``n`` feasible grasps exist among ``max_candidates``.
    """
    model = check_visual_model(visual_model)
    n = check_count(n)
    lo, hi = check_standoff(standoff)
    st = check_positive(position_bandwidth, "position_bandwidth")
    sr = check_positive(orientation_bandwidth, "orientation_bandwidth", hi=math.pi)
    mt = check_positive(max_tilt, "max_tilt", hi=math.pi)
    seed = check_seed(seed)
    max_candidates = check_count(max_candidates, "max_candidates", hi=10**9)
    table = getattr(simulator, "table", None)
    if table is None:
        raise ValueError("simulator has no table: build it as GraspSimulator(obj, table=T)")
    down = -matrix_from_quat(np.asarray(table, dtype=np.float64)[3:])[:, 2]

    kept: list[NDArray[np.float64]] = []
    found = tested = 0
    stream = np.random.SeedSequence(seed)
    bar = _progress(n, progress)
    while found < n:
        if tested >= max_candidates:
            raise ValueError(f"only {found} of {n} feasible tabletop grasps among {tested} candidates: "
                             "the hand cannot reach this object on its table within the approach cone")
        batch_seed, = stream.spawn(1)
        pick, direction, spin, offset = (int(s) for s in batch_seed.generate_state(4, dtype=np.uint64))
        m = min(max(MIN_BATCH, 25 * (n - found)), BATCH, max_candidates - tested)
        points = model.resample(m, seed=pick).particles[:, :3]
        rng = np.random.default_rng(direction)
        approach = cone_directions(down, mt, m, rng)
        poses = approach_poses(points, -approach, standoff=0.0, seed=spin)
        s = np.random.default_rng(offset).uniform(lo, hi, m)
        poses[:, :3] -= s[:, None] * approach
        ok = ~simulator.initial_collision(poses)
        tested += m
        take = poses[ok][: n - found]
        kept.append(take)
        found += len(take)
        if bar is not None:
            bar.update(len(take))
    if bar is not None:
        bar.close()
    return SE3Density(np.concatenate(kept), position_bandwidth=st, orientation_bandwidth=sr)


def object_tabletop_density(obj, *, table=(0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0),
                            max_tilt: float = math.pi / 2, n: int = 3000,
                            standoff: tuple[float, float] | float = TABLETOP_STANDOFF,
                            position_bandwidth: float = TABLETOP_POSITION_BANDWIDTH,
                            orientation_bandwidth: float = TABLETOP_ORIENTATION_BANDWIDTH,
                            voxel: float | None = None, seed: int = 0,
                            simulator_options: dict | None = None,
                            progress: bool = False) -> SE3Density:
    """Tabletop initial density of an object (built-in name, mesh path, GraspObject or mesh):
    its mesh's surface-point model (voxel = diameter / 40 by default) standing on ``table``
    (the table's frame in the object frame; default: the object's base plane ``z = 0``, as it
    stands upright) → :func:`tabletop_density`. ``simulator_options``: other keywords of
    :class:`~graspdens.grasp.GraspSimulator` (e.g. ``spread``), not ``table``.
    """
    from .. import visual
    from ..grasp import GraspSimulator

    options = dict(simulator_options or {})
    if "table" in options:
        raise ValueError("give the table as table=, not in simulator_options")
    sim = GraspSimulator(obj, table=table, **options)
    model = visual.mesh_surface_model(_object_mesh(obj), voxel=voxel, seed=check_seed(seed))
    return tabletop_density(model, sim, max_tilt=max_tilt, n=n, standoff=standoff,
                            position_bandwidth=position_bandwidth,
                            orientation_bandwidth=orientation_bandwidth, seed=seed,
                            progress=progress)


def _progress(total: int, enabled: bool):
    if not enabled:
        return None
    from tqdm import tqdm
    return tqdm(total=total, desc="tabletop grasps", unit="grasp", leave=False)
