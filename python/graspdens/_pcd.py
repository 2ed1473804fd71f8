"""PCD point clouds (PCL's format, v0.5–0.7): :func:`read_pcd`, :func:`write_pcd`.

Header. Lines ``KEY values…``; blank lines and ``#`` comments (any number) are skipped; the
``DATA`` line ends the header. Keys other than PCL's ten are refused (so a file that is not a
PCD fails on its first line), and so is a key given twice. ``WIDTH``, ``HEIGHT`` and
``POINTS`` are non-negative integers with ``POINTS = WIDTH x HEIGHT``; field names are unique
(except ``_`` padding); the fields this reader uses (``x y z``, normals, ``rgb``/``rgba``)
must have ``COUNT 1`` and packed colours ``SIZE 4``.

Data. The declared point count is checked against the bytes present before anything is
allocated: ``binary`` must hold exactly ``POINTS x point size`` bytes; ``binary_compressed``
must declare exactly that uncompressed size, a compressed size within the file (slack after
the stream is allowed: PCL's writer leaves some), and no more output than LZF can encode from
it; ``ascii`` must hold one row per point, each with one
value per field element.
"""

from __future__ import annotations

import re
import struct
from pathlib import Path

import numpy as np

from ._io_common import (PointCloud, finish_cloud, nonblank_lines, parse_ascii_rows,
                         read_regular_file, unit_scale, validate_write)
from ._lzf import MAX_EXPANSION, lzf_decompress, lzf_max_output

_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4",
              ("U", 8): "u8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8"}
_PCD_KEYS = ("VERSION", "FIELDS", "SIZE", "TYPE", "COUNT", "WIDTH", "HEIGHT", "VIEWPOINT",
             "POINTS", "DATA")
_USED_FIELDS = ("x", "y", "z", "normal_x", "normal_y", "normal_z", "rgb", "rgba")
_COUNT = re.compile(r"[0-9]+")


def _header_lines(path: Path, raw: bytes) -> tuple[dict[str, list[str]], int]:
    header, pos, lineno = {}, 0, 0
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
        key = key.upper()
        if key not in _PCD_KEYS:
            raise ValueError(f"{path}: line {lineno}: {key[:40]!r} is not a PCD header keyword "
                             f"(not a PCD file?); expected one of {' '.join(_PCD_KEYS)}")
        if key in header:
            raise ValueError(f"{path}: line {lineno}: PCD header gives {key} twice")
        header[key] = vals
        if key == "DATA":
            return header, pos


def _count(path: Path, key: str, vals: list[str]) -> int:
    if len(vals) != 1 or not _COUNT.fullmatch(vals[0]):
        raise ValueError(f"{path}: PCD {key} must be one integer >= 0, got {' '.join(vals)!r}")
    return int(vals[0])


def _parse_pcd_header(path: Path, raw: bytes) -> tuple[dict, int]:
    header, pos = _header_lines(path, raw)
    for key in ("FIELDS", "SIZE", "TYPE", "WIDTH", "HEIGHT"):
        if key not in header:
            raise ValueError(f"{path}: PCD header lacks the {key} line")
    fields = header["FIELDS"]
    n = len(fields)
    if n == 0:
        raise ValueError(f"{path}: PCD FIELDS line names no field")
    counts = header.get("COUNT", ["1"] * n)
    if not (len(header["SIZE"]) == len(header["TYPE"]) == len(counts) == n):
        raise ValueError(f"{path}: PCD header FIELDS/SIZE/TYPE/COUNT have different lengths "
                         f"({n}, {len(header['SIZE'])}, {len(header['TYPE'])}, {len(counts)})")
    named = [f for f in fields if f != "_"]
    if len(set(named)) != len(named):
        dup = next(f for f in named if named.count(f) > 1)
        raise ValueError(f"{path}: PCD FIELDS names {dup!r} twice: {' '.join(fields)}")
    if not all(_COUNT.fullmatch(v) for v in header["SIZE"] + counts):
        raise ValueError(f"{path}: non-integer SIZE/COUNT in PCD header")
    sizes, counts = [int(s) for s in header["SIZE"]], [int(c) for c in counts]
    width = _count(path, "WIDTH", header["WIDTH"])
    height = _count(path, "HEIGHT", header["HEIGHT"])
    points = _count(path, "POINTS", header["POINTS"]) if "POINTS" in header else width * height
    codes = []
    for f, t, s, c in zip(fields, header["TYPE"], sizes, counts):
        if (t.upper(), s) not in _PCD_TYPES:
            raise ValueError(f"{path}: field {f!r} has unsupported TYPE {t} SIZE {s}")
        if c < 1:
            raise ValueError(f"{path}: field {f!r} has COUNT {c}; counts are >= 1")
        if f in _USED_FIELDS and c != 1:
            raise ValueError(f"{path}: field {f!r} has COUNT {c}; it must have COUNT 1")
        if f in ("rgb", "rgba") and s != 4:
            raise ValueError(f"{path}: field {f!r} has SIZE {s}; packed colours (0xAARRGGBB) "
                             f"have SIZE 4")
        codes.append(_PCD_TYPES[(t.upper(), s)])
    if points != width * height:
        raise ValueError(f"{path}: PCD POINTS={points} but WIDTH x HEIGHT = {width} x {height}")
    if "VIEWPOINT" in header and len(header["VIEWPOINT"]) != 7:
        raise ValueError(f"{path}: PCD VIEWPOINT has {len(header['VIEWPOINT'])} values, expected 7 "
                         f"(tx ty tz qw qx qy qz)")
    data = header["DATA"][0].lower() if len(header["DATA"]) == 1 else " ".join(header["DATA"])
    if data not in ("ascii", "binary", "binary_compressed"):
        raise ValueError(f"{path}: unsupported PCD DATA type {data!r}; expected ascii, binary or "
                         f"binary_compressed")
    return {"fields": fields, "codes": codes, "counts": counts, "points": points, "data": data}, pos


def _ascii_columns(p: Path, raw: bytes, pos: int, hdr: dict) -> list[np.ndarray]:
    fields, codes, counts, n = hdr["fields"], hdr["codes"], hdr["counts"], hdr["points"]
    rows = nonblank_lines(raw[pos:].decode("ascii", errors="replace"), raw[:pos].count(b"\n") + 1)
    if len(rows) != n:
        raise ValueError(f"{p}: PCD ascii data has {len(rows)} rows, expected {n} points")
    dtypes = [np.dtype(code) for code, c in zip(codes, counts) for _ in range(c)]
    flat = parse_ascii_rows(p, rows, dtypes, "PCD ascii")
    columns, start = [], 0
    for f, code, c in zip(fields, codes, counts):
        v = flat[start] if c == 1 else np.stack(flat[start:start + c], axis=1)
        if f in ("rgb", "rgba"):
            # Packed colours are written as the float (F) or integer (U/I) of the 32 bits.
            v = v.astype(np.float32).view(np.uint32) if code == "f4" else v.astype(np.int64).astype(np.uint32)
        columns.append(v)
        start += c
    return columns


def _binary_columns(p: Path, raw: bytes, pos: int, hdr: dict) -> list[np.ndarray]:
    fields, codes, counts, n = hdr["fields"], hdr["codes"], hdr["counts"], hdr["points"]
    itemsize = [np.dtype(code).itemsize * c for code, c in zip(codes, counts)]
    point_size = sum(itemsize)
    avail = len(raw) - pos
    if hdr["data"] == "binary":
        need = n * point_size
        if avail != need:
            raise ValueError(f"{p}: PCD binary data of {n} points x {point_size} bytes need "
                             f"{need} bytes, the file has {avail}"
                             + (" (truncated)" if avail < need else " (trailing bytes)"))
        dtype = np.dtype({"names": [f"f{i}" for i in range(len(fields))],
                          "formats": [(("<" + code), (c,)) if c > 1 else "<" + code
                                      for code, c in zip(codes, counts)]})
        rec = np.frombuffer(raw, dtype=dtype, count=n, offset=pos)
        return [rec[f"f{i}"] for i in range(len(fields))]
    if avail < 8:
        raise ValueError(f"{p}: PCD binary_compressed data lacks its 8-byte size header")
    csize, usize = struct.unpack_from("<II", raw, pos)
    if usize != n * point_size:
        raise ValueError(f"{p}: PCD binary_compressed uncompressed size {usize} does not "
                         f"match {n} points x {point_size} bytes")
    # Bytes after the stream are allowed: PCL's writer leaves slack after it (its Kinect
    # frames carry a few KiB), and the stream's own size says where it ends.
    if avail - 8 < csize:
        raise ValueError(f"{p}: PCD binary_compressed data truncated: {csize} compressed bytes "
                         f"declared, {avail - 8} available")
    if usize > lzf_max_output(csize):
        raise ValueError(f"{p}: PCD binary_compressed data claim {usize} bytes from {csize} "
                         f"compressed bytes; LZF expands {MAX_EXPANSION}x at most (corrupt header)")
    try:
        data = lzf_decompress(memoryview(raw)[pos + 8:pos + 8 + csize], usize)
    except ValueError as exc:
        raise ValueError(f"{p}: corrupt binary_compressed data: {exc}") from None
    # Column-major ("struct of arrays"): each field's n values are contiguous.
    columns, off = [], 0
    for code, c, size in zip(codes, counts, itemsize):
        a = np.frombuffer(data, dtype="<" + code, count=n * c, offset=off)
        columns.append(a.reshape(n, c) if c > 1 else a)
        off += n * size
    return columns


def read_pcd(path, *, units: str | None = None) -> PointCloud:
    """Read a PCD file (DATA ascii, binary or binary_compressed, PCD v0.5–0.7).

    Fields used: ``x y z`` (required), ``normal_x normal_y normal_z``, ``rgb``/``rgba``
    (PCL's packed 0xAARRGGBB colour, stored as F4, U4 or I4). Padding fields ``_`` and all
    other fields are ignored. ``VIEWPOINT`` is ignored, as in PCL (points are already in the
    cloud's frame). Organised clouds (HEIGHT > 1) are flattened row by row, invalid pixels
    dropped.
    """
    p, raw = read_regular_file(path)
    hdr, pos = _parse_pcd_header(p, raw)
    if hdr["data"] == "ascii":
        columns = _ascii_columns(p, raw, pos, hdr)
    else:
        columns = _binary_columns(p, raw, pos, hdr)
    col: dict[str, np.ndarray] = {}
    for f, a in zip(hdr["fields"], columns):
        if f in ("rgb", "rgba"):
            col[f] = a.view(np.uint32)   # SIZE 4 (checked): the bits of F4/U4/I4
        elif f in _USED_FIELDS:
            col[f] = a
    missing = [c for c in "xyz" if c not in col]
    if missing:
        raise ValueError(f"{p}: PCD file lacks field(s) {missing}; has {hdr['fields']}")
    xyz = np.stack([col["x"], col["y"], col["z"]], axis=1)
    normals = (np.stack([col["normal_x"], col["normal_y"], col["normal_z"]], axis=1)
               if all(k in col for k in ("normal_x", "normal_y", "normal_z")) else None)
    packed = col.get("rgb", col.get("rgba"))
    colors = _unpack_rgb(packed) if packed is not None else None
    return finish_cloud(p, xyz, normals, colors, units)


def _unpack_rgb(packed: np.ndarray) -> np.ndarray:
    """PCL packs colour as uint32 0xAARRGGBB (stored under a float32 type for ``rgb``)."""
    v = packed.astype(np.uint32, copy=False)
    return np.stack([(v >> 16) & 255, (v >> 8) & 255, v & 255], axis=1).astype(np.uint8)


def _pack_rgb(colors: np.ndarray) -> np.ndarray:
    c = colors.astype(np.uint32)
    return (c[:, 0] << 16) | (c[:, 1] << 8) | c[:, 2]


def write_pcd(path, points, normals=None, colors=None, *, data: str = "binary",
              units: str = "m") -> None:
    """Write an unorganised PCD v0.7 file, DATA "ascii" or "binary".

    Fields: F4 ``x y z``, optional F4 ``normal_x normal_y normal_z``, optional ``rgb`` packed
    as PCL does (0x00RRGGBB bits stored as F4). ``units`` is the unit written (default m).
    Points and normals must be real arrays: complex input raises ``TypeError``.
    """
    if data not in ("ascii", "binary"):
        raise ValueError(f"unsupported PCD DATA {data!r}; expected 'ascii' or 'binary'")
    scale, units, _ = unit_scale(units)
    points, normals, colors = validate_write(points, normals, colors)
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
