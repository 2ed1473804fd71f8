"""PLY point clouds: :func:`read_ply`, :func:`write_ply`, and the structural check
:func:`ply_layout` that :func:`graspdens.io.read_mesh` runs before handing a PLY to trimesh.

The header is parsed line by line; ``end_header`` ends it only as a whole line (a comment
containing the word, or a property named ``end_header_flag``, is just a line). Every element
the header declares must be present in full: binary data are walked element by element (list
elements vectorised when all lists have the same length, the usual triangle mesh) and must end
exactly at the end of the file; ASCII data must hold one non-blank line per element instance,
and each vertex line exactly one value per property.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._io_common import (PointCloud, colors_from_columns, finish_cloud, nonblank_lines,
                         parse_ascii_rows, read_regular_file, unit_scale, validate_write)

_PLY_TYPES = {
    "char": "i1", "int8": "i1", "uchar": "u1", "uint8": "u1",
    "short": "i2", "int16": "i2", "ushort": "u2", "uint16": "u2",
    "int": "i4", "int32": "i4", "uint": "u4", "uint32": "u4",
    "float": "f4", "float32": "f4", "double": "f8", "float64": "f8",
}
PLY_FORMATS = {"ascii": None, "binary_little_endian": "<", "binary_big_endian": ">"}


@dataclass
class PlyElement:
    name: str
    count: int
    # (name, dtype code) for scalars; (name, count code, item code) for lists
    props: list = field(default_factory=list)

    @property
    def has_lists(self) -> bool:
        return any(len(prop) == 3 for prop in self.props)


@dataclass
class PlyLayout:
    """What a PLY file holds: format, elements, and where each element's data start.

    ``offsets[k]`` is the byte offset (binary) or the index of the first non-blank data line
    (ASCII) of element ``k``; ``polygon_sizes[name]`` the per-instance list lengths of the
    first list property of element ``name`` (used to count the triangles of faces).
    """
    fmt: str
    elements: list[PlyElement]
    body: int
    offsets: list[int]
    polygon_sizes: dict[str, np.ndarray]
    lines: list[tuple[int, str]] | None = None   # ASCII: (line number, text) of data lines


def _parse_header(path: Path, raw: bytes) -> tuple[str, list[PlyElement], int]:
    if not (raw.startswith(b"ply\n") or raw.startswith(b"ply\r\n")):
        raise ValueError(f"{path}: not a PLY file (does not start with a 'ply' line)")
    fmt, elements, pos, lineno = None, [], raw.index(b"\n") + 1, 1
    names_seen: set[str] = set()
    while True:
        nl = raw.find(b"\n", pos)
        if nl < 0:
            raise ValueError(f"{path}: PLY header has no 'end_header' line")
        lineno += 1
        line = raw[pos:nl].decode("ascii", errors="replace").strip()
        pos = nl + 1
        tok = line.split()
        if tok == ["end_header"]:
            break
        if not tok or tok[0] in ("comment", "obj_info"):
            continue
        if tok[0] == "format":
            if fmt is not None:
                raise ValueError(f"{path}: line {lineno}: second 'format' line")
            if len(tok) != 3 or tok[1] not in PLY_FORMATS:
                raise ValueError(f"{path}: line {lineno}: bad PLY format line {line!r}; expected "
                                 f"'format <{' | '.join(PLY_FORMATS)}> 1.0'")
            fmt = tok[1]
        elif tok[0] == "element":
            if len(tok) != 3 or not (tok[2].isascii() and tok[2].isdigit()):
                raise ValueError(f"{path}: line {lineno}: bad element line {line!r}; expected "
                                 f"'element <name> <count >= 0>'")
            if tok[1] in names_seen:
                raise ValueError(f"{path}: line {lineno}: element {tok[1]!r} declared twice")
            names_seen.add(tok[1])
            elements.append(PlyElement(tok[1], int(tok[2])))
        elif tok[0] == "property":
            if not elements:
                raise ValueError(f"{path}: line {lineno}: property before any element")
            if len(tok) == 5 and tok[1] == "list":
                if tok[2] not in _PLY_TYPES or tok[3] not in _PLY_TYPES:
                    raise ValueError(f"{path}: line {lineno}: unknown list type in {line!r}")
                if _PLY_TYPES[tok[2]][0] == "f":
                    raise ValueError(f"{path}: line {lineno}: a list count must have an integer type, "
                                     f"got {tok[2]!r}")
                elements[-1].props.append((tok[4], _PLY_TYPES[tok[2]], _PLY_TYPES[tok[3]]))
            elif len(tok) == 3 and tok[1] in _PLY_TYPES:
                elements[-1].props.append((tok[2], _PLY_TYPES[tok[1]]))
            else:
                raise ValueError(f"{path}: line {lineno}: bad property line {line!r}")
            names = [prop[0] for prop in elements[-1].props]
            if len(set(names)) != len(names):
                raise ValueError(f"{path}: line {lineno}: duplicate property {names[-1]!r} in "
                                 f"element {elements[-1].name!r}")
        else:
            raise ValueError(f"{path}: line {lineno}: unknown PLY header keyword {tok[0]!r}")
    if fmt is None:
        raise ValueError(f"{path}: PLY header has no 'format' line")
    for el in elements:
        if not el.props and el.count:
            raise ValueError(f"{path}: PLY element {el.name!r} declares {el.count} instances "
                             f"but no properties")
    return fmt, elements, pos


def _scalar_size(el: PlyElement) -> int:
    return sum(np.dtype(prop[1]).itemsize for prop in el.props if len(prop) == 2)


def _walk_list_element(path: Path, el: PlyElement, raw: bytes, pos: int, endian: str) -> tuple[int, np.ndarray]:
    """(position after element ``el``, list lengths of its first list) in binary data.

    Fast path: every instance's lists as long as the first instance's, checked on one
    structured view. Otherwise one instance at a time, each at least one byte long, so the
    walk ends within the file.
    """
    avail = len(raw) - pos
    min_size = sum(np.dtype(prop[1]).itemsize for prop in el.props)  # all lists empty
    if el.count * min_size > avail:
        raise ValueError(f"{path}: PLY data truncated: element {el.name!r} declares {el.count} "
                         f"instances of at least {min_size} bytes, {avail} bytes left")
    if el.count == 0:
        return pos, np.zeros(0, dtype=np.int64)
    # Read the first instance's list lengths to guess a uniform layout.
    fields, p, first_len = [], pos, None
    for k, prop in enumerate(el.props):
        if len(prop) == 2:
            fields.append((f"s{k}", endian + prop[1]))
            p += np.dtype(prop[1]).itemsize
            continue
        csize = np.dtype(prop[1]).itemsize
        if p + csize > len(raw):
            raise ValueError(f"{path}: PLY data truncated inside element {el.name!r}")
        n = int(np.frombuffer(raw, dtype=endian + prop[1], count=1, offset=p)[0])
        if n < 0:
            raise ValueError(f"{path}: PLY element {el.name!r}: negative list length {n}")
        first_len = n if first_len is None else first_len
        fields.append((f"c{k}", endian + prop[1]))
        if n:
            fields.append((f"v{k}", endian + prop[2], (n,)))
        p += csize + n * np.dtype(prop[2]).itemsize
    dtype = np.dtype(fields)
    if el.count * dtype.itemsize <= avail:
        rec = np.frombuffer(raw, dtype=dtype, count=el.count, offset=pos)
        uniform = all((rec[f"c{k}"] == (dtype[f"v{k}"].shape[0] if f"v{k}" in dtype.names else 0)).all()
                      for k, prop in enumerate(el.props) if len(prop) == 3)
        if uniform:
            return pos + el.count * dtype.itemsize, np.full(el.count, first_len, dtype=np.int64)
    lengths = np.empty(el.count, dtype=np.int64)
    for i in range(el.count):
        first = None
        for prop in el.props:
            if len(prop) == 2:
                pos += np.dtype(prop[1]).itemsize
                continue
            csize = np.dtype(prop[1]).itemsize
            if pos + csize > len(raw):
                raise ValueError(f"{path}: PLY data truncated in instance {i} of element {el.name!r}")
            n = int(np.frombuffer(raw, dtype=endian + prop[1], count=1, offset=pos)[0])
            if n < 0:
                raise ValueError(f"{path}: PLY element {el.name!r}, instance {i}: negative list length {n}")
            first = n if first is None else first
            pos += csize + n * np.dtype(prop[2]).itemsize
        lengths[i] = first
        if pos > len(raw):
            raise ValueError(f"{path}: PLY data truncated in instance {i} of element {el.name!r}")
    return pos, lengths


def _ascii_list_lengths(path: Path, el: PlyElement, chunk: list[tuple[int, str]]) -> np.ndarray:
    """Per-line length of the first list of ``el``; with a single list, each line's value
    count is checked too (leading scalars + count + items + trailing scalars)."""
    lead = next(k for k, prop in enumerate(el.props) if len(prop) == 3)
    single = sum(len(prop) == 3 for prop in el.props) == 1
    lengths = np.empty(len(chunk), dtype=np.int64)
    for i, (lineno, text) in enumerate(chunk):
        tok = text.split()
        try:
            n = int(tok[lead])
        except (ValueError, IndexError):
            raise ValueError(f"{path}: line {lineno}: PLY {el.name!r} line lacks an integer list "
                             f"length in value {lead + 1}") from None
        if n < 0 or (single and len(tok) != len(el.props) + n):
            raise ValueError(f"{path}: line {lineno}: PLY {el.name!r} line has {len(tok)} values, "
                             f"its list length {n} requires {len(el.props) + n}")
        lengths[i] = n
    return lengths


def ply_layout(path: Path, raw: bytes, required: tuple[str, ...] = ()) -> PlyLayout:
    """Parse the header and check that the data hold exactly what it declares.

    ``required`` element names are checked right after the header (the clearer error)."""
    fmt, elements, body = _parse_header(path, raw)
    names = [el.name for el in elements]
    missing = [name for name in required if name not in names]
    if missing:
        raise ValueError(f"{path}: PLY file has no {' or '.join(map(repr, missing))} element "
                         f"(elements: {names})")
    offsets, sizes = [], {}
    if fmt == "ascii":
        lines = nonblank_lines(raw[body:].decode("ascii", errors="replace"),
                               raw[:body].count(b"\n") + 1)
        total = sum(el.count for el in elements)
        if len(lines) != total:
            raise ValueError(f"{path}: PLY ascii data has {len(lines)} non-blank lines, the header "
                             f"declares {total} element instances ("
                             + ", ".join(f"{e.count} {e.name}" for e in elements) + "): "
                             + ("truncated" if len(lines) < total else "surplus lines"))
        start = 0
        for el in elements:
            offsets.append(start)
            if el.has_lists:
                sizes[el.name] = _ascii_list_lengths(path, el, lines[start:start + el.count])
            start += el.count
        return PlyLayout(fmt, elements, body, offsets, sizes, lines)
    endian, pos = PLY_FORMATS[fmt], body
    for el in elements:
        offsets.append(pos)
        if el.has_lists:
            pos, sizes[el.name] = _walk_list_element(path, el, raw, pos, endian)
        else:
            need = el.count * _scalar_size(el)
            if pos + need > len(raw):
                raise ValueError(f"{path}: PLY data truncated: element {el.name!r} needs {need} bytes "
                                 f"({el.count} x {_scalar_size(el)}), {len(raw) - pos} available")
            pos += need
    if pos != len(raw):
        raise ValueError(f"{path}: PLY binary data end at byte {pos} but the file has {len(raw)} "
                         f"bytes: the header does not describe the data")
    return PlyLayout(fmt, elements, body, offsets, sizes)


_TYPE_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int",
               "u4": "uint", "f4": "float", "f8": "double"}


def canonical_header(layout: PlyLayout) -> bytes:
    """The header rewritten without comments, ``\\n`` line ends, the spec's type names: what
    any PLY loader parses alike (trimesh, e.g., trips on CRLF lines and bare comments)."""
    lines = ["ply", f"format {layout.fmt} 1.0"]
    for el in layout.elements:
        lines.append(f"element {el.name} {el.count}")
        for prop in el.props:
            if len(prop) == 2:
                lines.append(f"property {_TYPE_NAMES[prop[1]]} {prop[0]}")
            else:
                lines.append(f"property list {_TYPE_NAMES[prop[1]]} {_TYPE_NAMES[prop[2]]} {prop[0]}")
    return ("\n".join(lines) + "\nend_header\n").encode("ascii")


def _vertex_columns(path: Path, raw: bytes, layout: PlyLayout) -> tuple[dict[str, np.ndarray], list[str]]:
    vertex = next((e for e in layout.elements if e.name == "vertex"), None)
    if vertex is None:
        raise ValueError(f"{path}: PLY file has no 'vertex' element")
    if vertex.has_lists:
        raise ValueError(f"{path}: list properties in the 'vertex' element are not supported")
    names = [prop[0] for prop in vertex.props]
    offset = layout.offsets[layout.elements.index(vertex)]
    if layout.fmt == "ascii":
        rows = layout.lines[offset:offset + vertex.count]
        values = parse_ascii_rows(path, rows, [np.dtype(p[1]) for p in vertex.props], "PLY vertex")
        cols = dict(zip(names, values))
    else:
        endian = PLY_FORMATS[layout.fmt]
        dtype = np.dtype([(n, endian + code) for n, code in vertex.props])
        rec = np.frombuffer(raw, dtype=dtype, count=vertex.count, offset=offset)
        cols = {n: rec[n].astype(rec[n].dtype.newbyteorder("=")) for n in names}
    return cols, names


def read_ply(path, *, units: str | None = None) -> PointCloud:
    """Read the ``vertex`` element of a PLY file (ascii, binary little or big endian).

    Properties used: ``x y z`` (required), ``nx ny nz`` or ``normal_x normal_y normal_z``,
    ``red green blue`` (or ``r g b`` / ``diffuse_red ...``). Faces and other elements are
    checked for completeness but otherwise ignored: use :func:`read_mesh` for a mesh.
    """
    p, raw = read_regular_file(path)
    layout = ply_layout(p, raw, required=("vertex",))
    cols, names = _vertex_columns(p, raw, layout)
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
        colors = colors_from_columns(cols, cn)
        if colors is not None:
            break
    return finish_cloud(p, xyz, normals, colors, units)


def write_ply(path, points, normals=None, colors=None, *, format: str = "binary_little_endian",
              units: str = "m") -> None:
    """Write a PLY point cloud: float32 ``x y z``, optional ``nx ny nz``, uchar ``red green blue``.

    ``points`` are metres; ``units`` is the unit written to the file (default metres).
    ``format`` is "ascii", "binary_little_endian" or "binary_big_endian". Points and normals
    must be real (integer or float) arrays: complex input raises ``TypeError``.
    """
    if format not in PLY_FORMATS:
        raise ValueError(f"unknown PLY format {format!r}; expected one of {sorted(PLY_FORMATS)}")
    scale, units, _ = unit_scale(units)
    points, normals, colors = validate_write(points, normals, colors)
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
            e = PLY_FORMATS[format]
            rec = np.empty(len(points), dtype=[(n, e + t) for n, t in fields])
            for (n, _), c in zip(fields, cols):
                rec[n] = c
            fh.write(rec.tobytes())
