"""Pose estimation of an object resting on a known table: the support-plane prior (SPEC §10).

In the robot scenario the object lies on the table top, the plane ``z = 0`` of the world frame
(or of a fitted table frame). A pose the object cannot have while resting there — floating
above the table, sunk into it — is not worth considering, whatever the scan says; and when the
object is known to *stand* (the default drop releases it upright, so it settles on its base)
its pose has three degrees of freedom, ``(x, y, yaw)``, instead of six. The priors:

* ``"none"`` — the search's own best pose (:func:`graspdens.estimate_pose`);
* ``"plane"`` — every candidate of the search (chains' bests and verified point-pair
  hypotheses, :attr:`PoseEstimate.chains`) is moved vertically so that the model's lowest
  vertex lies on the table; candidates that had to move by more than ``gap`` are dropped
  (unless all would be); the rest are re-ranked by segment-coverage verification
  (:func:`graspdens.pose.pose_verification`);
* ``"upright"`` — as ``"plane"``, after turning each candidate upright: its rotation ``R``
  becomes ``R' = Δ·R`` with ``Δ`` the smallest rotation taking the object's axis ``R·e_z`` to
  world ``+z``, about the centroid ``c`` of the model particles (which stays where the scan put
  it: ``t' = t + R·c − R'·c``). Each upright candidate is then turned about the vertical
  through its centroid in ``yaw_steps`` equal steps (default 36, 10°) and every turned copy is
  verified: a mug's handle seen at one side is found even when the search had locked on the
  body the other way round. The best is polished by a local grid (yaw ± half a step, x, y ±
  one voxel) and scored again.

**Segment hypotheses** (``segments=True``, the default under a prior): the scan, its table
removed, falls apart into the objects standing on it. The whole-scene search can lock on
clutter and leave no candidate near the target (teapot, 30 scans: 3 estimates 19–25 cm off, no
candidate within 1 cm); the same search run on each connected segment (particles linked
within 2.5 voxels, segments of at least 30 particles, 4 chains each) proposes the target's
pose from its own segment, and those candidates join the ranking below (the three scans: 0–1 mm
off). Cost: one small search per segment.

Verification scores what the scan supports, so under the prior a mug whose handle is hidden
stays ambiguous in yaw; free-space reasoning (the sensor ``viewpoint``, passed through to the
search and used by its scoring) rules out the poses that would put the handle where the camera
saw empty space.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..conventions import matrix_from_quat, quat_from_matrix
from ..density import R3S2Density

__all__ = ["SUPPORT_PRIORS", "TablePoseEstimate", "estimate_pose_on_table", "upright", "onto_table",
           "FreeSpace", "scene_segments"]

#: Segments of the scene: particles closer than ``SEGMENT_LINK`` voxels are connected; segments
#: with fewer than ``SEGMENT_MIN`` particles are ignored; each gets ``SEGMENT_CHAINS`` chains.
SEGMENT_LINK = 2.5
SEGMENT_MIN = 30
SEGMENT_CHAINS = 4

#: Accepted values of the ``prior`` argument (module doc).
SUPPORT_PRIORS = ("none", "plane", "upright")


@dataclass(frozen=True)
class TablePoseEstimate:
    """``pose`` ``(7,)`` object → table frame; ``verification`` its segment-coverage score;
    ``search`` the underlying :class:`~graspdens.PoseEstimate`; ``prior`` used;
    ``candidates`` how many poses were verified."""

    pose: np.ndarray
    verification: float
    search: object
    prior: str
    candidates: int


def _rot_z(angle: float) -> np.ndarray:
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _pose(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    q = quat_from_matrix(r)
    q = q / np.linalg.norm(q)
    return np.concatenate([t, q if q[0] >= 0 else -q])


def upright(pose, centre) -> np.ndarray:
    """``pose`` (object → table) turned so that the object's +z is the table's +z, by the
    smallest rotation, about the object point ``centre`` (object frame; it keeps its position)."""
    p = np.asarray(pose, dtype=np.float64)
    r = matrix_from_quat(p[3:])
    a = r[:, 2]
    axis = np.cross(a, [0.0, 0.0, 1.0])
    s, c = np.linalg.norm(axis), float(a[2])
    if s < 1e-12:
        delta = np.eye(3) if c > 0 else np.diag([1.0, -1.0, -1.0])   # upside down: half turn about x
    else:
        k = axis / s
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        ang = math.atan2(s, c)
        delta = np.eye(3) + math.sin(ang) * kx + (1 - math.cos(ang)) * kx @ kx
    r2 = delta @ r
    centre = np.asarray(centre, dtype=np.float64)
    return _pose(r2, p[:3] + r @ centre - r2 @ centre)


def onto_table(pose, vertices) -> tuple[np.ndarray, float]:
    """``pose`` moved along the table normal so that the lowest of ``vertices`` (object frame,
    ``(n, 3)``) lies on ``z = 0``: ``(pose, signed move in metres)``."""
    p = np.asarray(pose, dtype=np.float64).copy()
    low = float((vertices @ matrix_from_quat(p[3:]).T)[:, 2].min() + p[2])
    p[2] -= low
    return p, -low


class FreeSpace:
    """What the sensor saw empty: model points a scan's rays pass *through*.

    ``points`` ``(n, 3)`` the whole scan (table included: it is what lies behind the object),
    ``viewpoint`` ``(3,)`` the sensor, same frame. A model point ``p`` facing the sensor
    (normal · (viewpoint − p) > 0) is *in free space* when the scan ray nearest in direction to
    ``p`` (within 1.5 × the scan's median angular spacing) hit something farther than
    ``|p − viewpoint| + tolerance``: the sensor looked through where the model says a surface
    is. Rays with no return near ``p``'s direction say nothing. This is the scoring penalty of
    the pose search's free-space reasoning, recomputed here so that re-ranked candidates keep it.
    """

    def __init__(self, points, viewpoint, *, tolerance: float):
        from scipy.spatial import cKDTree

        pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        self.viewpoint = np.asarray(viewpoint, dtype=np.float64).reshape(3)
        d = pts - self.viewpoint
        self.range = np.linalg.norm(d, axis=1)
        if len(pts) < 2 or not np.all(self.range > 0):
            raise ValueError("FreeSpace needs at least two scan points away from the viewpoint")
        u = d / self.range[:, None]
        self.tree = cKDTree(u)
        nn, _ = self.tree.query(u, k=2)
        self.spacing = float(np.median(nn[:, 1]))
        self.tolerance = float(tolerance)

    def fraction(self, poses, particles) -> np.ndarray:
        """``(m,)`` fraction of ``particles`` ``(k, 6)`` (object frame, point and normal) that lie
        in free space at each pose ``(m, 7)`` (object → scan frame)."""
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
        r = matrix_from_quat(poses[:, 3:])                               # (m, 3, 3)
        p = np.einsum("mij,kj->mki", r, particles[:, :3]) + poses[:, None, :3]
        n = np.einsum("mij,kj->mki", r, particles[:, 3:6])
        v = p - self.viewpoint
        dist = np.linalg.norm(v, axis=2)
        u = v / dist[..., None]
        facing = np.einsum("mki,mki->mk", n, -u) > 0
        gap, idx = self.tree.query(u.reshape(-1, 3), distance_upper_bound=1.5 * self.spacing)
        hit = np.isfinite(gap).reshape(dist.shape)
        far = np.zeros_like(hit)
        far[hit] = self.range[idx.reshape(dist.shape)[hit]] > dist[hit] + self.tolerance
        return (facing & far).sum(axis=1) / particles.shape[0]


def _turned(pose: np.ndarray, centre: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Copies of ``pose`` turned about the vertical through the object point ``centre``."""
    r = matrix_from_quat(pose[3:])
    c_world = pose[:3] + r @ centre
    out = []
    for a in angles:
        rz = _rot_z(float(a))
        r2 = rz @ r
        out.append(_pose(r2, c_world - r2 @ centre))
    return np.array(out)


def estimate_pose_on_table(model, scene, vertices, *, prior: str = "upright", chains: int = 8,
                           seed: int = 0, viewpoint=None, scan_points=None, gap: float | None = None,
                           yaw_steps: int = 36, voxel: float | None = None,
                           n_sites: int = 3, refine: bool = True,
                           segments: bool = True) -> TablePoseEstimate:
    """Pose of ``model`` (object frame) in ``scene`` (table frame, table top ``z = 0``) under a
    support prior (module doc).

    ``vertices`` ``(n, 3)`` the object's vertices (object frame) for its lowest point;
    ``viewpoint`` the sensor position (table frame) for free-space reasoning, and with it
    ``scan_points`` ``(n, 3)`` the raw scan (table included): candidates are then ranked by
    ``V − F``, verification minus the fraction of model particles in free space
    (:class:`FreeSpace`); ``gap`` (m) the
    largest vertical correction a ``"plane"``/``"upright"`` candidate may need (default a tenth
    of the model's diameter); ``voxel`` (m) the polish grid's step (default diameter / 40);
    ``segments`` adds the searches of the scene's connected segments to the candidates (module
    doc; ignored with ``prior="none"``).
    """
    from ..pose import estimate_pose, pose_verification

    if prior not in SUPPORT_PRIORS:
        raise ValueError(f"prior must be one of {SUPPORT_PRIORS}, got {prior!r}")
    if isinstance(yaw_steps, bool) or not isinstance(yaw_steps, (int, np.integer)) or not 1 <= yaw_steps <= 3600:
        raise ValueError(f"yaw_steps must be an int within [1, 3600], got {yaw_steps!r}")
    vertices = np.asarray(vertices, dtype=np.float64).reshape(-1, 3)
    kw = {} if viewpoint is None else {"viewpoint": viewpoint}
    est = estimate_pose(model, scene, chains=chains, seed=seed, **kw)
    if prior == "none":
        return TablePoseEstimate(est.pose.copy(), est.verification, est, prior, len(est.chains))
    pts = model.particles[:, :3]
    centre = pts.mean(axis=0)
    diameter = float(np.linalg.norm(pts.max(axis=0) - pts.min(axis=0)))
    gap = 0.1 * diameter if gap is None else float(gap)
    step = diameter / 40 if voxel is None else float(voxel)
    candidates = list(est.chains)
    if segments:
        for idx in scene_segments(scene, SEGMENT_LINK * step, SEGMENT_MIN):
            colours = None if scene.appearance is None else scene.appearance[idx]
            part = R3S2Density(scene.particles[idx], position_bandwidth=scene.position_bandwidth,
                               orientation_bandwidth=scene.orientation_bandwidth, appearance=colours,
                               appearance_bandwidth=None if colours is None else scene.appearance_bandwidth)
            candidates += list(estimate_pose(model, part, chains=SEGMENT_CHAINS, seed=seed, **kw).chains)
    moved = []
    for p in candidates:
        q = upright(p, centre) if prior == "upright" else p
        q, dz = onto_table(q, vertices)
        moved.append((abs(dz) <= gap, q))
    kept = [q for ok, q in moved if ok] or [q for _, q in moved]
    cands = np.array(kept)
    sub = model.particles[:: max(1, len(model.particles) // 500)]
    free = None
    if viewpoint is not None and scan_points is not None:
        free = FreeSpace(scan_points, viewpoint, tolerance=3 * step)

    def score(poses):
        v = pose_verification(model, scene, poses)
        return v if free is None else v - free.fraction(poses, sub)

    v = score(cands)
    order = np.argsort(-v, kind="stable")
    if prior != "upright" or yaw_steps == 1:
        return TablePoseEstimate(cands[order[0]], float(v[order[0]]), est, prior, len(cands))

    # Upright: sweep yaw (about the base centre) and x, y at the best few distinct places, by
    # how well each pose explains the scene around it (ExplainedScene), then polish.
    low = vertices[:, 2].min()
    pivot = vertices[vertices[:, 2] <= low + 1e-3].mean(axis=0)
    explained = ExplainedScene(model, scene, tau=1.5 * step, delta=0.2 * diameter)
    sites: list[np.ndarray] = []
    for i in order:
        if all(np.linalg.norm(cands[i][:2] - q[:2]) > 0.25 * diameter for q in sites):
            sites.append(cands[i])
        if len(sites) == n_sites:
            break
    angles = 2 * math.pi * np.arange(yaw_steps) / yaw_steps
    shifts = np.arange(-2, 3) * step
    finals, n = [], len(cands)
    for q in sites:
        grid = _grid(_turned(q, pivot, angles), shifts)
        t = explained.score(grid)
        n += len(grid)
        b = grid[int(np.argmax(t))]
        fine = _grid(_turned(b, pivot, np.linspace(-0.5, 0.5, 5) * (2 * math.pi / yaw_steps)), shifts / 2)
        tf = explained.score(fine)
        n += len(fine)
        finals.append(fine[int(np.argmax(tf))] if tf.max() >= t.max() else b)
    finals = np.array(finals)
    total = explained.score(finals) + score(finals)
    k = int(np.argmax(total))
    best = explained.refine_planar(finals[k]) if refine else finals[k]
    return TablePoseEstimate(best, float(total[k]), est, prior, n)


def scene_segments(scene, link: float, min_particles: int) -> list[np.ndarray]:
    """Connected segments of a scene model's particles: index arrays, largest first.

    Two particles are connected when closer than ``link`` (m); segments with fewer than
    ``min_particles`` particles are dropped. With the table removed these are the objects on it
    (touching objects stay one segment, which the whole-scene search covers anyway).
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    pts = scene.particles[:, :3]
    if len(pts) == 0:
        return []
    pairs = cKDTree(pts).query_pairs(float(link), output_type="ndarray")
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(len(pts), len(pts)))
    _, label = connected_components(graph, directed=False)
    sizes = np.bincount(label)
    keep = [c for c in np.argsort(-sizes, kind="stable") if sizes[c] >= min_particles]
    return [np.flatnonzero(label == c) for c in keep]


def _grid(poses: np.ndarray, shifts: np.ndarray) -> np.ndarray:
    """Every pose shifted by every (dx, dy) of ``shifts × shifts`` (m)."""
    dx, dy = np.meshgrid(shifts, shifts)
    d = np.c_[dx.ravel(), dy.ravel(), np.zeros(dx.size)]
    out = np.repeat(poses, len(d), axis=0)
    out[:, :3] += np.tile(d, (len(poses), 1))
    return out


class ExplainedScene:
    """How well a pose explains the scene *around* the object: with ``E`` the scene particles
    within ``tau`` of the moved model and ``U`` those farther than ``tau`` but within ``delta``,
    ``T = (E − U) / (E + U)`` (−1 when nothing is near). It is the scene → model side that
    model-coverage scores lack: a mug turned the wrong way leaves its seen handle unexplained
    (in ``U``), while the handle it puts where nothing was seen costs the coverage score almost
    nothing (≈ 1.5 % of the model particles; at the true position, coverage varies by ± 0.01
    over all yaws). Computed with a k-d tree of the model in its own frame and the scene
    particles moved into it."""

    def __init__(self, model, scene, *, tau: float, delta: float):
        from scipy.spatial import cKDTree

        pts = model.particles[:, :3]
        self.tree = cKDTree(pts)
        self.radius = float(np.linalg.norm(pts - pts.mean(axis=0), axis=1).max())
        self.centre = pts.mean(axis=0)
        self.model_normals = model.particles[:, 3:6]
        self.scene = np.asarray(scene.particles[:, :3], dtype=np.float64)
        self.scene_normals = np.asarray(scene.particles[:, 3:6], dtype=np.float64)
        self.tau, self.delta = float(tau), float(delta)

    def score(self, poses) -> np.ndarray:
        poses = np.asarray(poses, dtype=np.float64).reshape(-1, 7)
        r = matrix_from_quat(poses[:, 3:])
        centres = poses[:, :3] + r @ self.centre
        reach = self.radius + self.delta
        # Scene particles that can be near any of the poses (one prefilter for the batch).
        lo, hi = centres.min(axis=0) - reach, centres.max(axis=0) + reach
        near = self.scene[np.all((self.scene >= lo) & (self.scene <= hi), axis=1)]
        out = np.full(len(poses), -1.0)
        for i, (p, rot) in enumerate(zip(poses, r)):
            local = (near - p[:3]) @ rot                 # into the object frame: Rᵀ (x − t)
            d, _ = self.tree.query(local, distance_upper_bound=self.delta)
            e = int((d <= self.tau).sum())
            u = int(np.isfinite(d).sum()) - e
            if e + u:
                out[i] = (e - u) / (e + u)
        return out

    def refine_planar(self, pose, iterations: int = 10) -> np.ndarray:
        """Point-to-point ICP in the table plane: ``pose`` turned about the vertical and shifted
        in x, y (z and the tilt kept) so that the scene particles within ``2 tau`` of the
        model meet their nearest model particles in least squares (2-D Kabsch, ``iterations``
        rounds, stopped when the step falls under 0.1 mm and 0.01°)."""
        p = np.asarray(pose, dtype=np.float64).copy()
        model = self.tree.data
        for _ in range(iterations):
            r = matrix_from_quat(p[3:])
            local = (self.scene - p[:3]) @ r
            d, idx = self.tree.query(local, k=8, distance_upper_bound=2 * self.tau)
            # The nearest model particle whose normal agrees with the scene particle's (within
            # 60°): a mug's outer wall must not be matched to the inner wall seen behind it.
            found = np.isfinite(d)
            agree = np.zeros_like(found)
            safe = np.where(found, idx, 0)
            agree[found] = np.einsum("ij,ij->i", self.model_normals[safe[found]],
                                     np.repeat(self.scene_normals @ r, 8, axis=0).reshape(-1, 8, 3)[found]) > 0.5
            first = np.argmax(agree, axis=1)
            ok = agree[np.arange(len(agree)), first]
            if ok.sum() < 10:
                break
            src = (model[safe[ok, first[ok]]] @ r.T + p[:3])[:, :2]      # matched model points (world)
            dst = self.scene[ok, :2]
            cs, cd = src.mean(axis=0), dst.mean(axis=0)
            h = (src - cs).T @ (dst - cd)
            ang = math.atan2(h[0, 1] - h[1, 0], h[0, 0] + h[1, 1])
            rz = _rot_z(ang)
            shift = cd - rz[:2, :2] @ cs
            p = _pose(rz @ r, np.r_[rz[:2, :2] @ p[:2] + shift, p[2]])
            if abs(ang) < math.radians(0.01) and np.linalg.norm(shift + (rz[:2, :2] - np.eye(2)) @ cs) < 1e-4:
                break
        return p
