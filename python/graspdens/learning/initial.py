"""Vision-based initial grasp densities (thesis Section 5.4.2, SPEC §5), and the two other
bootstraps: edge models (:mod:`.initial_edges`) and demonstrations (:mod:`.initial_demos`).

A surface-point visual model (an :class:`~graspdens.R3S2Density` of oriented points) becomes an
:class:`~graspdens.SE3Density` of hand poses (hand → object frame, metres):

* each particle is one visual particle ``(p, n)``, chosen by systematic resampling of the model
  (∝ its weights, so area-uniform for a voxelised surface model), with ``n`` the *outward*
  normal;
* the hand's approach axis (+z) is the inward normal ``−n``;
* its spin about the approach axis is uniform in [0, 2π) (the thesis' "rotation of the hand
  around the wrist selected from a uniform distribution on [0, 2π[");
* its palm centre is at ``p + s·n``, the stand-off ``s ~ U[lo, hi]`` (metres), one draw per
  particle.

Why these defaults (measured in ``docs/initial_densities.md``): the simulated trial (SPEC §6)
moves the hand at most 5 mm along +z before closing, so a grasp works only if the palm starts
outside the object and within ≈ 5 mm of it: the stand-off range ``[1, 4] mm`` keeps the particles
there. Samples drawn from the density — what exploration executes — must stay where the
particles are, and the kernels are isotropic:

* σ_t = 1 mm: the kernel's component along the approach axis, added to ``U[1, 4] mm``, leaves
  ≈ 2 % of the palms inside the surface and ≈ 2 % beyond the 5 mm reach;
* σ_r = 0.005 rad: most successful particles have the palm *flush* with the surface (several
  palm contacts); a tilt ``θ`` lowers the 44.5 mm palm's rim by ``0.0445·θ`` m, which stays
  within the simulator's 0.5 mm contact tolerance only for ``θ ≲ 0.011 rad`` (measured: a
  0.02 rad tilt of the mug's successful particles keeps 37 % of them successful). The kernel's
  tilt is Rayleigh with scale ``σ_r/√2``, so at 0.005 rad 99 % of the samples tilt by less than
  0.011 rad (at 0.01 rad only 70 %: the mug's samples then succeed 3.3 % instead of 5.0 %).

With such narrow kernels the density needs many particles to cover the surface broadly:
3 000 by default (one per ≈ 4 × 4 mm patch of a 10 cm cup, each with its own spin).
"""
from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from ..density import R3S2Density, SE3Density
from ..grasp.density import approach_poses

__all__ = [
    "DEFAULT_N",
    "DEFAULT_ORIENTATION_BANDWIDTH",
    "DEFAULT_POSITION_BANDWIDTH",
    "DEFAULT_STANDOFF",
    "MAX_PARTICLES",
    "object_initial_density",
    "orient_outward",
    "vision_density",
]

#: Stand-off range (m) of the palm centre from the surface, along the outward normal.
DEFAULT_STANDOFF = (0.001, 0.004)
#: Kernel bandwidths of vision-based initial densities: σ_t (m) and σ_r (rad).
DEFAULT_POSITION_BANDWIDTH = 0.001
DEFAULT_ORIENTATION_BANDWIDTH = 0.005
#: Default number of particles.
DEFAULT_N = 3000
#: Largest particle count accepted (a guard against typos: 10⁶ poses are 56 MB).
MAX_PARTICLES = 1_000_000


# ----------------------------------------------------------------------------- validation

def check_count(n, name: str = "n", *, lo: int = 1, hi: int = MAX_PARTICLES) -> int:
    """``n`` as an int in ``[lo, hi]``, else TypeError / ValueError naming ``name``."""
    if isinstance(n, (bool, np.bool_)) or not isinstance(n, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(n).__name__}")
    if not lo <= n <= hi:
        raise ValueError(f"{name} must be in [{lo}, {hi}], got {n}")
    return int(n)


def check_positive(x, name: str, *, hi: float = math.inf) -> float:
    """``x`` as a finite float in ``(0, hi]``."""
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, float, np.integer, np.floating)):
        raise TypeError(f"{name} must be a number, got {type(x).__name__}")
    v = float(x)
    if not (math.isfinite(v) and 0 < v <= hi):
        raise ValueError(f"{name} must be finite and in (0, {hi:g}], got {x!r}")
    return v


def check_bandwidth_pair(pair, name: str, *, hi_t: float = 1.0) -> tuple[float, float]:
    """``(σ_t, σ_r)``: a pair of positive finite numbers, σ_t ≤ ``hi_t`` m and σ_r ≤ π rad."""
    try:
        sigma_t, sigma_r = pair
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair (σ_t m, σ_r rad), got {pair!r}") from None
    return (check_positive(sigma_t, f"{name}[0] (σ_t, m)", hi=hi_t),
            check_positive(sigma_r, f"{name}[1] (σ_r, rad)", hi=math.pi))


def check_standoff(standoff) -> tuple[float, float]:
    """``(lo, hi)`` metres with ``0 <= lo <= hi <= 0.1`` (a scalar means ``lo = hi``)."""
    if isinstance(standoff, (int, float, np.integer, np.floating)) and not isinstance(standoff, (bool, np.bool_)):
        standoff = (standoff, standoff)
    try:
        lo, hi = (float(v) for v in standoff)
    except (TypeError, ValueError):
        raise TypeError(f"standoff must be a distance or a pair (lo, hi) in metres, got {standoff!r}") from None
    if not (math.isfinite(lo) and math.isfinite(hi) and 0 <= lo <= hi <= 0.1):
        raise ValueError(f"standoff must satisfy 0 <= lo <= hi <= 0.1 m, got ({lo}, {hi})")
    return lo, hi


def check_seed(seed) -> int:
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)):
        raise TypeError(f"seed must be an int, got {type(seed).__name__}")
    if not 0 <= int(seed) < 2**63:
        raise ValueError(f"seed must be in [0, 2**63), got {seed}")
    return int(seed)


def check_visual_model(model, what: str = "visual_model") -> R3S2Density:
    if not isinstance(model, R3S2Density):
        raise TypeError(f"{what} must be an R3S2Density (e.g. from graspdens.visual), got {type(model).__name__}")
    if len(model) == 0:
        raise ValueError(f"{what} has no particles")
    return model


# ----------------------------------------------------------------------------- normals

def orient_outward(points: NDArray[np.float64], normals: NDArray[np.float64], outward) -> NDArray[np.float64]:
    """Signs of axial ``normals`` ``(n, 3)`` made to point out of the object.

    ``outward``: ``None`` keeps the signs (a mesh model: its face normals are outward);
    ``"centroid"`` flips each normal to point away from the points' centroid, ``n·(p − c) ≥ 0``
    (right for convex-ish shapes seen from all sides, wrong inside a cup's cavity);
    a viewpoint ``(3,)`` (the scanner's position, metres, model frame) flips them towards it,
    ``n·(v − p) ≥ 0`` — a sensor only sees outward-facing surface, so this is exact for a
    single-view scan.
    """
    if outward is None:
        return normals
    if isinstance(outward, str):
        if outward != "centroid":
            raise ValueError(f"outward must be None, 'centroid' or a viewpoint (3,), got {outward!r}")
        toward = points - points.mean(axis=0)
    else:
        try:
            v = np.asarray(outward, dtype=np.float64)
        except (TypeError, ValueError):
            raise TypeError(f"outward viewpoint must be numbers, got {outward!r}") from None
        if v.shape != (3,) or not np.all(np.isfinite(v)):
            raise ValueError(f"outward viewpoint must be a finite (3,) position in metres, got shape {v.shape}")
        toward = v - points
    flip = np.einsum("ij,ij->i", normals, toward) < 0
    out = normals.copy()
    out[flip] *= -1.0
    return out


# ----------------------------------------------------------------------------- densities

def vision_density(visual_model: R3S2Density, *, n: int = DEFAULT_N,
                   standoff: tuple[float, float] | float = DEFAULT_STANDOFF, outward=None,
                   position_bandwidth: float = DEFAULT_POSITION_BANDWIDTH,
                   orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH,
                   seed: int = 0) -> SE3Density:
    """Initial grasp density from a surface-point visual model (thesis Section 5.4.2).

    ``n`` particles, each from a visual particle ``(p, n̂)`` chosen by systematic resampling:
    approach axis ``−n̂`` (``n̂`` made outward by ``outward``, see :func:`orient_outward`),
    spin uniform in [0, 2π), palm centre ``p + s·n̂`` with ``s ~ U[standoff]`` (m). Kernels:
    ``position_bandwidth`` σ_t (m), ``orientation_bandwidth`` σ_r (rad, SPEC §9 convention).
    Deterministic for a given ``seed``.
    """
    model = check_visual_model(visual_model)
    n = check_count(n)
    lo, hi = check_standoff(standoff)
    st = check_positive(position_bandwidth, "position_bandwidth")
    sr = check_positive(orientation_bandwidth, "orientation_bandwidth", hi=math.pi)
    seed = check_seed(seed)
    pick_seed, spin_seed, standoff_seed = np.random.SeedSequence(seed).generate_state(3, dtype=np.uint64)
    chosen = model.resample(n, seed=int(pick_seed)).particles
    points, normals = chosen[:, :3], chosen[:, 3:]
    normals = normals / np.linalg.norm(normals, axis=1, keepdims=True)
    normals = orient_outward(points, normals, outward)
    poses = approach_poses(points, normals, standoff=0.0, seed=int(spin_seed))
    s = np.random.default_rng(int(standoff_seed)).uniform(lo, hi, n)
    poses[:, :3] += s[:, None] * normals
    return SE3Density(poses, position_bandwidth=st, orientation_bandwidth=sr)


def object_initial_density(obj, *, n: int = DEFAULT_N,
                           standoff: tuple[float, float] | float = DEFAULT_STANDOFF,
                           position_bandwidth: float = DEFAULT_POSITION_BANDWIDTH,
                           orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH,
                           voxel: float | None = None, seed: int = 0) -> SE3Density:
    """Vision-based initial density of an object: its mesh → surface-point visual model
    (:func:`graspdens.visual.mesh_surface_model`, default voxel = diameter / 40, ≈ 3 mm for the
    built-in objects) → :func:`vision_density` with the thesis-like defaults.

    ``obj``: a built-in name (``"goblet"``, ``"mug"``, ``"teapot"``, ``"wine_glass"``), a mesh
    path, a :class:`~graspdens.grasp.objects.GraspObject` or a ``trimesh.Trimesh`` (metres).
    Mesh face normals are outward, and a voxel averages them with their signs (SPEC §4), so
    the model's normals are used as they are (measured: ≤ 0.5 % of the built-in objects'
    particles point inwards, where a voxel straddles a thin wall or a rim).
    """
    from .. import visual

    mesh = _object_mesh(obj)
    model = visual.mesh_surface_model(mesh, voxel=voxel, seed=check_seed(seed))
    return vision_density(model, n=n, standoff=standoff, position_bandwidth=position_bandwidth,
                          orientation_bandwidth=orientation_bandwidth, seed=seed)


def _object_mesh(obj):
    """A ``trimesh.Trimesh`` (metres, object frame) for a built-in name, path, GraspObject or mesh."""
    import trimesh

    from ..grasp.objects import GraspObject, load_object

    if isinstance(obj, trimesh.Trimesh):
        return obj
    return (obj if isinstance(obj, GraspObject) else load_object(obj)).trimesh()
