"""Grasp-trial objects: built-in assets, user meshes, convex decomposition and its disk cache.

An object is a watertight visual mesh in its own frame (m) plus a set of convex parts that
MuJoCo collides with (MuJoCo treats every mesh geom as its convex hull, so a non-convex object
needs a decomposition; we use CoACD). Built-in objects ship their parts in ``assets/objects``;
a user mesh is decomposed on first use and cached under
``$GRASPDENS_CACHE`` or ``~/.cache/graspdens/meshes/<sha256 of the file>/``.

Torque reference and scale for the Ferrari–Canny measure (SPEC §6): ``center`` is the centre of
mass of the solid (uniform density), ``radius`` the maximum distance of a vertex from it.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

__all__ = [
    "BUILTIN_OBJECTS", "GraspObject", "load_object", "assets_dir", "decompose",
    "read_parts", "write_parts", "validate_solid", "COACD_PARAMS",
]

BUILTIN_OBJECTS = ("goblet", "mug", "teapot", "wine_glass")
MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf")
#: CoACD settings for every decomposition (built-in and user meshes), fixed seed: reproducible.
COACD_PARAMS = dict(threshold=0.04, max_convex_hull=32, preprocess_mode="auto",
                    preprocess_resolution=60, resolution=2000, mcts_iterations=150,
                    max_ch_vertex=64, seed=0)
#: Bumped when the decomposition settings or the cache layout change.
CACHE_VERSION = 1


def assets_dir() -> Path:
    """Directory holding ``barrett_hand.xml`` and ``objects/``.

    Looked up in order: ``$GRASPDENS_ASSETS``; ``graspdens/assets`` inside the installed
    package (wheels); the repository's ``assets/`` (editable installs and source checkouts).
    """
    env = os.environ.get("GRASPDENS_ASSETS")
    if env:
        p = Path(env).expanduser()
        if not (p / "objects").is_dir():
            raise FileNotFoundError(f"GRASPDENS_ASSETS={env!r} has no objects/ directory")
        return p
    here = Path(__file__).resolve().parent          # .../graspdens/grasp
    candidates = [here.parent / "assets", here.parents[2] / "assets"]
    for p in candidates:
        if (p / "objects").is_dir():
            return p
    raise FileNotFoundError(
        "graspdens assets not found (looked in $GRASPDENS_ASSETS, "
        + ", ".join(str(c) for c in candidates) + ")")


def _cache_root() -> Path:
    env = os.environ.get("GRASPDENS_CACHE")
    base = Path(env).expanduser() if env else Path.home() / ".cache" / "graspdens"
    return base / "meshes"


@dataclass(frozen=True)
class GraspObject:
    """A graspable rigid object, in its own frame (m)."""

    name: str
    vertices: np.ndarray          # (nv, 3) visual mesh
    faces: np.ndarray             # (nf, 3)
    parts: tuple                  # ((V_k (m_k, 3), F_k (f_k, 3)), ...) convex parts
    center: np.ndarray            # (3,) centre of mass
    radius: float                 # max distance of a vertex from ``center``

    @property
    def height(self) -> float:
        return float(np.ptp(self.vertices[:, 2]))

    @property
    def geometry_sha256(self) -> str:
        """SHA-256 of the collision geometry (the convex parts' vertices), hex.

        Trial checkpoints and learning runs record it, so that a run started on one geometry is
        never resumed on another (e.g. after an asset's decomposition changed)."""
        h = hashlib.sha256()
        for v, _f in self.parts:
            v = np.ascontiguousarray(v, dtype=np.float64)
            h.update(np.int64(len(v)).tobytes())
            h.update(v.tobytes())
        return h.hexdigest()

    def trimesh(self):
        import trimesh
        return trimesh.Trimesh(self.vertices, self.faces, process=False)


# ---------------------------------------------------------------------------------------------
# Parts files: one OBJ, one ``o part_k`` group per convex hull (readable by any mesh viewer).

def write_parts(path, parts) -> None:
    """Write convex parts ``[(V, F), ...]`` as one OBJ with a group per part."""
    lines = ["# convex decomposition (CoACD), one object per convex part, metres"]
    base = 1
    for k, (v, f) in enumerate(parts):
        lines.append(f"o part_{k:02d}")
        lines.extend(f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(v))
        lines.extend(f"f {a + base} {b + base} {c + base}" for a, b, c in np.asarray(f))
        base += len(v)
    Path(path).write_text("\n".join(lines) + "\n")


def read_parts(path) -> tuple:
    """Read the parts written by :func:`write_parts`."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"convex parts file not found: {path}")
    verts, groups = [], []
    for line in path.read_text().splitlines():
        if line.startswith("o "):
            groups.append([len(verts), []])
        elif line.startswith("v "):
            verts.append([float(t) for t in line.split()[1:4]])
        elif line.startswith("f "):
            if not groups:
                raise ValueError(f"{path}: face before any 'o' group")
            groups[-1][1].append([int(t.split("/")[0]) - 1 for t in line.split()[1:4]])
    verts = np.asarray(verts, dtype=np.float64)
    parts = []
    bounds = [g[0] for g in groups] + [len(verts)]
    for (start, faces), end in zip(groups, bounds[1:]):
        f = np.asarray(faces, dtype=np.int64) - start
        parts.append((verts[start:end].copy(), f))
    if not parts:
        raise ValueError(f"{path}: no convex parts")
    return tuple(parts)


# ---------------------------------------------------------------------------------------------

def validate_solid(mesh, source: str = "mesh"):
    """Check that a trimesh is a usable solid; return it with consistent outward winding.

    Raises ``ValueError`` naming the problem: no faces, non-finite vertices, open surface
    (holes), zero or negative volume, or a size that is not plausibly metres (1 mm – 2 m).
    """
    import trimesh
    if isinstance(mesh, trimesh.Scene):
        mesh = mesh.to_geometry() if hasattr(mesh, "to_geometry") else mesh.dump(concatenate=True)
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{source}: not a triangle mesh (no faces)")
    if not np.all(np.isfinite(mesh.vertices)):
        raise ValueError(f"{source}: vertices contain NaN or infinite values")
    mesh = mesh.copy()
    mesh.merge_vertices()
    mesh.update_faces(mesh.nondegenerate_faces())
    mesh.remove_unreferenced_vertices()
    if not mesh.is_watertight:
        open_edges = int(np.sum(np.bincount(mesh.edges_unique_inverse) == 1))
        raise ValueError(f"{source}: mesh is not watertight ({open_edges} boundary edges); "
                         "a grasp object must be a closed solid")
    trimesh.repair.fix_normals(mesh)
    if not mesh.volume > 0:
        raise ValueError(f"{source}: mesh encloses no volume")
    ext = float(np.max(mesh.extents))
    if not 1e-3 <= ext <= 2.0:
        raise ValueError(f"{source}: largest extent {ext:g} is not within 1 mm – 2 m; "
                         "meshes must be in metres")
    return mesh


def decompose(mesh, **overrides) -> tuple:
    """Convex decomposition of a watertight trimesh with CoACD: ``((V, F), ...)``."""
    import coacd
    params = dict(COACD_PARAMS, **overrides)
    try:
        coacd.set_log_level("error")
    except AttributeError:  # older coacd
        pass
    cm = coacd.Mesh(np.asarray(mesh.vertices, dtype=np.float64),
                    np.asarray(mesh.faces, dtype=np.int32))
    out = coacd.run_coacd(cm, **params)
    parts = tuple((np.asarray(v, dtype=np.float64), np.asarray(f, dtype=np.int64))
                  for v, f in out)
    if not parts:
        raise ValueError("convex decomposition produced no parts")
    return parts


def _mass_frame(vertices, faces) -> tuple[np.ndarray, float]:
    import trimesh
    m = trimesh.Trimesh(vertices, faces, process=False)
    c = np.asarray(m.center_mass, dtype=np.float64)
    r = float(np.max(np.linalg.norm(vertices - c, axis=1)))
    return c, r


def _load_builtin(name: str) -> GraspObject:
    import trimesh
    d = assets_dir() / "objects" / name
    vis = d / "visual.obj"
    if not vis.is_file():
        raise FileNotFoundError(f"built-in object {name!r}: missing {vis}")
    mesh = trimesh.load(vis, force="mesh", process=False)
    parts = read_parts(d / "collision.obj")
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    c, r = _mass_frame(v, f)
    return GraspObject(name, v, f, parts, c, r)


def _load_user_mesh(path: Path) -> GraspObject:
    import trimesh
    if not path.is_file():
        raise FileNotFoundError(f"mesh file not found: {path}")
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ValueError(f"{path}: unsupported mesh format {path.suffix!r} "
                         f"(expected one of {', '.join(MESH_SUFFIXES)})")
    data = path.read_bytes()
    try:
        raw = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:  # trimesh raises many types on garbage input
        raise ValueError(f"{path}: cannot be read as a mesh ({exc})") from exc
    mesh = validate_solid(raw, str(path))
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    key = hashlib.sha256(data + f"|v{CACHE_VERSION}".encode()).hexdigest()
    cache = _cache_root() / key
    parts_file = cache / "collision.obj"
    if parts_file.is_file():
        parts = read_parts(parts_file)
    else:
        parts = decompose(mesh)
        cache.mkdir(parents=True, exist_ok=True)
        tmp = cache / f"collision.obj.tmp{os.getpid()}"
        write_parts(tmp, parts)
        os.replace(tmp, parts_file)       # atomic: concurrent workers never see half a file
        (cache / "source.json").write_text(json.dumps(
            {"source": str(path), "coacd": COACD_PARAMS, "parts": len(parts)}, indent=1))
    c, r = _mass_frame(v, f)
    return GraspObject(path.stem, v, f, parts, c, r)


def load_object(obj) -> GraspObject:
    """A :class:`GraspObject` from a built-in name, a mesh path, or a GraspObject (returned)."""
    if isinstance(obj, GraspObject):
        return obj
    if isinstance(obj, os.PathLike):
        return _load_user_mesh(Path(obj))
    if not isinstance(obj, str):
        raise TypeError(f"object must be a built-in name or a mesh path, got {type(obj).__name__}")
    if obj in BUILTIN_OBJECTS:
        return _load_builtin(obj)
    if Path(obj).suffix.lower() in MESH_SUFFIXES or os.sep in obj:
        return _load_user_mesh(Path(obj))
    raise ValueError(f"unknown object {obj!r}: use one of {', '.join(BUILTIN_OBJECTS)} "
                     "or a mesh file path")
