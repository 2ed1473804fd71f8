"""Synthetic cluttered tabletop scenes seen by a virtual depth camera, with known target pose.

A target mesh rests in a stable pose on a support plane (a table at z = 0, world z up) among
clutter meshes; a pinhole depth camera looks at it from a random viewpoint. Every pixel's ray
is cast with MuJoCo's ``mj_multiRay`` (BVH over each mesh, one call per image, ≈ 55 ms for
640 × 480 rays on the bunny scenes: see ``docs/io.md`` for the measurement and the
alternatives considered). Hits get Gaussian noise along the ray; the returned points are a
uniform random subset of the hit pixels, like a downsampled depth image, including clutter
and the support plane.

Occlusion follows Mian et al. (2006): ``1 − visible target surface / total target surface``.
It is estimated with area-weighted samples of the target surface: a sample is visible when it
projects inside the image and the first hit of the camera ray through it is the target, at
the sample's range within a small tolerance. Self-occlusion, contact with the table and
inter-object occlusion are all counted. Layouts are drawn at random until the occlusion falls
in the requested range.

Conventions (SPEC §1): metres; poses ``(7,)`` ``[x y z qw qx qy qz]`` mapping local → parent;
the camera frame is OpenCV's (x right, y down, z forward); ``Scene.points`` are in the world
frame, :meth:`Scene.in_camera_frame` re-expresses a scene in the camera frame, as a real
sensor would deliver it.

Everything is deterministic for a given ``seed``.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from ._mesh_geometry import mesh_diameter, resting_poses, sample_surface, yaw_matrix
from ._raycast import MISS, RayCaster
from .conventions import matrix_from_pose, pose_from_matrix

__all__ = [
    "KINECT",
    "SETTINGS",
    "CameraIntrinsics",
    "Scene",
    "make_benchmark_scenes",
    "make_cluttered_scene",
    "mesh_diameter",
    "sample_surface",
]


# ----------------------------------------------------------------------------- camera, scene

@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics in pixels; pixel centres at integer ``(u, v)``, OpenCV axes."""

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float

    def __post_init__(self) -> None:
        if self.width < 1 or self.height < 1:
            raise ValueError(f"image size must be positive, got {self.width} x {self.height}")
        if self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"focal lengths must be positive, got fx={self.fx}, fy={self.fy}")

    def ray_directions(self) -> np.ndarray:
        """``(height * width, 3)`` unit ray directions in the camera frame, row-major pixels."""
        u, v = np.meshgrid(np.arange(self.width, dtype=np.float64),
                           np.arange(self.height, dtype=np.float64))
        d = np.stack([(u - self.cx) / self.fx, (v - self.cy) / self.fy, np.ones_like(u)], axis=-1)
        d = d.reshape(-1, 3)
        return d / np.linalg.norm(d, axis=1, keepdims=True)

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Pixel coordinates ``(n, 2)`` of camera-frame points and a mask of those in the image."""
        z = points_cam[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            uv = np.stack([self.fx * points_cam[:, 0] / z + self.cx,
                           self.fy * points_cam[:, 1] / z + self.cy], axis=1)
        inside = (z > 0) & (uv[:, 0] > -0.5) & (uv[:, 0] < self.width - 0.5) \
            & (uv[:, 1] > -0.5) & (uv[:, 1] < self.height - 0.5)
        return uv, inside


#: Microsoft Kinect v1 depth camera, VGA (the sensor of the PCL scenes used in tests).
KINECT = CameraIntrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


@dataclass(frozen=True)
class Scene:
    """A synthetic depth view of a target among clutter.

    Attributes:
        points: ``(n, 3)`` world-frame points (metres), noisy.
        normals: ``(n, 3)`` unit surface normals at the hits, facing the camera (noise-free).
        labels: ``(n,)`` int: 0 target, ``k >= 1`` clutter object ``k - 1``, −1 support plane.
        pixels: ``(n, 2)`` int ``(u, v)`` pixel of each point.
        pose_gt: ``(7,)`` target pose, object frame → world.
        occlusion: Mian's occlusion of the target, in [0, 1].
        camera_pose: ``(7,)`` camera frame (OpenCV axes) → world.
        intrinsics: the camera's :class:`CameraIntrinsics`.
        clutter_poses: ``(k, 7)`` clutter poses, object → world (the occluder, if any, last);
            an object that found no room on the table is parked at z = −1000 m, out of view.
        diameter: target diameter (metres), for ADD thresholds.
        info: generation parameters (seed, setting, tries, noise, ...).
    """

    points: np.ndarray
    normals: np.ndarray
    labels: np.ndarray
    pixels: np.ndarray
    pose_gt: np.ndarray
    occlusion: float
    camera_pose: np.ndarray
    intrinsics: CameraIntrinsics
    clutter_poses: np.ndarray
    diameter: float
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return self.points.shape[0]

    @property
    def target_points(self) -> np.ndarray:
        return self.points[self.labels == 0]

    def in_camera_frame(self) -> Scene:
        """The same scene with points, normals and poses expressed in the camera frame."""
        w2c = np.linalg.inv(matrix_from_pose(self.camera_pose))
        r, t = w2c[:3, :3], w2c[:3, 3]
        poses = [pose_from_matrix(w2c @ matrix_from_pose(p)) for p in self.clutter_poses]
        return replace(
            self, points=self.points @ r.T + t, normals=self.normals @ r.T,
            pose_gt=pose_from_matrix(w2c @ matrix_from_pose(self.pose_gt)),
            camera_pose=np.array([0.0, 0, 0, 1, 0, 0, 0]),
            clutter_poses=np.array(poses).reshape(-1, 7))


#: Benchmark settings (occlusion ranges of the issues; "hard" and "extreme" add a dedicated occluder).
SETTINGS = {
    "moderate": {"occlusion_range": (0.55, 0.70), "occluder": False},
    "hard": {"occlusion_range": (0.60, 0.90), "occluder": True},
    # Beyond the hard range: at most a fifth of the surface visible, behind an occluder (the
    # hierarchical models' benchmark, issue 12).
    "extreme": {"occlusion_range": (0.80, 0.92), "occluder": True},
}


@dataclass
class _Body:
    """One object of the scene, with what the layout sampler needs to know about it."""

    mesh: object
    rests: np.ndarray          # (k, 3, 3) resting rotations
    rest_p: np.ndarray         # (k,) their probabilities
    hull_vertices: np.ndarray  # (m, 3) in the object frame

    def rest(self, rng: np.random.Generator, xy: np.ndarray, yaw: float) -> np.ndarray:
        """Object → world 4 × 4 for a random resting pose with footprint centre at ``xy``."""
        r = yaw_matrix(yaw) @ self.rests[rng.choice(len(self.rests), p=self.rest_p)]
        v = self.hull_vertices @ r.T
        lo, hi = v.min(axis=0), v.max(axis=0)
        m = np.eye(4)
        m[:3, :3] = r
        m[:3, 3] = [xy[0] - (lo[0] + hi[0]) / 2, xy[1] - (lo[1] + hi[1]) / 2, -lo[2]]
        return m

    def footprint(self, pose: np.ndarray) -> tuple[np.ndarray, float, float]:
        """(xy centre, radius, height) of the posed object's vertical bounding cylinder."""
        v = self.hull_vertices @ pose[:3, :3].T + pose[:3, 3]
        c = (v[:, :2].min(axis=0) + v[:, :2].max(axis=0)) / 2
        return c, float(np.linalg.norm(v[:, :2] - c, axis=1).max()), float(v[:, 2].max())


def _body(mesh) -> _Body:
    rests, p = resting_poses(mesh)
    return _Body(mesh, rests, p, mesh.convex_hull.vertices.copy())


def _primitive(rng: np.random.Generator, size: float):
    """A random box, cylinder or sphere of about ``size`` metres (procedural clutter)."""
    import trimesh

    kind = rng.choice(["box", "cylinder", "sphere"], p=[0.45, 0.4, 0.15])
    if kind == "box":
        return trimesh.creation.box(extents=size * rng.uniform([0.3, 0.3, 0.3], [1.0, 1.0, 1.2]))
    if kind == "cylinder":
        return trimesh.creation.cylinder(radius=size * rng.uniform(0.15, 0.4),
                                         height=size * rng.uniform(0.4, 1.2), sections=48)
    return trimesh.creation.icosphere(subdivisions=3, radius=size * rng.uniform(0.15, 0.35))


def _occluder(rng: np.random.Generator, target_diameter: float, target_height: float):
    """A box wall, broad side facing the camera (+x of its frame), that hides part of the target."""
    import trimesh

    return trimesh.creation.box(extents=[
        target_diameter * rng.uniform(0.04, 0.15),   # thickness along the view direction
        target_diameter * rng.uniform(0.4, 0.9),     # width
        target_height * rng.uniform(0.6, 1.3),       # height
    ])


# ----------------------------------------------------------------------------- generation

def _look_at(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    """Camera → world 4 × 4 with OpenCV axes, z towards ``target``, image y pointing down."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, :3] = np.column_stack([x, np.cross(z, x), z])
    m[:3, 3] = eye
    return m


def _check_range(name, value, lo, hi):
    try:
        a, b = (float(v) for v in value)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be a pair of numbers, got {value!r}") from None
    if not (lo <= a <= b <= hi):
        raise ValueError(f"{name} must satisfy {lo} <= low <= high <= {hi}, got ({a}, {b})")
    return a, b


def make_cluttered_scene(
    target_mesh,
    *,
    clutter: Sequence | None = None,
    n_clutter: tuple[int, int] = (3, 5),
    occlusion_range: tuple[float, float] = (0.55, 0.70),
    occlusion_target: float | None = None,
    occlusion_tolerance: float = 0.025,
    occluder: bool = False,
    seed: int | np.random.SeedSequence | None = None,
    n_points: int = 20000,
    noise: float = 0.001,
    intrinsics: CameraIntrinsics = KINECT,
    distance_range: tuple[float, float] = (0.5, 0.8),
    elevation_range: tuple[float, float] = (np.radians(25.0), np.radians(60.0)),
    table_size: float = 0.8,
    occlusion_samples: int = 4000,
    max_tries: int = 1000,
    target_pose=None,
) -> Scene:
    """A cluttered tabletop scene with the target's occlusion in ``occlusion_range``.

    Args:
        target_mesh: ``trimesh.Trimesh`` in metres, object frame = the model's frame.
        clutter: meshes (metres) to draw clutter from; each clutter slot takes one of them or
            a procedural box/cylinder/sphere, uniformly over these ``len(clutter) + 1``
            choices. ``None``: primitives only.
        n_clutter: inclusive range of the number of clutter objects.
        occlusion_range: accepted Mian occlusion of the target.
        occlusion_target: if given, accept only layouts within ``occlusion_tolerance`` of it
            (and inside ``occlusion_range``): benchmarks use it to spread scenes evenly over
            the range instead of piling them at the easy end.
        occluder: add a box wall between camera and target (the "hard" setting).
        seed: makes the scene reproducible.
        n_points: the returned cloud has at most this many points (random subset of hits).
        noise: standard deviation (metres) of Gaussian noise along each ray.
        intrinsics: the depth camera; the viewpoint is random.
        distance_range: camera distance to the target (metres).
        elevation_range: camera elevation above the table plane (radians).
        table_size: side of the square support plane (metres), centred on the target.
        occlusion_samples: surface samples used to estimate occlusion.
        max_tries: layouts drawn before giving up with ``RuntimeError``.
        target_pose: ``None`` (a random stable resting pose at the table centre, redrawn per
            layout) or the target's fixed pose ``(7,)`` object → world, e.g. where a dropped
            object came to rest (it should touch ``z = 0`` and lie within the table); only
            clutter and viewpoint are then redrawn.
    """
    import trimesh

    if not isinstance(target_mesh, trimesh.Trimesh) or len(target_mesh.faces) == 0:
        raise TypeError("target_mesh must be a non-empty trimesh.Trimesh")
    clutter = list(clutter) if clutter is not None else []
    for i, m in enumerate(clutter):
        if not isinstance(m, trimesh.Trimesh) or len(m.faces) == 0:
            raise TypeError(f"clutter[{i}] must be a non-empty trimesh.Trimesh")
    occ_lo, occ_hi = _check_range("occlusion_range", occlusion_range, 0.0, 1.0)
    k_lo, k_hi = (int(v) for v in n_clutter)
    if not 0 <= k_lo <= k_hi:
        raise ValueError(f"n_clutter must satisfy 0 <= low <= high, got {n_clutter}")
    d_lo, d_hi = _check_range("distance_range", distance_range, 1e-3, np.inf)
    # Straight down (90°) leaves the image's x axis undefined for a z-up look-at.
    e_lo, e_hi = _check_range("elevation_range", elevation_range, 0.0, np.radians(89.0))
    if not (isinstance(n_points, (int, np.integer)) and n_points > 0):
        raise ValueError(f"n_points must be a positive int, got {n_points!r}")
    if not noise >= 0:
        raise ValueError(f"noise must be >= 0 metres, got {noise}")
    accept_lo, accept_hi = occ_lo, occ_hi
    if occlusion_target is not None:
        if not occ_lo <= occlusion_target <= occ_hi:
            raise ValueError(f"occlusion_target {occlusion_target} is outside occlusion_range "
                             f"({occ_lo}, {occ_hi})")
        if not occlusion_tolerance > 0:
            raise ValueError(f"occlusion_tolerance must be > 0, got {occlusion_tolerance}")
        accept_lo = max(occ_lo, occlusion_target - occlusion_tolerance)
        accept_hi = min(occ_hi, occlusion_target + occlusion_tolerance)
    if not table_size > 0:
        raise ValueError(f"table_size must be > 0 metres, got {table_size}")
    if not (isinstance(occlusion_samples, (int, np.integer)) and occlusion_samples >= 100):
        raise ValueError(f"occlusion_samples must be an int >= 100, got {occlusion_samples!r}")

    fixed_target = None
    if target_pose is not None:
        from .conventions import as_pose

        fixed_target = matrix_from_pose(as_pose(target_pose, "target_pose"))

    rng = np.random.default_rng(seed)
    diameter = mesh_diameter(target_mesh)
    target = _body(target_mesh)

    # Objects are fixed for the call; only their layout and the viewpoint are redrawn per try,
    # so the MuJoCo model is compiled once.
    bodies = [target]
    for _ in range(int(rng.integers(k_lo, k_hi + 1))):
        pick = int(rng.integers(len(clutter) + 1))
        mesh = clutter[pick] if pick < len(clutter) else _primitive(rng, diameter)
        bodies.append(_body(mesh))
    if occluder:
        # Wall height relative to the target's height in its most likely resting pose.
        likely = target.rests[int(np.argmax(target.rest_p))]
        height = float(np.ptp((target.hull_vertices @ likely.T)[:, 2]))
        bodies.append(_body(_occluder(rng, diameter, height)))
        # The wall must stand upright, broad side to the camera: keep its frame as is.
        bodies[-1].rests, bodies[-1].rest_p = np.eye(3)[None], np.array([1.0])
    caster = RayCaster([b.mesh for b in bodies], table_size / 2)

    samples, _ = sample_surface(target_mesh, occlusion_samples, rng)
    tol = max(1e-4, 2e-3 * diameter)
    for attempt in range(1, max_tries + 1):
        layout = _draw_layout(rng, bodies, occluder, table_size, d_lo, d_hi, e_lo, e_hi,
                              fixed_target)
        if layout is None:
            continue
        poses, cam = layout
        caster.set_poses(poses)
        # Screen with a fifth of the samples first: rays into the target mesh are the
        # expensive ones, and most rejected layouts miss the window by far more than 0.06
        # (over 3 standard errors of an 800-sample estimate).
        quick = _occlusion(caster, poses[0], cam, intrinsics, samples[:len(samples) // 5], tol)
        if not accept_lo - 0.06 <= quick <= accept_hi + 0.06:
            continue
        occ = _occlusion(caster, poses[0], cam, intrinsics, samples, tol)
        if accept_lo <= occ <= accept_hi:
            break
    else:
        raise RuntimeError(
            f"no layout with target occlusion in [{accept_lo:.3f}, {accept_hi:.3f}] after "
            f"{max_tries} tries; widen the range or raise max_tries")

    points, normals, labels, pixels = _render(caster, cam, intrinsics, noise, n_points, rng)
    return Scene(
        points=points, normals=normals, labels=labels, pixels=pixels,
        pose_gt=pose_from_matrix(poses[0]), occlusion=float(occ),
        camera_pose=pose_from_matrix(cam), intrinsics=intrinsics,
        clutter_poses=np.array([pose_from_matrix(p) for p in poses[1:]]).reshape(-1, 7),
        diameter=diameter,
        info={"seed": seed.entropy if isinstance(seed, np.random.SeedSequence) else seed,
              "tries": attempt, "noise": noise, "occlusion_range": (occ_lo, occ_hi),
              "occlusion_target": occlusion_target, "occluder": occluder,
              "n_clutter_placed": int(sum(p[2, 3] > _PARKED[2, 3] / 2 for p in poses[1:])),
              "occlusion_samples": occlusion_samples},
    )


_PARKED = np.eye(4)
_PARKED[2, 3] = -1e3  # far below the table: out of every ray's way


def _draw_layout(rng, bodies, occluder, table_size, d_lo, d_hi, e_lo, e_hi, fixed_target=None):
    """Random poses (target at the table centre, clutter around it) and a camera, or None.

    Clutter that finds no free spot on the table is parked out of sight, so the number of
    visible clutter objects may be smaller than requested. ``fixed_target`` (4 × 4), if given,
    is the target's pose instead of a random resting one.
    """
    if fixed_target is None:
        target_pose = bodies[0].rest(rng, np.zeros(2), rng.uniform(0, 2 * np.pi))
    else:
        target_pose = fixed_target.copy()
    centre, r0, h0 = bodies[0].footprint(target_pose)
    azimuth = rng.uniform(0, 2 * np.pi)
    elevation = rng.uniform(e_lo, e_hi)
    distance = rng.uniform(d_lo, d_hi)
    view = np.array([np.cos(azimuth), np.sin(azimuth)])  # horizontal direction target → camera
    look = np.array([centre[0], centre[1], 0.45 * h0]) + rng.normal(0, 0.1 * r0, 3)
    eye = look + distance * np.array([np.cos(elevation) * view[0], np.cos(elevation) * view[1],
                                      np.sin(elevation)])
    cam = _look_at(eye, look)
    limit = table_size / 2
    circles = [(centre, r0)]

    wall_pose = None
    if occluder:
        wall = bodies[-1]
        side = np.array([-view[1], view[0]])
        thickness = float(np.ptp(wall.hull_vertices[:, 0]))
        gap = r0 + thickness / 2 + rng.uniform(0.005, 0.4 * r0)
        xy = centre + gap * view + rng.uniform(-0.6, 0.6) * r0 * side
        yaw = azimuth + rng.normal(0, np.radians(10))  # box x axis ≈ towards the camera
        wall_pose = wall.rest(rng, xy, yaw)
        c, r, _ = wall.footprint(wall_pose)
        if not np.all(np.abs(c) + r < limit):
            return None
        circles.append((c, r))

    poses = [target_pose]
    for body in (bodies[1:-1] if occluder else bodies[1:]):
        pose = _PARKED
        for _ in range(30):  # rejection sampling of a free spot on the table
            # Half of the clutter lands on the camera side, where it can occlude.
            ang = azimuth + (rng.uniform(-1.2, 1.2) if rng.random() < 0.5 else rng.uniform(-np.pi, np.pi))
            trial = body.rest(rng, np.zeros(2), rng.uniform(0, 2 * np.pi))
            _, r, _ = body.footprint(trial)
            c = centre + (r0 + r + rng.uniform(0.003, 1.5 * r0)) * np.array([np.cos(ang), np.sin(ang)])
            trial[:2, 3] += c
            if np.all(np.abs(c) + r < limit) and all(
                    np.linalg.norm(c - c2) > r + r2 + 0.003 for c2, r2 in circles):
                pose = trial
                circles.append((c, r))
                break
        poses.append(pose)
    if occluder:
        poses.append(wall_pose)
    return poses, cam


def _occlusion(caster, target_pose, cam, intrinsics, samples, tol) -> float:
    """Mian's occlusion from area-weighted target samples (see the module docstring)."""
    world = samples @ target_pose[:3, :3].T + target_pose[:3, 3]
    eye = cam[:3, 3]
    rel = world - eye
    rng_ = np.linalg.norm(rel, axis=1)
    _, inside = intrinsics.project(rel @ cam[:3, :3])
    labels, dist, _ = caster.cast(eye, rel / rng_[:, None])
    visible = inside & (labels == 0) & (np.abs(dist - rng_) < tol)
    return 1.0 - float(np.count_nonzero(visible)) / len(samples)


def _render(caster, cam, intrinsics, noise, n_points, rng):
    dirs = intrinsics.ray_directions() @ cam[:3, :3].T
    eye = cam[:3, 3]
    labels, dist, normals = caster.cast(eye, dirs, normals=True)
    hit = np.flatnonzero(labels != MISS)
    if hit.size > n_points:
        hit = np.sort(rng.choice(hit, size=n_points, replace=False))
    r = dist[hit] + (rng.normal(0.0, noise, hit.size) if noise > 0 else 0.0)
    points = eye + dirs[hit] * r[:, None]
    nrm = normals[hit]
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    flip = np.einsum("ij,ij->i", nrm, dirs[hit]) > 0  # face the camera
    nrm[flip] *= -1
    pixels = np.column_stack([hit % intrinsics.width, hit // intrinsics.width]).astype(np.int32)
    # Internal label of objects is their index (target 0); clutter k is index k as well.
    return points, nrm, labels[hit].astype(np.int32), pixels


_REDRAWS = 5  # object sets tried per benchmark scene before giving up


def make_benchmark_scenes(target_mesh, setting: str, count: int, *, seed: int = 0,
                          clutter: Sequence | None = None, **kwargs) -> list[Scene]:
    """``count`` scenes of a named :data:`SETTINGS` entry, scene ``i`` seeded by (seed, i).

    Occlusion levels are stratified: scene ``i`` targets the centre of the ``i``-th of
    ``count`` equal bins of the setting's range, so success can be plotted against occlusion.
    """
    if setting not in SETTINGS:
        raise ValueError(f"unknown setting {setting!r}; expected one of {sorted(SETTINGS)}")
    params = {**SETTINGS[setting], **kwargs}
    lo, hi = params["occlusion_range"]
    scenes = []
    for i in range(count):
        level = lo + (i + 0.5) / count * (hi - lo)
        tol = max(0.5 * (hi - lo) / count, 0.01)
        # Some clutter draws (fixed per call) cannot reach a narrow occlusion window at all:
        # redraw the objects with a derived seed rather than fail the whole benchmark.
        for redraw in range(_REDRAWS):
            child = np.random.SeedSequence([seed, i] + ([redraw] if redraw else []))
            try:
                s = make_cluttered_scene(target_mesh, clutter=clutter, seed=child, occlusion_target=level,
                                         occlusion_tolerance=tol, **params)
                break
            except RuntimeError:
                if redraw == _REDRAWS - 1:
                    raise
        s.info.update(setting=setting, index=i, base_seed=seed)
        scenes.append(s)
    return scenes
