"""Text formats, one record per row, whitespace- or comma-separated, ``#`` comments:
XYZ clouds (:func:`read_xyz`), Nuklei particle files (:func:`read_nuklei_txt`) and 3-D edge
segments (:func:`read_segments`).

Every data row must have the same number of columns (a ragged row is an error naming its
line, never re-flowed into other points).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._io_common import PointCloud, colors_from_columns, finish_cloud, read_regular_file, unit_scale

_XYZ_LAYOUTS = {"xyz": 3, "xyzn": 6, "xyzrgb": 6}


def _read_table(path) -> tuple[Path, np.ndarray]:
    """(path, float64 table) of whitespace- or comma-separated numeric rows; '#' starts a comment."""
    p, raw = read_regular_file(path)
    values, width, n_rows = [], None, 0
    for lineno, line in enumerate(raw.decode("ascii", errors="replace").split("\n"), start=1):
        tok = line.split("#", 1)[0].replace(",", " ").split()
        if not tok:
            continue
        if width is None:
            width = len(tok)
        elif len(tok) != width:
            raise ValueError(f"{p}: line {lineno} has {len(tok)} columns, earlier lines {width}")
        values += tok
        n_rows += 1
    if not n_rows:
        raise ValueError(f"{p}: no data rows")
    try:
        return p, np.array(values, dtype=np.float64).reshape(n_rows, width)
    except ValueError as exc:
        raise ValueError(f"{p}: non-numeric value ({exc})") from None


def read_xyz(path, *, units: str | None = None, layout: str | None = None) -> PointCloud:
    """Read a text cloud, one point per row: ``x y z`` [``nx ny nz`` | ``r g b``].

    ``layout`` is "xyz", "xyzn" or "xyzrgb"; by default it follows the extension
    (``.xyzn``, ``.xyzrgb``), else the column count: 3 → xyz, 6 → xyzn (as Open3D's
    ``.xyzn``; pass ``layout="xyzrgb"`` for colours, floats in [0, 1] or integers 0–255).
    """
    if layout is not None and layout not in _XYZ_LAYOUTS:
        raise ValueError(f"unknown layout {layout!r}; expected one of {sorted(_XYZ_LAYOUTS)}")
    p, table = _read_table(path)
    if layout is None:
        ext = p.suffix.lower().lstrip(".")
        layout = ext if ext in _XYZ_LAYOUTS else {3: "xyz", 6: "xyzn"}.get(table.shape[1])
        if layout is None:
            hint = " (7 columns: an SE(3) file? use read_nuklei_txt)" if table.shape[1] == 7 else ""
            raise ValueError(f"{p}: {table.shape[1]} columns per row; expected 3 (x y z) or "
                             f"6 (x y z nx ny nz){hint}")
    if table.shape[1] != _XYZ_LAYOUTS[layout]:
        raise ValueError(f"{p}: layout {layout!r} needs {_XYZ_LAYOUTS[layout]} columns, "
                         f"file has {table.shape[1]}")
    normals = table[:, 3:6] if layout == "xyzn" else None
    colors = (colors_from_columns({"r": table[:, 3], "g": table[:, 4], "b": table[:, 5]}, ("r", "g", "b"))
              if layout == "xyzrgb" else None)
    return finish_cloud(p, table[:, :3], normals, colors, units)


def read_nuklei_txt(path, *, units: str = "mm") -> np.ndarray:
    """Read a Nuklei text file of particles, one per row, positions converted to metres.

    Column count selects the space: 3 → R³ ``x y z`` → ``(n, 3)``; 6 → R³×S²
    ``x y z nx ny nz`` → ``(n, 6)``; 7 → SE(3) ``x y z qw qx qy qz`` → ``(n, 7)``
    (scalar-first quaternions, as in SPEC §1). Directions and quaternions are normalised;
    a row whose norm is off by more than 1e-3 (not a unit quaternion written with limited
    precision) raises ``ValueError``. Non-finite rows raise too: particles carry no NaNs.
    Nuklei's unit is the millimetre, hence the default.
    """
    scale, _, _ = unit_scale(units)
    p, table = _read_table(path)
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
        with np.errstate(over="ignore"):   # a norm of 1e300-sized values is inf: refused below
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
    scale, _, _ = unit_scale(units)
    p, table = _read_table(path)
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
