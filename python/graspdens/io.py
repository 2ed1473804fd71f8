"""Point clouds and meshes in and out: PLY, PCD, XYZ, Nuklei text files, meshes via trimesh.

Units. Everything returned is in SI metres. None of PLY, PCD or XYZ records a unit, so the
readers take ``units=`` ("m", "cm" or "mm"). With ``units=None`` they assume metres, the
convention of PCL, Open3D and depth sensors, and emit a :class:`UnitsWarning` when the cloud's
bounding-box diagonal exceeds :data:`SUSPICIOUS_DIAGONAL_M` (10 m), which for the tabletop data
this package is about usually means millimetres. Nuklei files are millimetres by Nuklei's
convention: :func:`read_nuklei_txt` defaults to ``units="mm"``.

Invalid points. Points with a non-finite coordinate (depth sensors write NaN for missing
depth), or with a non-finite or zero-length normal when normals are present, are dropped;
their number is :attr:`PointCloud.dropped_nan`. Normals are returned unit length.

Errors. For a bad file every reader raises exactly one of: ``FileNotFoundError`` (no such
path), ``IsADirectoryError`` (a directory), ``ValueError`` (anything else: not a regular file
— a FIFO, device or socket is refused without being opened for a blocking read — and every
kind of malformed, truncated or inconsistent content, the message naming the file and the
problem). Wrong argument types raise ``TypeError``; the operating system's refusals
(``PermissionError``) pass through. Readers never read more than the file's size and check
declared counts against the bytes present before allocating. Writers refuse complex or
non-numeric arrays (``TypeError``).

Formats and choices are documented in ``docs/io.md``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._io_common import (SUSPICIOUS_DIAGONAL_M, UNIT_SCALE, PointCloud, UnitsWarning, check_path,
                         read_regular_file, unit_scale)
from ._pcd import read_pcd, write_pcd
from ._ply import canonical_header, ply_layout, read_ply, write_ply
from ._text_formats import read_nuklei_txt, read_segments, read_xyz

__all__ = [
    "SUSPICIOUS_DIAGONAL_M",
    "UNIT_SCALE",
    "PointCloud",
    "read_segments",
    "UnitsWarning",
    "read_mesh",
    "read_nuklei_txt",
    "read_pcd",
    "read_ply",
    "read_point_cloud",
    "read_xyz",
    "write_pcd",
    "write_ply",
]

_READERS = {".ply": read_ply, ".pcd": read_pcd, ".xyz": read_xyz, ".xyzn": read_xyz,
            ".xyzrgb": read_xyz, ".txt": read_xyz, ".pts": read_xyz}


def read_point_cloud(path, *, units: str | None = None) -> PointCloud:
    """Read a point cloud, the format chosen by extension (.ply .pcd .xyz .xyzn .xyzrgb .txt .pts).

    ``units`` as in the module docstring; points come back in metres.
    """
    p = check_path(path)
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        raise ValueError(f"{p}: unknown point-cloud extension {p.suffix!r}; expected one of "
                         f"{sorted(_READERS)}")
    return reader(p, units=units)


def _checked_ply_mesh(p: Path, raw: bytes) -> tuple[bytes, tuple[int, int]]:
    """(canonical file, (vertices, triangles) declared) of a PLY mesh whose data are checked
    complete against the header. The canonical file has the header rewritten plainly (see
    :func:`canonical_header`) so the loader reads the header this module validated.

    A polygon of k >= 3 corners is k - 2 triangles (trimesh fans them); a face of fewer
    corners is an error here rather than a silently dropped face.
    """
    try:
        layout = ply_layout(p, raw, required=("vertex", "face"))
    except ValueError as exc:
        if "element (elements:" in str(exc):
            raise ValueError(f"{exc}; contains no triangles (a point cloud? use read_point_cloud)") from None
        raise
    counts = {el.name: el.count for el in layout.elements}
    sizes = layout.polygon_sizes.get("face")
    if sizes is None:
        raise ValueError(f"{p}: the PLY 'face' element has no list of vertex indices")
    if sizes.size and sizes.min() < 3:
        i = int(np.argmin(sizes))
        raise ValueError(f"{p}: PLY face {i} has {int(sizes[i])} vertices; faces need at least 3")
    return canonical_header(layout) + raw[layout.body:], (counts["vertex"], int((sizes - 2).sum()))


def read_mesh(path, *, units: str = "m"):
    """Load a triangle mesh with trimesh (OBJ, PLY, STL, OFF, GLB, ...), scaled to metres.

    Multi-part files (scenes) are concatenated into one mesh. Mesh files carry no unit
    either, but here ``units`` defaults to metres without a heuristic, since meshes are
    usually prepared by hand (pass ``units="mm"`` for e.g. the UWA models).

    The result is validated whatever the loader did: at least one triangle, every face index
    in ``[0, n_vertices)``, finite vertices; for PLY the header is checked against the data
    first (truncated or surplus data, faces of < 3 corners) and the loaded vertex and
    triangle counts must be the declared ones. Raises ``FileNotFoundError`` /
    ``IsADirectoryError`` for a bad path and ``ValueError`` for everything else (non-regular
    file, unreadable or inconsistent content).
    """
    import io as _stdio

    import trimesh

    scale, _, _ = unit_scale(units)
    p, raw = read_regular_file(path)
    file_type = p.suffix.lower().lstrip(".")
    declared = None
    if file_type == "ply":
        raw, declared = _checked_ply_mesh(p, raw)
    try:
        # From the bytes already read: the loader never opens the path itself (no second,
        # possibly blocking open); relative resources (OBJ materials) resolve beside the file.
        mesh = trimesh.load(file_obj=_stdio.BytesIO(raw), file_type=file_type, force="mesh",
                            process=False, resolver=trimesh.resolvers.FilePathResolver(str(p)))
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for broken files
        raise ValueError(f"{p}: cannot be read as a mesh: {type(exc).__name__}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{p}: contains no triangles (a point cloud? use read_point_cloud)")
    vertices, faces = np.asarray(mesh.vertices), np.asarray(mesh.faces)
    if not np.isfinite(vertices).all():
        raise ValueError(f"{p}: mesh has non-finite vertex coordinates")
    if faces.ndim != 2 or faces.shape[1] != 3:
        raise ValueError(f"{p}: faces have shape {faces.shape}, expected (n, 3) triangles")
    bad = (faces < 0) | (faces >= len(vertices))
    if bad.any():
        i = int(np.flatnonzero(bad.any(axis=1))[0])
        raise ValueError(f"{p}: face {i} refers to vertex {int(faces[i][bad[i]][0])}, outside "
                         f"[0, {len(vertices)}) (the mesh has {len(vertices)} vertices)")
    if declared is not None and (len(vertices), len(faces)) != declared:
        raise ValueError(f"{p}: the PLY header declares {declared[0]} vertices and "
                         f"{declared[1]} triangles, the loader returned {len(vertices)} and "
                         f"{len(faces)}")
    if scale != 1.0:
        mesh.apply_scale(scale)
    return mesh
