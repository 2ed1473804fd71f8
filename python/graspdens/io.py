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

Errors. Missing files raise ``FileNotFoundError``; malformed content raises ``ValueError``
naming the file and the problem; wrong argument types raise ``TypeError``.

Formats and choices are documented in ``docs/io.md``.
"""

from __future__ import annotations

import os
import struct
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ._lzf import lzf_decompress

__all__ = [
    "SUSPICIOUS_DIAGONAL_M",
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

#: Metres per unit for the ``units=`` argument.
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: With ``units=None`` a cloud whose bounding-box diagonal exceeds this many metres triggers
#: a :class:`UnitsWarning` (it is most likely in millimetres).
SUSPICIOUS_DIAGONAL_M = 10.0


class UnitsWarning(UserWarning):
    """A file's units were assumed and the data make the assumption doubtful."""


@dataclass(frozen=True)
class PointCloud:
    """A point cloud in metres.

    Attributes:
        points: ``(n, 3)`` float64, metres.
        normals: ``(n, 3)`` float64 unit vectors, or ``None``.
        colors: ``(n, 3)`` uint8 RGB, or ``None``.
        dropped_nan: points removed because a coordinate or normal was non-finite / zero.
        source_units: unit the file was interpreted in ("m", "cm" or "mm").
        units_assumed: True when ``source_units`` was not given by the caller.
    """

    points: np.ndarray
    normals: np.ndarray | None = None
    colors: np.ndarray | None = None
    dropped_nan: int = 0
    source_units: str = "m"
    units_assumed: bool = False

    def __post_init__(self) -> None:
        p = self.points
        if not isinstance(p, np.ndarray) or p.dtype != np.float64 or p.ndim != 2 or p.shape[1] != 3:
            raise ValueError("PointCloud.points must be a float64 array of shape (n, 3)")
        for name, arr, dtype in (("normals", self.normals, np.float64), ("colors", self.colors, np.uint8)):
            if arr is not None and (not isinstance(arr, np.ndarray) or arr.dtype != dtype
                                    or arr.shape != p.shape):
                raise ValueError(f"PointCloud.{name} must be None or a {np.dtype(dtype).name} "
                                 f"array of shape {p.shape}")

    def __len__(self) -> int:
        return self.points.shape[0]


# ----------------------------------------------------------------------------- helpers

def _check_path(path) -> Path:
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no such file: {p}")
    if p.is_dir():
        raise IsADirectoryError(f"is a directory, not a file: {p}")
    return p


def _unit_scale(units: str | None) -> tuple[float, str, bool]:
    """(metres per unit, unit name, assumed?) for a ``units=`` argument; None means metres."""
    if units is None:
        return 1.0, "m", True
    if not isinstance(units, str):
        raise TypeError(f"units must be a str ('m', 'cm' or 'mm') or None, got {type(units).__name__}")
    if units not in UNIT_SCALE:
        raise ValueError(f"unknown units {units!r}; expected one of {sorted(UNIT_SCALE)}")
    return UNIT_SCALE[units], units, False


def _finish(path: Path, xyz: np.ndarray, normals, colors, units: str | None) -> PointCloud:
    """Drop invalid points, normalise normals, scale to metres, check the unit assumption."""
    xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
    keep = np.isfinite(xyz).all(axis=1)
    if normals is not None:
        normals = np.asarray(normals, dtype=np.float64).reshape(-1, 3)
        norm = np.linalg.norm(normals, axis=1)
        keep &= np.isfinite(norm) & (norm > 0)
    dropped = int(keep.size - np.count_nonzero(keep))
    xyz = xyz[keep]
    if normals is not None:
        normals = normals[keep] / norm[keep, None]
    if colors is not None:
        colors = np.ascontiguousarray(colors[keep], dtype=np.uint8)
    scale, name, assumed = _unit_scale(units)
    xyz = xyz * scale
    if assumed and len(xyz):
        diag = float(np.linalg.norm(xyz.max(axis=0) - xyz.min(axis=0)))
        if diag > SUSPICIOUS_DIAGONAL_M:
            warnings.warn(
                f"{path}: no units given, assumed metres, but the cloud spans {diag:.4g} m; "
                f"if the file is in millimetres pass units='mm' (or units='m' to silence this)",
                UnitsWarning, stacklevel=3)
    return PointCloud(np.ascontiguousarray(xyz), normals, colors, dropped, name, assumed)


def _colors_from_columns(cols: dict[str, np.ndarray], names: tuple[str, str, str]) -> np.ndarray | None:
    """RGB uint8 from three columns: integers as they are, floats in [0, 1] scaled by 255."""
    if not all(n in cols for n in names):
        return None
    rgb = np.stack([cols[n] for n in names], axis=1)
    if np.issubdtype(rgb.dtype, np.floating):
        finite = rgb[np.isfinite(rgb)]
        if finite.size and finite.max() <= 1.0:
            rgb = rgb * 255.0
        rgb = np.nan_to_num(np.rint(rgb), nan=0.0)
    return np.clip(rgb, 0, 255).astype(np.uint8)


def _unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """PCL packs colour as uint32 0xAARRGGBB (stored under a float32 type for ``rgb``)."""
    v = packed.astype(np.uint32, copy=False)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=1).astype(np.uint8)


def _pack_rgb(colors: np.ndarray) -> np.ndarray:
    c = colors.astype(np.uint32)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


def _validate_write(points, normals, colors):
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3 or not np.issubdtype(points.dtype, np.number):
        raise ValueError(f"points must be a numeric array of shape (n, 3), got shape {points.shape}")
    if normals is not None:
        normals = np.asarray(normals)
        if normals.shape != points.shape:
            raise ValueError(f"normals must have shape {points.shape}, got {normals.shape}")
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != points.shape:
            raise ValueError(f"colors must have shape {points.shape}, got {colors.shape}")
        if not np.issubdtype(colors.dtype, np.integer) or colors.min(initial=0) < 0 or colors.max(initial=0) > 255:
            raise ValueError("colors must be integers in [0, 255] (uint8 RGB)")
        colors = colors.astype(np.uint8)
    return points.astype(np.float64), normals, colors


# ----------------------------------------------------------------------------- PLY

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
_PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class _PlyElement:
    name: str
    count: int
    # (name, dtype code) for scalars; (name, count code, item code) for lists
    props: list


def _parse_ply_header(path: Path, raw: bytes) -> tuple[str, list[_PlyElement], int]:
    if not raw.startswith(b"ply"):
        raise ValueError(f"{path}: not a PLY file (does not start with 'ply')")
    end = raw.find(b"end_header")
    if end < 0:
        raise ValueError(f"{path}: PLY header has no 'end_header' line")
    nl = raw.find(b"\n", end)
    body = len(raw) if nl < 0 else nl + 1
    lines = raw[:end].decode("ascii", errors="replace").splitlines()[1:]
    fmt, elements = None, []
    for lineno, line in enumerate(lines, start=2):
        tok = line.split()
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if len(tok) != 3 or tok[1] not in _PLY_FORMATS:
                raise ValueError(f"{path}: line {lineno}: bad PLY format line {line.strip()!r}")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not tok[2].isdigit():
                raise ValueError(f"{path}: line {lineno}: bad element line {line.strip()!r}")
            elements.append(_PlyElement(tok[1], int(tok[2]), []))
        elif tok[0] == "property":
            if not elements:
                raise ValueError(f"{path}: line {lineno}: property before any element")
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise ValueError(f"{path}: line {lineno}: unknown list type in {line.strip()!r}")
                elements[-1].props.append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1].props.append((tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise ValueError(f"{path}: line {lineno}: bad property line {line.strip()!r}")
        else:
            raise ValueError(f"{path}: line {lineno}: unknown PLY header keyword {tok[0]!r}")
    if fmt is None:
        raise ValueError(f"{path}: PLY header has no 'format' line")
    return fmt, elements, body


def _skip_binary_list_element(path: Path, el: _PlyElement, data: memoryview, pos: int, endian: str) -> int:
    """Byte position after element ``el`` (which has list properties) starting at ``pos``."""
    for _ in range(el.count):
        for prop in el.props:
            if len(prop) == 2:
                pos += np.dtype(prop[1]).itemsize
            else:
                csize = np.dtype(prop[1]).itemsize
                if pos + csize > len(data):
                    raise ValueError(f"{path}: PLY data truncated inside element {el.name!r}")
                n = int(np.frombuffer(data[pos:pos + csize], dtype=endian + prop[1])[0])
                pos += csize + n * np.dtype(prop[2]).itemsize
    return pos


def read_ply(path, *, units: str | None = None) -> PointCloud:
    """Read the ``vertex`` element of a PLY file (ascii, binary little or big endian).

    Properties used: ``x y z`` (required), ``nx ny nz`` or ``normal_x normal_y normal_z``,
    ``red green blue`` (or ``r g b`` / ``diffuse_red ...``). Faces and other elements are
    ignored: use :func:`read_mesh` for a mesh.
    """
    p = _check_path(path)
    raw = p.read_bytes()
    fmt, elements, pos = _parse_ply_header(p, raw)
    vertex = next((e for e in elements if e.name == "vertex"), None)
    if vertex is None:
        raise ValueError(f"{p}: PLY file has no 'vertex' element")
    if any(len(prop) != 2 for prop in vertex.props):
        raise ValueError(f"{p}: list properties in the 'vertex' element are not supported")
    names = [prop[0] for prop in vertex.props]
    if len(set(names)) != len(names):
        raise ValueError(f"{p}: duplicate property names in the 'vertex' element: {names}")

    if fmt == "ascii":
        lines = raw[pos:].decode("ascii", errors="replace").splitlines()
        # One record per line; elements before 'vertex' are skipped line by line.
        first = sum(e.count for e in elements[:elements.index(vertex)])
        rows = lines[first:first + vertex.count]
        if len(rows) < vertex.count:
            raise ValueError(f"{p}: PLY data truncated: {vertex.count} vertices declared, "
                             f"{len(rows)} lines found")
        try:
            values = np.array(" ".join(rows).split(), dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{p}: non-numeric value in PLY vertex data ({exc})") from None
        if values.size != vertex.count * len(names):
            raise ValueError(f"{p}: PLY vertex data has {values.size} values, expected "
                             f"{vertex.count} x {len(names)} properties")
        table = values.reshape(vertex.count, len(names))
        cols = {n: table[:, i] for i, n in enumerate(names)}
        # Integer colour properties arrive as floats here; keep them integral.
        for i, prop in enumerate(vertex.props):
            if prop[1][0] in "iu":
                cols[prop[0]] = table[:, i].astype(np.int64)
    else:
        endian = _PLY_FORMATS[fmt]
        view = memoryview(raw)
        for el in elements[:elements.index(vertex)]:
            if all(len(prop) == 2 for prop in el.props):
                pos += el.count * sum(np.dtype(prop[1]).itemsize for prop in el.props)
            else:
                pos = _skip_binary_list_element(p, el, view, pos, endian)
        dtype = np.dtype([(n, endian + code) for n, code in vertex.props])
        need = vertex.count * dtype.itemsize
        if pos + need > len(raw):
            raise ValueError(f"{p}: PLY data truncated: {vertex.count} vertices need {need} bytes, "
                             f"{max(len(raw) - pos, 0)} available")
        rec = np.frombuffer(raw, dtype=dtype, count=vertex.count, offset=pos)
        cols = {n: rec[n].astype(rec[n].dtype.newbyteorder("=")) for n in names}

    missing = [c for c in "xyz" if c not in cols]
    if missing:
        raise ValueError(f"{p}: PLY vertex element lacks coordinate(s) {missing}; has {names}")
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
    normals = None
    for nn in (("nx", "ny", "nz"), ("normal_x", "normal_y", "normal_z")):
        if all(n in cols for n in nn):
            normals = np.stack([cols[n] for n in nn], axis=1)
            break
    colors = None
    for cn in (("red", "green", "blue"), ("r", "g", "b"), ("diffuse_red", "diffuse_green", "diffuse_blue")):
        colors = _colors_from_columns(cols, cn)
        if colors is not None:
            break
    return _finish(p, xyz, normals, colors, units)


def write_ply(path, points, normals=None, colors=None, *, format: str = "binary_little_endian",
              units: str = "m") -> None:
    """Write a PLY point cloud: float32 ``x y z``, optional ``nx ny nz``, uchar ``red green blue``.

    ``points`` are metres; ``units`` is the unit written to the file (default metres).
    ``format`` is "ascii", "binary_little_endian" or "binary_big_endian".
    """
    if format not in _PLY_FORMATS:
        raise ValueError(f"unknown PLY format {format!r}; expected one of {sorted(_PLY_FORMATS)}")
    scale, units, _ = _unit_scale(units)
    points, normals, colors = _validate_write(points, normals, colors)
    # Rounded to float32 first so ascii and binary files hold the same values.
    points = (points / scale).astype(np.float32)
    normals = None if normals is None else normals.astype(np.float32)
    fields = [("x", "f4"), ("y", "f4"), ("z", "f4")]
    cols = [points[:, 0], points[:, 1], points[:, 2]]
    if normals is not None:
        fields += [("nx", "f4"), ("ny", "f4"), ("nz", "f4")]
        cols += [normals[:, 0], normals[:, 1], normals[:, 2]]
    if colors is not None:
        fields += [("red", "u1"), ("green", "u1"), ("blue", "u1")]
        cols += [colors[:, 0], colors[:, 1], colors[:, 2]]
    type_names = {"f4": "float", "u1": "uchar"}
    header = ["ply", f"format {format} 1.0", f"comment graspdens units={units}",
              f"element vertex {len(points)}"]
    header += [f"property {type_names[t]} {n}" for n, t in fields]
    header.append("end_header")
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        if format == "ascii":
            fmts = ["%.9g" if t == "f4" else "%d" for _, t in fields]
            np.savetxt(fh, np.column_stack(cols).astype(object), fmt=fmts, delimiter=" ")
        else:
            e = _PLY_FORMATS[format]
            rec = np.empty(len(points), dtype=[(n, e + t) for n, t in fields])
            for (n, _), c in zip(fields, cols):
                rec[n] = c
            fh.write(rec.tobytes())


# ----------------------------------------------------------------------------- PCD

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4",
              ("U", 8): "u8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8"}


def _parse_pcd_header(path: Path, raw: bytes) -> tuple[dict, int]:
    header, pos = {}, 0
    lineno = 0
    while True:
        nl = raw.find(b"\n", pos)
        if nl < 0:
            raise ValueError(f"{path}: PCD header has no DATA line")
        lineno += 1
        line = raw[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            break
        if lineno > 64:
            raise ValueError(f"{path}: not a PCD file (no DATA line in the first 64 header lines)")
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT"):
        if key not in header:
            raise ValueError(f"{path}: PCD header lacks the {key} line")
    fields = header["FIELDS"]
    n = len(fields)
    counts = header.get("COUNT", ["1"] * n)
    if not (len(header["SIZE"]) == len(header["TYPE"]) == len(counts) == n):
        raise ValueError(f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT have different lengths "
                         f"({n}, {len(header['SIZE'])}, {len(header['TYPE'])}, {len(counts)})")
    try:
        sizes = [int(s) for s in header["SIZE"]]
        counts = [int(c) for c in counts]
        width, height = int(header["WIDTH"][0]), int(header["HEIGHT"][0])
        points = int(header["POINTS"][0]) if "POINTS" in header else width * height
    except (ValueError, IndexError):
        raise ValueError(f"{path}: non-integer SIZE/COUNT/WIDTH/HEIGHT/POINTS in PCD header") from None
    codes = []
    for f, t, s in zip(fields, header["TYPE"], sizes):
        if (t, s) not in _PCD_TYPES:
            raise ValueError(f"{path}: field {f!r} has unsupported TYPE {t} SIZE {s}")
        codes.append(_PCD_TYPES[(t, s)])
    if points != width * height:
        raise ValueError(f"{path}: PCD POINTS={points} but WIDTH x HEIGHT = {width} x {height}")
    data = header["DATA"][0].lower() if header["DATA"] else ""
    if data not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"{path}: unsupported PCD DATA type {data!r}")
    return {"fields": fields, "codes": codes, "counts": counts, "points": points, "data": data}, pos


def read_pcd(path, *, units: str | None = None) -> PointCloud:
    """Read a PCD file (DATA ascii, binary or binary_compressed, PCD v0.5–0.7).

    Fields used: ``x y z`` (required), ``normal_x normal_y normal_z``, ``rgb``/``rgba``
    (PCL's packed 0xAARRGGBB colour, stored as F4 or U4). Padding fields ``_`` and all other
    fields are ignored. ``VIEWPOINT`` is ignored, as in PCL (points are already in the
    cloud's frame). Organised clouds (HEIGHT > 1) are flattened row by row, invalid pixels
    dropped.
    """
    p = _check_path(path)
    raw = p.read_bytes()
    hdr, pos = _parse_pcd_header(p, raw)
    fields, codes, counts, n = hdr["fields"], hdr["codes"], hdr["counts"], hdr["points"]
    col: dict[str, np.ndarray] = {}
    if hdr["data"] == "ascii":
        ncols = sum(counts)
        try:
            values = np.array(raw[pos:].decode("ascii", errors="replace").split(), dtype=np.float64)
        except ValueError as exc:
            raise ValueError(f"{p}: non-numeric value in PCD ascii data ({exc})") from None
        if values.size != n * ncols:
            raise ValueError(f"{p}: PCD ascii data has {values.size} values, expected "
                             f"{n} points x {ncols} columns")
        table = values.reshape(n, ncols)
        start = 0
        for f, code, c in zip(fields, codes, counts):
            if c == 1 and f != "_":
                v = table[:, start]
                if f in ("rgb", "rgba"):
                    # Packed colours are written as the float (F) or integer (U) of the 32 bits.
                    v = v.astype(np.float32).view(np.uint32) if code == "f4" else v.astype(np.uint32)
                col[f] = v
            start += c
    else:
        itemsize = [np.dtype(code).itemsize * c for code, c in zip(codes, counts)]
        point_size = sum(itemsize)
        if hdr["data"] == "binary":
            need = n * point_size
            if len(raw) - pos < need:
                raise ValueError(f"{p}: PCD binary data truncated: {need} bytes needed, "
                                 f"{len(raw) - pos} available")
            dtype = np.dtype({"names": [f"f{i}" for i in range(len(fields))],
                              "formats": [(("<" + code), (c,)) if c > 1 else "<" + code
                                          for code, c in zip(codes, counts)]})
            rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
            columns = [rec[f"f{i}"] for i in range(len(fields))]
        else:
            if len(raw) - pos < 8:
                raise ValueError(f"{p}: PCD binary_compressed data lacks its 8-byte size header")
            csize, usize = struct.unpack_from("<II", raw, pos)
            if usize != n * point_size:
                raise ValueError(f"{p}: PCD binary_compressed uncompressed size {usize} does not "
                                 f"match {n} points x {point_size} bytes")
            if len(raw) - pos - 8 < csize:
                raise ValueError(f"{p}: PCD binary_compressed data truncated: {csize} compressed "
                                 f"bytes declared, {len(raw) - pos - 8} available")
            try:
                data = lzf_decompress(raw[pos + 8:pos + 8 + csize], usize)
            except ValueError as exc:
                raise ValueError(f"{p}: corrupt binary_compressed data: {exc}") from None
            # Column-major ("struct of arrays"): each field's n values are contiguous.
            columns, off = [], 0
            for code, c, size in zip(codes, counts, itemsize):
                a = np.frombuffer(data, dtype="<" + code, count=n * c, offset=off)
                columns.append(a.reshape(n, c) if c > 1 else a)
                off += n * size
        for f, c, a in zip(fields, counts, columns):
            if c == 1 and f != "_":
                col[f] = a.view(np.uint32) if f in ("rgb", "rgba") else a
    missing = [c for c in "xyz" if c not in col]
    if missing:
        raise ValueError(f"{p}: PCD file lacks field(s) {missing}; has {fields}")
    xyz = np.stack([col["x"], col["y"], col["z"]], axis=1)
    normals = (np.stack([col["normal_x"], col["normal_y"], col["normal_z"]], axis=1)
               if all(k in col for k in ("normal_x", "normal_y", "normal_z")) else None)
    packed = col.get("rgb", col.get("rgba"))
    colors = _unpack_rgb(packed) if packed is not None else None
    return _finish(p, xyz, normals, colors, units)


def write_pcd(path, points, normals=None, colors=None, *, data: str = "binary",
              units: str = "m") -> None:
    """Write an unorganised PCD v0.7 file, DATA "ascii" or "binary".

    Fields: F4 ``x y z``, optional F4 ``normal_x normal_y normal_z``, optional ``rgb`` packed
    as PCL does (0x00RRGGBB bits stored as F4). ``units`` is the unit written (default m).
    """
    if data not in ("ascii", "binary"):
        raise ValueError(f"unsupported PCD DATA {data!r}; expected 'ascii' or 'binary'")
    scale, units, _ = _unit_scale(units)
    points, normals, colors = _validate_write(points, normals, colors)
    points = points / scale
    names, cols = ["x", "y", "z"], [points[:, 0], points[:, 1], points[:, 2]]
    if normals is not None:
        names += ["normal_x", "normal_y", "normal_z"]
        cols += [normals[:, 0], normals[:, 1], normals[:, 2]]
    n = len(points)
    rec = np.empty(n, dtype=[(f, "<f4") for f in names] + ([("rgb", "<u4")] if colors is not None else []))
    for f, c in zip(names, cols):
        rec[f] = c
    if colors is not None:
        names.append("rgb")
        rec["rgb"] = _pack_rgb(colors)
    k = len(names)
    header = (f"# .PCD v0.7 - Point Cloud Data file format (graspdens, units={units})\n"
              f"VERSION 0.7\nFIELDS {' '.join(names)}\nSIZE {' '.join(['4'] * k)}\n"
              f"TYPE {' '.join(['F'] * k)}\nCOUNT {' '.join(['1'] * k)}\n"
              f"WIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n")
    with open(path, "wb") as fh:
        fh.write(header.encode("ascii"))
        if data == "binary":
            fh.write(rec.tobytes())
        else:
            # rgb as the float of its bits, 9 significant digits: exact float32 round trip.
            table = np.column_stack([rec[f].view(np.float32) if f == "rgb" else rec[f] for f in names])
            np.savetxt(fh, table, fmt="%.9g", delimiter=" ")


# ----------------------------------------------------------------------------- XYZ / Nuklei

_XYZ_LAYOUTS = {"xyz": 3, "xyzn": 6, "xyzrgb": 6}


def _read_table(p: Path) -> np.ndarray:
    """Whitespace- or comma-separated numeric rows; '#' starts a comment."""
    rows, width = [], None
    with open(p, "r", encoding="ascii", errors="replace") as fh:
        for lineno, line in enumerate(fh, start=1):
            line = line.split("#", 1)[0].replace(",", " ").strip()
            if not line:
                continue
            tok = line.split()
            if width is None:
                width = len(tok)
            elif len(tok) != width:
                raise ValueError(f"{p}: line {lineno} has {len(tok)} columns, earlier lines {width}")
            rows.append(line)
    if not rows:
        raise ValueError(f"{p}: no data rows")
    try:
        return np.array(" ".join(rows).split(), dtype=np.float64).reshape(len(rows), width)
    except ValueError as exc:
        raise ValueError(f"{p}: non-numeric value ({exc})") from None


def read_xyz(path, *, units: str | None = None, layout: str | None = None) -> PointCloud:
    """Read a text cloud, one point per row: ``x y z`` [``nx ny nz`` | ``r g b``].

    ``layout`` is "xyz", "xyzn" or "xyzrgb"; by default it follows the extension
    (``.xyzn``, ``.xyzrgb``), else the column count: 3 → xyz, 6 → xyzn (as Open3D's
    ``.xyzn``; pass ``layout="xyzrgb"`` for colours, floats in [0, 1] or integers 0–255).
    """
    p = _check_path(path)
    table = _read_table(p)
    if layout is None:
        ext = p.suffix.lower().lstrip(".")
        layout = ext if ext in _XYZ_LAYOUTS else {3: "xyz", 6: "xyzn"}.get(table.shape[1])
        if layout is None:
            hint = " (7 columns: an SE(3) file? use read_nuklei_txt)" if table.shape[1] == 7 else ""
            raise ValueError(f"{p}: {table.shape[1]} columns per row; expected 3 (x y z) or "
                             f"6 (x y z nx ny nz){hint}")
    elif layout not in _XYZ_LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {sorted(_XYZ_LAYOUTS)}")
    if table.shape[1] != _XYZ_LAYOUTS[layout]:
        raise ValueError(f"{p}: layout {layout!r} needs {_XYZ_LAYOUTS[layout]} columns, "
                         f"file has {table.shape[1]}")
    normals = table[:, 3:6] if layout == "xyzn" else None
    colors = (_colors_from_columns({"r": table[:, 3], "g": table[:, 4], "b": table[:, 5]}, ("r", "g", "b"))
              if layout == "xyzrgb" else None)
    return _finish(p, table[:, :3], normals, colors, units)


def read_nuklei_txt(path, *, units: str = "mm") -> np.ndarray:
    """Read a Nuklei text file of particles, one per row, positions converted to metres.

    Column count selects the space: 3 → R³ ``x y z`` → ``(n, 3)``; 6 → R³×S²
    ``x y z nx ny nz`` → ``(n, 6)``; 7 → SE(3) ``x y z qw qx qy qz`` → ``(n, 7)``
    (scalar-first quaternions, as in SPEC §1). Directions and quaternions are normalised;
    a row whose norm is off by more than 1e-3 (not a unit quaternion written with limited
    precision) raises ``ValueError``. Non-finite rows raise too: particles carry no NaNs.
    Nuklei's unit is the millimetre, hence the default.
    """
    p = _check_path(path)
    scale, _, _ = _unit_scale(units)
    table = _read_table(p)
    if table.shape[1] not in (3, 6, 7):
        raise ValueError(f"{p}: {table.shape[1]} columns per row; Nuklei text files have 3 (R3), "
                         f"6 (R3xS2) or 7 (SE3: x y z qw qx qy qz)")
    bad = ~np.isfinite(table).all(axis=1)
    if bad.any():
        raise ValueError(f"{p}: row {int(np.flatnonzero(bad)[0]) + 1} has a non-finite value")
    out = table.copy()
    out[:, :3] *= scale
    if table.shape[1] > 3:
        rot = out[:, 3:]
        norm = np.linalg.norm(rot, axis=1)
        off = np.abs(norm - 1.0) > 1e-3
        if off.any():
            i = int(np.flatnonzero(off)[0])
            kind = "quaternion" if table.shape[1] == 7 else "direction"
            raise ValueError(f"{p}: row {i + 1}: {kind} has norm {norm[i]:.6g}, not 1")
        out[:, 3:] = rot / norm[:, None]
    return out


def read_segments(path, *, units: str = "m", return_colors: bool = False):
    """Read 3-D line segments, one per row ``x1 y1 z1 x2 y2 z2`` (whitespace or commas, ``#``
    comments), as a ``(k, 2, 3)`` array of end points in metres (``units`` of the file: "m",
    "cm" or "mm"). For edge models: :func:`graspdens.visual.segment_model`.

    Rows may add the colours of the edge's two sides, ``x1 y1 z1 x2 y2 z2 r1 g1 b1 r2 g2 b2``
    (12 columns; every row alike). Colours are floats in [0, 1], or integers 0–255: when any
    colour value exceeds 1 the whole column block is read as 0–255 and divided by 255 (so a
    0–255 file whose colours are all 0 or 1 would be read as 0–1 — write such files as floats).
    With ``return_colors=True`` the result is ``(segments, colors)``, ``colors`` ``(k, 6)``
    floats in [0, 1] or ``None`` for a 6-column file; otherwise colour columns are ignored.
    """
    p = _check_path(path)
    scale, _, _ = _unit_scale(units)
    table = _read_table(p)
    if table.shape[1] not in (6, 12):
        raise ValueError(f"{p}: {table.shape[1]} columns per row; a segment file has 6 (x1 y1 z1 x2 y2 z2) "
                         f"or 12 (x1 y1 z1 x2 y2 z2 r1 g1 b1 r2 g2 b2)")
    bad = ~np.isfinite(table).all(axis=1)
    if bad.any():
        raise ValueError(f"{p}: row {int(np.flatnonzero(bad)[0]) + 1} has a non-finite value")
    segments = (table[:, :6] * scale).reshape(-1, 2, 3)
    colors = None
    if table.shape[1] == 12:
        rgb = table[:, 6:]
        if rgb.min() < 0:
            row = int(np.flatnonzero((rgb < 0).any(axis=1))[0]) + 1
            raise ValueError(f"{p}: row {row} has a negative colour; colours are 0–1 floats or 0–255 integers")
        if rgb.max() > 1.0:
            if rgb.max() > 255.0:
                row = int(np.flatnonzero((rgb > 255).any(axis=1))[0]) + 1
                raise ValueError(f"{p}: row {row} has a colour above 255; colours are 0–1 floats or 0–255 integers")
            rgb = rgb / 255.0
        colors = np.ascontiguousarray(rgb)
    return (segments, colors) if return_colors else segments


# ----------------------------------------------------------------------------- dispatch, meshes

_READERS = {".ply": read_ply, ".pcd": read_pcd, ".xyz": read_xyz, ".xyzn": read_xyz,
            ".xyzrgb": read_xyz, ".txt": read_xyz, ".pts": read_xyz}


def read_point_cloud(path, *, units: str | None = None) -> PointCloud:
    """Read a point cloud, the format chosen by extension (.ply .pcd .xyz .xyzn .xyzrgb .txt .pts).

    ``units`` as in the module docstring; points come back in metres.
    """
    p = _check_path(path)
    reader = _READERS.get(p.suffix.lower())
    if reader is None:
        raise ValueError(f"{p}: unknown point-cloud extension {p.suffix!r}; expected one of "
                         f"{sorted(_READERS)}")
    return reader(p, units=units)


def read_mesh(path, *, units: str = "m"):
    """Load a triangle mesh with trimesh (OBJ, PLY, STL, OFF, GLB, ...), scaled to metres.

    Multi-part files (scenes) are concatenated into one mesh. Mesh files carry no unit
    either, but here ``units`` defaults to metres without a heuristic, since meshes are
    usually prepared by hand (pass ``units="mm"`` for e.g. the UWA models).
    Raises ``FileNotFoundError`` for a missing file and ``ValueError`` for a file that is
    not a non-empty triangle mesh.
    """
    import trimesh

    p = _check_path(path)
    scale, _, _ = _unit_scale(units)
    try:
        mesh = trimesh.load(p, force="mesh", process=False)
    except Exception as exc:  # noqa: BLE001 - trimesh raises many types for broken files
        raise ValueError(f"{p}: cannot be read as a mesh: {type(exc).__name__}: {exc}") from None
    if not isinstance(mesh, trimesh.Trimesh) or len(mesh.faces) == 0:
        raise ValueError(f"{p}: contains no triangles (a point cloud? use read_point_cloud)")
    if not np.isfinite(mesh.vertices).all():
        raise ValueError(f"{p}: mesh has non-finite vertex coordinates")
    if scale != 1.0:
        mesh.apply_scale(scale)
    return mesh
