"""Visual models: R³×S² densities of an object's (or a scene's) surface and edges (SPEC §4,
thesis Chapter 3).

A visual model is a kernel density whose particles are oriented points ``[x y z nx ny nz]``
(metres, unit axial directions): surface points with their normals, or edge points with their
tangents. The sign of a direction is meaningless to the kernel (antipodal vMF pair), so normals
need no consistent orientation; ``viewpoint`` only makes them presentable.

Defaults (measured on the pose benchmark, see ``docs/vision.md``), with ``D`` the object's
diameter in metres:

* voxel size ``v = D / 40`` (5 mm for the 0.2 m bunny: ≈ 2 500 surface particles);
* position bandwidth ``σ_t = v`` — the kernel must bridge the gap between a model particle and
  the nearest scene particle, at most ``√3·v/2`` apart when both are voxel centroids;
* orientation bandwidth ``σ_r = 0.3 rad`` (17°) — covers PCA normal noise on a 16-neighbour patch
  of a Kinect-like scan (≈ 5–10°) with margin; larger values blur flat and curved patches.

Scenes have no meaningful diameter: :func:`scene_model` takes the *model's* voxel size, so that
model and scene particles sample surfaces at the same density (which the normalised scores of
:func:`graspdens.pose.recognize` assume).

Colour (optional appearance factor, thesis Figure 3.2): every builder takes ``appearance=``.
``None`` (default) uses the input's colours when it has them — a :class:`graspdens.io.PointCloud`'s
``colors``, a mesh's face or vertex colours, a segment file's colour columns — and builds a
colour-blind model otherwise; ``False`` ignores colours; ``True`` requires them; an array gives
them explicitly (RGB floats in [0, 1], or uint8 0–255). Surface points carry one colour (the
voxel mean), edge points the colours of the two faces beside the edge. Pose scores use colour
only when model *and* scene carry it, so a coloured scan against an uncoloured mesh model
behaves exactly as before. σ_c: ``appearance_bandwidth`` (default 0.1, ``docs/vision.md``).
"""
from __future__ import annotations

import math
import os
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike, NDArray

from . import _core
from .conventions import real_array, real_scalar
from .density import DEFAULT_APPEARANCE_BANDWIDTH, R3S2Density
from .multiview import learn_model  # models from unregistered views (SPEC §11)

__all__ = [
    "DEFAULT_ORIENTATION_BANDWIDTH",
    "MAX_MODEL_PARTICLES",
    "MAX_RANSAC_ITERATIONS",
    "VOXEL_FRACTION",
    "cloud_diameter",
    "default_voxel",
    "edge_model",
    "estimate_normals",
    "hierarchical_model",
    "learn_model",
    "mesh_face_colours",
    "mesh_surface_model",
    "scene_model",
    "segment_model",
    "segment_plane",
    "surface_model",
    "voxel_downsample",
]

#: Default voxel size as a fraction of the object's diameter.
VOXEL_FRACTION = 1.0 / 40.0
#: Default position bandwidth in voxels.
BANDWIDTH_VOXELS = 1.0
#: Default orientation bandwidth σ_r (radians) of surface and edge models.
DEFAULT_ORIENTATION_BANDWIDTH = 0.3
#: Most particles a builder makes (surface samples, edge particles): 10⁸ rows of oriented points
#: are 4.8 GB, beyond any object model (the defaults give thousands) — a tiny ``voxel`` or
#: ``spacing`` is refused instead of exhausting memory.
MAX_MODEL_PARTICLES = 100_000_000
#: Most RANSAC draws of :func:`segment_plane`.
MAX_RANSAC_ITERATIONS = 1_000_000


# ----------------------------------------------------------------------------- validation

def _points(a: ArrayLike, name: str = "points", *, min_rows: int = 1) -> NDArray[np.float64]:
    if isinstance(a, (str, bytes, os.PathLike)):
        raise TypeError(f"{name} must be an array of shape (n, 3), got a path; read it with graspdens.io first")
    arr = real_array(a, name)
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    if arr.shape[0] < min_rows:
        raise ValueError(f"{name} needs at least {min_rows} points, got {arr.shape[0]}")
    if not np.isfinite(arr).all():
        bad = int((~np.isfinite(arr)).any(axis=1).sum())
        raise ValueError(f"{name} has {bad} rows with NaN or infinite coordinates; drop them first")
    return np.ascontiguousarray(arr)


def _normals(a: ArrayLike, n: int) -> NDArray[np.float64]:
    arr = _points(a, "normals")
    if arr.shape[0] != n:
        raise ValueError(f"normals must have shape ({n}, 3) like the points, got {arr.shape}")
    norm = np.linalg.norm(arr, axis=1)
    if (norm < 1e-12).any():
        raise ValueError(f"normals has {int((norm < 1e-12).sum())} zero-length rows")
    return arr / norm[:, None]


def _positive(x, name: str) -> float:
    x = real_scalar(x, name)
    if not (x > 0 and math.isfinite(x)):
        raise ValueError(f"{name} must be a finite number > 0, got {x}")
    return x


def _count(x, name: str, lo: int, hi: int = MAX_MODEL_PARTICLES) -> int:
    if isinstance(x, (bool, np.bool_)) or not isinstance(x, (int, np.integer)):
        raise TypeError(f"{name} must be an int, got {type(x).__name__}")
    if not lo <= x <= hi:
        raise ValueError(f"{name} must be an integer in [{lo}, {hi}], got {x}")
    return int(x)


def _viewpoint(v) -> NDArray[np.float64] | None:
    if v is None:
        return None
    arr = real_array(v, "viewpoint")
    if arr.shape != (3,) or not np.isfinite(arr).all():
        raise ValueError(f"viewpoint must be a finite (3,) position in metres, got shape {arr.shape}")
    return arr


# ----------------------------------------------------------------------------- point clouds

def cloud_diameter(points: ArrayLike) -> float:
    """Largest distance (metres) between two points.

    Exact over the convex hull's vertices when there are at most 2 000 of them; otherwise (a
    sampled sphere has every point on its hull) the largest width along 2 000 Fibonacci
    directions, which is within a factor ``cos α ≥ 0.998`` of the diameter (α ≤ 0.055 rad,
    the grid's covering radius). Flat clouds, where qhull fails, use their bounding-box diagonal.
    """
    p = _points(points)
    try:
        from scipy.spatial import ConvexHull

        v = p[ConvexHull(p).vertices]
    except Exception:  # noqa: BLE001 - qhull fails on coplanar / < 4 points
        return float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    if len(v) > 2000:
        i = np.arange(2000) + 0.5
        z = 1 - i / 2000  # a hemisphere suffices: widths are symmetric in ±d
        r = np.sqrt(1 - z * z)
        phi = i * math.pi * (3 - math.sqrt(5))
        proj = v @ np.stack([r * np.cos(phi), r * np.sin(phi), z])
        return float((proj.max(axis=0) - proj.min(axis=0)).max())
    best = 0.0
    for i in range(0, len(v), 1024):  # blocks bound memory at 1024 × |hull| distances
        best = max(best, float(np.linalg.norm(v[i:i + 1024, None] - v[None], axis=-1).max()))
    return best


def default_voxel(diameter: float) -> float:
    """Default voxel size (metres) for an object of ``diameter`` metres: ``diameter / 40``."""
    return _positive(diameter, "diameter") * VOXEL_FRACTION


def estimate_normals(points: ArrayLike, *, k: int = 16, viewpoint: ArrayLike | None = None,
                     return_curvature: bool = False):
    """Unit surface normals ``(n, 3)`` by PCA of each point's ``k`` nearest neighbours.

    The normal is the eigenvector of the smallest eigenvalue of the neighbourhood covariance;
    the surface variation ``λ₀ / (λ₀ + λ₁ + λ₂)`` (0 on a plane, 1/3 for isotropic noise) is
    returned too when ``return_curvature``. Without ``viewpoint`` the sign is arbitrary (axial);
    with a sensor position (metres, same frame) normals face it: ``n · (viewpoint − p) ≥ 0``.
    """
    p = _points(points, min_rows=3)
    k = _count(k, "k", 3)
    if k > len(p):
        raise ValueError(f"k = {k} neighbours needs at least {k} points, got {len(p)}")
    vp = _viewpoint(viewpoint)
    normals, curvature = _core.estimate_normals(p, k)
    if vp is not None:
        flip = np.einsum("ij,ij->i", normals, vp - p) < 0
        normals[flip] *= -1.0
    return (normals, curvature) if return_curvature else normals


def voxel_downsample(points: ArrayLike, voxel: float, normals: ArrayLike | None = None):
    """One point per occupied cube of side ``voxel`` metres: the centroid of its points.

    With ``normals``, each cell's direction is the principal eigenvector of ``Σ n nᵀ`` over its
    points — the axial mean, insensitive to the normals' signs — signed to agree with the plain
    sum ``Σ n`` so that consistently oriented input (e.g. towards a sensor) stays oriented.
    Cells are in order of first appearance. Returns ``points`` or ``(points, normals)``.
    """
    p = _points(points)
    voxel = _positive(voxel, "voxel")
    labels, n_cells = _core.voxel_labels(p, voxel)
    labels = labels.astype(np.intp)
    count = np.bincount(labels, minlength=n_cells).astype(np.float64)
    centroid = np.stack([np.bincount(labels, p[:, c], n_cells) for c in range(3)], axis=1) / count[:, None]
    if normals is None:
        return centroid
    nrm = _normals(normals, len(p))
    outer = (nrm[:, :, None] * nrm[:, None, :]).reshape(-1, 9)
    scatter = np.stack([np.bincount(labels, outer[:, c], n_cells) for c in range(9)], axis=1)
    _, vecs = np.linalg.eigh(scatter.reshape(-1, 3, 3))
    axis = vecs[:, :, -1]
    total = np.stack([np.bincount(labels, nrm[:, c], n_cells) for c in range(3)], axis=1)
    axis[np.einsum("ij,ij->i", axis, total) < 0] *= -1.0
    return centroid, axis


def _as_cloud(cloud, normals):
    """(points, normals or None) from an array or a :class:`graspdens.io.PointCloud`."""
    from .io import PointCloud

    if isinstance(cloud, PointCloud):
        return cloud.points, (normals if normals is not None else cloud.normals)
    return cloud, normals


def _cloud_colours(cloud) -> NDArray[np.float64] | None:
    """A :class:`graspdens.io.PointCloud`'s colours as floats in [0, 1] (uint8 / 255), or None."""
    from .io import PointCloud

    if isinstance(cloud, PointCloud) and cloud.colors is not None:
        return cloud.colors.astype(np.float64) / 255.0
    return None


def _colour_array(a, n: int, name: str = "appearance", cols: tuple[int, ...] = (3,)) -> NDArray[np.float64]:
    """Explicit colours as floats in [0, 1]: uint8 arrays are divided by 255, floats kept."""
    if isinstance(a, (str, bytes, os.PathLike)):
        raise TypeError(f"{name} must be an array of RGB colours, got {type(a).__name__}")
    arr = np.asarray(a) if isinstance(a, np.ndarray) else None
    if arr is not None and arr.dtype == np.uint8:
        arr = arr.astype(np.float64) / 255.0
    else:
        arr = real_array(a, name)
    shapes = " or ".join(f"({n}, {c})" for c in cols)
    if arr.ndim != 2 or arr.shape[1] not in cols:
        raise ValueError(f"{name} must have shape {shapes}, got {arr.shape}")
    if arr.shape[0] != n:
        raise ValueError(f"{name} has {arr.shape[0]} rows but there are {n} points")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} has NaN or infinite colours; colours are RGB floats in [0, 1]")
    if arr.size and (arr.min() < 0 or arr.max() > 1):
        raise ValueError(f"{name} must be RGB floats in [0, 1] (or uint8), got a range "
                         f"[{arr.min():g}, {arr.max():g}]; divide 8-bit colours by 255")
    return np.ascontiguousarray(arr)


def _choose_colours(appearance, available, n: int, what: str, cols: tuple[int, ...] = (3,)):
    """The colours a builder uses: ``None`` → ``available`` (maybe None), ``False`` → None,
    ``True`` → ``available`` or an error, an array → that array (validated)."""
    if appearance is None:
        return available
    if isinstance(appearance, (bool, np.bool_)):
        if appearance and available is None:
            raise ValueError(f"appearance=True but {what} has no colours")
        return available if appearance else None
    return _colour_array(appearance, n, cols=cols)


def _voxel_colours(points, voxel: float, colours) -> NDArray[np.float64]:
    """Mean colour of each occupied voxel, cells in the order of :func:`voxel_downsample`."""
    labels, n_cells = _core.voxel_labels(points, voxel)
    labels = labels.astype(np.intp)
    count = np.bincount(labels, minlength=n_cells).astype(np.float64)
    mean = np.stack([np.bincount(labels, colours[:, c], n_cells) for c in range(colours.shape[1])], axis=1)
    # Rounding can push a mean of values in [0, 1] a hair outside; the core checks the range.
    return np.clip(mean / count[:, None], 0.0, 1.0)


def _density(points, directions, voxel, position_bandwidth, orientation_bandwidth, colours=None,
             appearance_bandwidth=None, weights=None, source: str = "the model") -> R3S2Density:
    st = voxel * BANDWIDTH_VOXELS if position_bandwidth is None else _positive(position_bandwidth, "position_bandwidth")
    sr = _positive(orientation_bandwidth, "orientation_bandwidth")
    if sr > math.pi:
        raise ValueError(f"orientation_bandwidth is an angle in radians <= pi, got {sr}")
    if colours is None:
        if appearance_bandwidth is not None:
            raise ValueError(f"appearance_bandwidth was given but {source} has no colours")
        return R3S2Density(np.hstack([points, directions]), weights, position_bandwidth=st, orientation_bandwidth=sr)
    sc = DEFAULT_APPEARANCE_BANDWIDTH if appearance_bandwidth is None else _positive(appearance_bandwidth,
                                                                                       "appearance_bandwidth")
    return R3S2Density(np.hstack([points, directions]), weights, position_bandwidth=st, orientation_bandwidth=sr,
                       appearance=colours, appearance_bandwidth=sc)


def surface_model(cloud, normals: ArrayLike | None = None, *, voxel: float | None = None,
                  position_bandwidth: float | None = None,
                  orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH, k: int = 16,
                  viewpoint: ArrayLike | None = None, appearance=None,
                  appearance_bandwidth: float | None = None) -> R3S2Density:
    """Surface-point visual model of an object from its points (metres), SPEC §4.

    ``cloud``: ``(n, 3)`` points or a :class:`graspdens.io.PointCloud` (its normals are used).
    Missing normals are estimated by PCA on the *full-resolution* cloud (``k`` neighbours,
    oriented towards ``viewpoint`` if given), then points and normals are voxel-averaged
    (:func:`voxel_downsample`). ``voxel`` defaults to ``diameter / 40``, ``voxel=0`` keeps every
    point; ``position_bandwidth`` defaults to one voxel (or ``diameter / 40`` without a grid).

    ``appearance``: ``None`` uses the cloud's ``colors`` when it is a coloured
    :class:`graspdens.io.PointCloud`, ``False`` ignores them, ``True`` requires them, or an
    ``(n, 3)`` array of colours (floats in [0, 1] or uint8); each particle then carries its voxel's
    mean colour (``c₁ = c₂``), with bandwidth ``appearance_bandwidth`` (default 0.1).
    """
    raw = _cloud_colours(cloud)
    pts, nrm = _as_cloud(cloud, normals)
    pts = _points(pts)
    colours = _choose_colours(appearance, raw, len(pts), "the cloud")
    nrm = estimate_normals(pts, k=min(k, len(pts)), viewpoint=viewpoint) if nrm is None else _normals(nrm, len(pts))
    if voxel is None:
        voxel = default_voxel(cloud_diameter(pts))
    if isinstance(voxel, (int, float, np.integer, np.floating)) and not isinstance(voxel, bool) and voxel == 0:
        scale = default_voxel(cloud_diameter(pts))
    else:
        scale = _positive(voxel, "voxel")
        if colours is not None:
            colours = _voxel_colours(pts, scale, colours)
        pts, nrm = voxel_downsample(pts, scale, nrm)
    return _density(pts, nrm, scale, position_bandwidth, orientation_bandwidth, colours, appearance_bandwidth)


def segment_plane(points: ArrayLike, threshold: float, *, iterations: int = 256,
                  seed: int = 0) -> tuple[NDArray[np.float64], float, NDArray[np.bool_]]:
    """The plane with most points within ``threshold`` metres (RANSAC), refined by least squares.

    ``iterations`` planes through 3 random points are scored by their inlier count; the best
    one's inliers are refit (PCA: normal = smallest-variance axis through their centroid) and
    re-selected. Returns ``(unit normal (3,), offset d, inlier mask)`` with the plane
    ``n·p = d``. With inlier fraction ``w`` a draw is all-inlier with probability ``w³``: 256
    draws miss a plane holding 25 % of the points with probability ``(1 − 0.25³)²⁵⁶ ≈ 2e-2``,
    one holding 40 % with probability ``4e-8``.
    """
    p = _points(points, min_rows=3)
    threshold = _positive(threshold, "threshold")
    iterations = _count(iterations, "iterations", 1, MAX_RANSAC_ITERATIONS)
    rng = np.random.default_rng(seed)
    tri = p[rng.integers(0, len(p), (iterations, 3))]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(normal, axis=1)
    ok = length > 1e-12
    if not ok.any():
        raise ValueError("the points are collinear: no plane is defined")
    normal, tri = normal[ok] / length[ok, None], tri[ok]
    offset = np.einsum("ij,ij->i", normal, tri[:, 0])
    best, best_count = 0, -1
    for i in range(0, len(normal), 32):  # blocks of 32 planes bound memory at 32 × n distances
        counts = (np.abs(p @ normal[i:i + 32].T - offset[i:i + 32]) < threshold).sum(axis=0)
        if counts.max() > best_count:
            best, best_count = i + int(counts.argmax()), int(counts.max())
    inliers = np.abs(p @ normal[best] - offset[best]) < threshold
    centre = p[inliers].mean(axis=0)
    _, vecs = np.linalg.eigh(np.cov((p[inliers] - centre).T))
    n = vecs[:, 0]
    d = float(n @ centre)
    return n, d, np.abs(p @ n - d) < threshold


def scene_model(cloud, *, voxel: float, position_bandwidth: float | None = None,
                orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH, k: int = 16,
                viewpoint: ArrayLike | None = None, remove_plane: bool = False,
                plane_threshold: float | None = None, appearance=None,
                appearance_bandwidth: float | None = None) -> R3S2Density:
    """Surface-point model of a scene (metres) for pose estimation.

    ``voxel`` is required and should be the model's (e.g. ``default_voxel(model diameter)``):
    a scene's own extent says nothing about the scale of the objects in it. Bandwidths default
    as in :func:`surface_model`, hence equal the model's for the same voxel size.

    ``remove_plane=True`` drops the dominant plane's points (:func:`segment_plane`, within
    ``plane_threshold``, default ``voxel / 2``) — the table of a tabletop scene. Do it when the
    scene has a support plane: a planar patch explains a large share of any model placed
    against it, so the table otherwise attracts both the hypotheses and the score (on the pose
    benchmark, hard-setting success rises from 55 % to 80 % with it). Normals are estimated
    before the removal, so points at the object's foot keep their true neighbourhood.

    ``appearance`` and ``appearance_bandwidth`` as in :func:`surface_model` (by default the
    cloud's colours when it has them; they count in pose scores only if the model has colours too).
    """
    voxel = _positive(voxel, "voxel")
    if not remove_plane:
        return surface_model(cloud, voxel=voxel, position_bandwidth=position_bandwidth,
                             orientation_bandwidth=orientation_bandwidth, k=k, viewpoint=viewpoint,
                             appearance=appearance, appearance_bandwidth=appearance_bandwidth)
    raw = _cloud_colours(cloud)
    pts, nrm = _as_cloud(cloud, None)
    pts = _points(pts, min_rows=3)
    colours = _choose_colours(appearance, raw, len(pts), "the cloud")
    nrm = estimate_normals(pts, k=min(k, len(pts)), viewpoint=viewpoint) if nrm is None else _normals(nrm, len(pts))
    thr = voxel / 2 if plane_threshold is None else _positive(plane_threshold, "plane_threshold")
    keep = ~segment_plane(pts, thr)[2]
    if not keep.any():
        raise ValueError("every scene point lies on the dominant plane: nothing is left to match")
    return surface_model(pts[keep], nrm[keep], voxel=voxel, position_bandwidth=position_bandwidth,
                         orientation_bandwidth=orientation_bandwidth,
                         appearance=False if colours is None else colours[keep],
                         appearance_bandwidth=appearance_bandwidth)


# ----------------------------------------------------------------------------- meshes

def _mesh(mesh):
    import trimesh

    if isinstance(mesh, (str, os.PathLike)):
        from .io import read_mesh

        mesh = read_mesh(Path(mesh))
    if not isinstance(mesh, trimesh.Trimesh):
        raise TypeError(f"mesh must be a trimesh.Trimesh or a path, got {type(mesh).__name__}")
    if len(mesh.faces) == 0 or not (mesh.area > 0):
        raise ValueError("mesh has no triangles of positive area")
    return mesh


def mesh_face_colours(mesh) -> NDArray[np.float64] | None:
    """RGB colour of each face of a mesh, floats in [0, 1] ``(F, 3)``, or ``None`` if it has none.

    Face colours are used as they are; vertex colours are averaged over each face's three
    vertices; a textured mesh is first converted with trimesh's ``to_color`` (texture sampled at
    the vertices). Alpha is ignored.
    """
    m = _mesh(mesh)
    vis = m.visual
    kind = getattr(vis, "kind", None)
    if kind == "texture":
        try:
            vis = vis.to_color()
        except Exception:  # noqa: BLE001 - a texture without image or UVs: no colours
            return None
        kind = getattr(vis, "kind", None)
    if kind == "face":
        fc = np.asarray(vis.face_colors)[:, :3].astype(np.float64)
    elif kind == "vertex":
        fc = np.asarray(vis.vertex_colors)[:, :3].astype(np.float64)[np.asarray(m.faces)].mean(axis=1)
    else:
        return None
    if fc.shape[0] != len(m.faces):
        return None
    return fc / 255.0


def mesh_surface_model(mesh, *, voxel: float | None = None, n_points: int | None = None, seed: int = 0,
                       position_bandwidth: float | None = None,
                       orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH, appearance=None,
                       appearance_bandwidth: float | None = None) -> R3S2Density:
    """Surface-point visual model sampled from a triangle mesh (metres) or a mesh file.

    ``n_points`` area-uniform samples (default: 8 per voxel-sized patch, ``8·area/voxel²``, at
    least 10 000) carry their face normals, then are voxel-averaged like a scan, so the model's
    particle density matches a scene model made with the same ``voxel`` (default
    ``diameter / 40``). ``seed`` makes the sampling reproducible.

    ``appearance``: ``None`` uses the mesh's colours (:func:`mesh_face_colours`) when it has
    them, ``False`` ignores them, ``True`` requires them, or an ``(F, 3)`` array of face colours;
    each sample carries its face's colour, voxel-averaged.
    """
    from ._mesh_geometry import sample_surface

    m = _mesh(mesh)
    fc = _choose_colours(appearance, mesh_face_colours(m), len(m.faces), "the mesh")
    voxel = default_voxel(cloud_diameter(m.vertices)) if voxel is None else _positive(voxel, "voxel")
    if n_points is None:
        wanted = max(10_000.0, 8 * m.area / voxel**2)
        if not wanted <= MAX_MODEL_PARTICLES:
            raise ValueError(f"voxel = {voxel} m would sample {wanted:.3g} surface points (8 per voxel face "
                             f"area); at most MAX_MODEL_PARTICLES = {MAX_MODEL_PARTICLES}: use a larger voxel")
        n_points = int(wanted)
    n_points = _count(n_points, "n_points", 1)
    pts, face = sample_surface(m, n_points, np.random.default_rng(seed))
    colours = None if fc is None else _voxel_colours(pts, voxel, fc[face])
    pts, nrm = voxel_downsample(pts, voxel, np.asarray(m.face_normals)[face])
    return _density(pts, nrm, voxel, position_bandwidth, orientation_bandwidth, colours, appearance_bandwidth)


def feature_edges(mesh, feature_angle: float = math.radians(30.0), *, boundary: bool = True) -> NDArray[np.float64]:
    """Sharp edges of a mesh as segments ``(m, 2, 3)``: edges whose two faces' normals differ
    by more than ``feature_angle`` radians, plus (``boundary``) edges of a single face.

    Vertices are merged first, so meshes stored with per-face vertex copies work too.
    """
    return _feature_edges(_mesh(mesh), feature_angle, boundary)[0]


def _feature_edges(m, feature_angle: float, boundary: bool) -> tuple[NDArray[np.float64], NDArray[np.intp]]:
    """:func:`feature_edges` and the two faces beside each edge ``(m, 2)`` (a boundary edge's
    one face twice), indices into ``m.faces`` (``None`` if merging vertices dropped faces)."""
    import trimesh

    angle = _positive(feature_angle, "feature_angle")
    if angle >= math.pi:
        raise ValueError(f"feature_angle must be below pi radians, got {angle}")
    n_faces = len(m.faces)
    m = trimesh.Trimesh(m.vertices.copy(), m.faces.copy(), process=True)
    same_faces = len(m.faces) == n_faces  # merging vertices keeps faces in place
    # Each face edge as a sorted vertex pair; edges shared by two faces compare their normals.
    pairs = np.sort(m.faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
    face = np.repeat(np.arange(len(m.faces)), 3)
    uniq, inv, counts = np.unique(pairs, axis=0, return_inverse=True, return_counts=True)
    inv = inv.ravel()
    order = np.argsort(inv, kind="stable")
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])
    two = counts == 2
    f1, f2 = face[order[start[two]]], face[order[start[two] + 1]]
    fn = np.asarray(m.face_normals)
    dihedral = np.arccos(np.clip(np.einsum("ij,ij->i", fn[f1], fn[f2]), -1.0, 1.0))
    sharp = dihedral > angle
    edges = [uniq[two][sharp]]
    faces = [np.column_stack([f1[sharp], f2[sharp]])]
    if boundary:
        one = counts == 1  # used by a single face
        edges.append(uniq[one])
        f = face[order[start[one]]]
        faces.append(np.column_stack([f, f]))
    idx = np.concatenate(edges, axis=0).reshape(-1, 2)
    faces = np.concatenate(faces, axis=0).reshape(-1, 2).astype(np.intp) if same_faces else None
    return m.vertices[idx], faces


def edge_model(mesh, *, feature_angle: float = math.radians(30.0), spacing: float | None = None,
               boundary: bool = True, position_bandwidth: float | None = None,
               orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH, appearance=None,
               appearance_bandwidth: float | None = None) -> R3S2Density:
    """Edge visual model (SPEC §4): particles every ``spacing`` metres along the mesh's sharp
    feature edges (:func:`feature_edges`), direction = the edge tangent (axial).

    A segment of length ``L`` gets ``max(1, round(L / spacing))`` particles at the centres of
    equal sub-segments, so collinear triangle edges together sample a long edge uniformly.
    ``spacing`` defaults to the default voxel (``diameter / 40``), ``σ_t`` to the spacing.

    Colours (thesis Figure 3.2): each particle carries the colours of the two faces beside its
    edge (a boundary edge: its one face twice). ``appearance``: ``None`` uses the mesh's colours
    (:func:`mesh_face_colours`) when it has them, ``False`` ignores them, ``True`` requires them,
    or an ``(F, 3)`` array of face colours.
    """
    m = _mesh(mesh)
    fc = _choose_colours(appearance, mesh_face_colours(m), len(m.faces), "the mesh")
    spacing = default_voxel(cloud_diameter(m.vertices)) if spacing is None else _positive(spacing, "spacing")
    angle = _positive(feature_angle, "feature_angle")
    if angle >= math.pi:
        raise ValueError(f"feature_angle must be below pi radians, got {angle}")
    seg, faces = _feature_edges(m, angle, boundary)
    if len(seg) == 0:
        raise ValueError(f"the mesh has no edges sharper than {math.degrees(feature_angle):.1f} degrees")
    if fc is not None and faces is None:
        raise ValueError("the mesh lost faces when its vertices were merged: edge colours cannot be attributed")
    sides = None if fc is None else np.hstack([fc[faces[:, 0]], fc[faces[:, 1]]])
    return segment_model(seg, spacing=spacing, position_bandwidth=position_bandwidth,
                         orientation_bandwidth=orientation_bandwidth,
                         appearance=False if sides is None else sides, appearance_bandwidth=appearance_bandwidth)


def segment_model(segments: ArrayLike, *, spacing: float | None = None, position_bandwidth: float | None = None,
                  orientation_bandwidth: float = DEFAULT_ORIENTATION_BANDWIDTH, appearance=None,
                  appearance_bandwidth: float | None = None) -> R3S2Density:
    """Edge visual model from 3-D line segments ``(k, 2, 3)`` (metres) — e.g. edges detected in
    images and triangulated, read with :func:`graspdens.io.read_segments`: particles every
    ``spacing`` metres along each segment, direction = its tangent (axial), each weighted by the
    length it stands for. ``spacing`` defaults to ``diameter / 40`` of the segments' end points,
    ``σ_t`` to the spacing.

    ``appearance``: the colours of each segment's two sides ``(k, 6)`` ``[r₁ g₁ b₁ r₂ g₂ b₂]``
    or one colour ``(k, 3)``, floats in [0, 1] (or uint8), as returned by
    ``read_segments(path, return_colors=True)``; every particle of a segment carries them.
    ``None`` or ``False``: a colour-blind model.
    """
    seg = real_array(segments, "segments")
    if seg.ndim != 3 or seg.shape[1:] != (2, 3):
        raise ValueError(f"segments must have shape (k, 2, 3) [end points], got {seg.shape}")
    if not np.all(np.isfinite(seg)):
        raise ValueError("segments contain NaN or infinite coordinates")
    colours = None
    if appearance is not None and not isinstance(appearance, (bool, np.bool_)):
        colours = _colour_array(appearance, len(seg), cols=(3, 6))
    elif appearance is True:
        raise ValueError("appearance=True needs colours: pass the segments' colours as an array")
    a, b = seg[:, 0], seg[:, 1]
    length = np.linalg.norm(b - a, axis=1)
    keep = length > 0
    if not keep.any():
        raise ValueError("every segment has zero length: no edge direction to model")
    a, b, length = a[keep], b[keep], length[keep]
    ends = np.vstack([a, b])
    spacing = default_voxel(cloud_diameter(ends)) if spacing is None else _positive(spacing, "spacing")
    per_segment = np.maximum(1.0, np.rint(length / spacing))
    if not per_segment.sum() <= MAX_MODEL_PARTICLES:
        raise ValueError(f"spacing = {spacing} m would place {per_segment.sum():.3g} particles along the "
                         f"segments; at most MAX_MODEL_PARTICLES = {MAX_MODEL_PARTICLES}: use a larger spacing")
    count = per_segment.astype(np.intp)
    owner = np.repeat(np.arange(len(a)), count)
    # Position of each particle along its segment: (j + 1/2) / count, j = 0 … count − 1.
    j = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    t = (j + 0.5) / count[owner]
    pts = a[owner] + t[:, None] * (b - a)[owner]
    tangent = (b - a)[owner] / length[owner, None]
    # Particles stand for equal lengths of edge: a short segment's single particle weighs less.
    weights = (length / count)[owner]
    return _density(pts, tangent, spacing, position_bandwidth, orientation_bandwidth,
                    None if colours is None else colours[keep][owner], appearance_bandwidth, weights,
                    source="the set of segments")


def hierarchical_model(flat_model: R3S2Density, **kwargs):
    """A hierarchy of parts learned bottom-up from a flat visual model (SPEC §11): see
    :func:`graspdens.hierarchy.learn_hierarchy` for the settings and their defaults."""
    from .hierarchy.model import learn_hierarchy

    return learn_hierarchy(flat_model, **kwargs)
