"""What every reader and writer of :mod:`graspdens.io` shares: the :class:`PointCloud` result,
units, safe file access, the ASCII table parser and write-side validation.

Safe file access (:func:`read_regular_file`): the path is ``stat``-ed before it is opened and
anything but a regular file (a FIFO, which would block, a device such as ``/dev/zero``, which
never ends, a socket) is refused; it is then opened non-blocking, checked again with
``fstat`` (closing the race with a swap between the two calls) and read for at most the size
``fstat`` reports. No reader ever reads more than the file's size, so what it allocates is
bounded by the file and by the counts its header declares, which are checked against the
bytes present before anything is allocated.
"""

from __future__ import annotations

import os
import re
import stat
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np

#: Metres per unit for the ``units=`` argument.
UNIT_SCALE = {"m": 1.0, "cm": 0.01, "mm": 0.001}

#: With ``units=None`` a cloud whose bounding-box diagonal exceeds this many metres triggers
#: a :class:`UnitsWarning` (it is most likely in millimetres).
SUSPICIOUS_DIAGONAL_M = 10.0


class UnitsWarning(UserWarning):
    """A file's units were assumed and the data make the assumption doubtful."""


UnitsWarning.__module__ = "graspdens.io"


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


PointCloud.__module__ = "graspdens.io"


# ----------------------------------------------------------------------------- paths, files

_FILE_KINDS = ((stat.S_ISFIFO, "a FIFO (named pipe)"), (stat.S_ISCHR, "a character device"),
               (stat.S_ISBLK, "a block device"), (stat.S_ISSOCK, "a socket"))


def _refuse_non_regular(p: Path, mode: int) -> None:
    if stat.S_ISDIR(mode):
        raise IsADirectoryError(f"is a directory, not a file: {p}")
    if not stat.S_ISREG(mode):
        kind = next((name for test, name in _FILE_KINDS if test(mode)), "not a regular file")
        raise ValueError(f"{p}: is {kind}; graspdens reads regular files only")


def check_path(path) -> Path:
    """``path`` as a :class:`Path` to an existing regular file.

    Raises ``TypeError`` (not a str/PathLike), ``FileNotFoundError`` (missing, or a parent is
    not a directory), ``IsADirectoryError`` and ``ValueError`` (a FIFO, device or socket).
    """
    if not isinstance(path, (str, os.PathLike)):
        raise TypeError(f"path must be a str or os.PathLike, got {type(path).__name__}")
    p = Path(path)
    try:
        st = os.stat(p)
    except (FileNotFoundError, NotADirectoryError):
        raise FileNotFoundError(f"no such file: {p}") from None
    _refuse_non_regular(p, st.st_mode)
    return p


def read_regular_file(path) -> tuple[Path, bytes]:
    """(path, contents) of a regular file, reading at most the size it has when opened."""
    p = check_path(path)
    flags = os.O_RDONLY | getattr(os, "O_NONBLOCK", 0) | getattr(os, "O_BINARY", 0)
    try:
        fd = os.open(p, flags)
    except FileNotFoundError:
        raise FileNotFoundError(f"no such file: {p}") from None
    with os.fdopen(fd, "rb", buffering=0) as fh:
        st = os.fstat(fd)
        _refuse_non_regular(p, st.st_mode)   # swapped for a FIFO since the stat above?
        chunks, left = [], st.st_size
        while left > 0:                      # a raw read may return less than asked
            chunk = fh.read(left)
            if not chunk:
                break                        # shrank meanwhile: the format checks catch it
            chunks.append(chunk)
            left -= len(chunk)
    return p, b"".join(chunks)


def unit_scale(units: str | None) -> tuple[float, str, bool]:
    """(metres per unit, unit name, assumed?) for a ``units=`` argument; None means metres."""
    if units is None:
        return 1.0, "m", True
    if not isinstance(units, str):
        raise TypeError(f"units must be a str ('m', 'cm' or 'mm') or None, got {type(units).__name__}")
    if units not in UNIT_SCALE:
        raise ValueError(f"unknown units {units!r}; expected one of {sorted(UNIT_SCALE)}")
    return UNIT_SCALE[units], units, False


# ----------------------------------------------------------------------------- results

def finish_cloud(path: Path, xyz: np.ndarray, normals, colors, units: str | None) -> PointCloud:
    """Drop invalid points, normalise normals, scale to metres, check the unit assumption.

    Works in place on one float64 copy of the points (no copy per step: a Kinect-sized
    organised cloud is tens of MB per copy)."""
    xyz = np.array(xyz, dtype=np.float64, order="C").reshape(-1, 3)
    keep = np.isfinite(xyz).all(axis=1)
    if normals is not None:
        normals = np.array(normals, dtype=np.float64, order="C").reshape(-1, 3)
        with np.errstate(over="ignore", invalid="ignore"):
            norm = np.linalg.norm(normals, axis=1)
        keep &= np.isfinite(norm) & (norm > 0)
    dropped = int(keep.size - np.count_nonzero(keep))
    if dropped:
        xyz = xyz[keep]
        if normals is not None:
            normals, norm = normals[keep], norm[keep]
        if colors is not None:
            colors = colors[keep]
    if normals is not None:
        normals /= norm[:, None]
    if colors is not None:
        colors = np.ascontiguousarray(colors, dtype=np.uint8)
    scale, name, assumed = unit_scale(units)
    if scale != 1.0:
        xyz *= scale
    if assumed and len(xyz):
        with np.errstate(over="ignore", invalid="ignore"):
            diag = float(np.linalg.norm(xyz.max(axis=0) - xyz.min(axis=0)))
        if diag > SUSPICIOUS_DIAGONAL_M:
            warnings.warn(
                f"{path}: no units given, assumed metres, but the cloud spans {diag:.4g} m; "
                f"if the file is in millimetres pass units='mm' (or units='m' to silence this)",
                UnitsWarning, stacklevel=3)
    return PointCloud(xyz, normals, colors, dropped, name, assumed)


def colors_from_columns(cols: dict[str, np.ndarray], names: tuple[str, str, str]) -> np.ndarray | None:
    """RGB uint8 from three columns: integers as they are, floats in [0, 1] scaled by 255."""
    if not all(n in cols for n in names):
        return None
    rgb = np.stack([cols[n] for n in names], axis=1)
    if np.issubdtype(rgb.dtype, np.floating):
        finite = rgb[np.isfinite(rgb)]
        if finite.size and finite.max() <= 1.0:
            rgb = rgb * 255.0
        rgb = np.nan_to_num(np.rint(rgb), nan=0.0, posinf=255.0, neginf=0.0)
    return np.clip(rgb, 0, 255).astype(np.uint8)


# ----------------------------------------------------------------------------- ASCII tables

_INTEGER_COLUMN = re.compile(r"[+-]?[0-9]+(?: [+-]?[0-9]+)*")


def parse_ascii_rows(path: Path, rows: list[tuple[int, str]], dtypes: list[np.dtype],
                     what: str) -> list[np.ndarray]:
    """Columns of an ASCII table whose every row must hold exactly ``len(dtypes)`` values.

    ``rows`` are ``(line number, text)``. Float columns parse as float64 (``nan``/``inf``
    allowed: such points are dropped later). Integer columns must be integer literals within
    their type's range (``2.7``, ``nan`` or ``1e30`` for an ``int`` is an error, not a
    truncation) and come back as int64 (uint64 for ``u8``).
    """
    k = len(dtypes)
    split = [text.split() for _, text in rows]
    for (lineno, _), tok in zip(rows, split):
        if len(tok) != k:
            raise ValueError(f"{path}: line {lineno}: {what} row has {len(tok)} values, expected {k}")
    flat = [t for tok in split for t in tok]
    try:
        table = np.array(flat, dtype=np.float64).reshape(len(rows), k)
    except ValueError as exc:
        raise ValueError(f"{path}: non-numeric value in {what} data ({exc})") from None
    columns = []
    for j, dt in enumerate(dtypes):
        if dt.kind == "f":
            columns.append(table[:, j])
            continue
        text = " ".join(tok[j] for tok in split)
        if text and not _INTEGER_COLUMN.fullmatch(text):
            i = next(i for i, tok in enumerate(split) if not _INTEGER_COLUMN.fullmatch(tok[j]))
            raise ValueError(f"{path}: line {rows[i][0]}: {what} value {split[i][j]!r} in column "
                             f"{j + 1} is not an integer (the column's type is {dt.name})")
        info = np.iinfo(dt)
        if dt.itemsize == 8:   # beyond float64's 2**53: exact Python ints
            values = [int(tok[j]) for tok in split]
            bad = [i for i, v in enumerate(values) if not info.min <= v <= info.max]
            col = None if bad else np.array(values, dtype=np.uint64 if dt.kind == "u" else np.int64)
        else:
            col = table[:, j]
            bad = np.flatnonzero((col < info.min) | (col > info.max))
            col = col.astype(np.int64)
        if len(bad):
            i = int(bad[0])
            raise ValueError(f"{path}: line {rows[i][0]}: {what} value {split[i][j]} in column "
                             f"{j + 1} is outside the range of {dt.name} [{info.min}, {info.max}]")
        columns.append(col)
    return columns


def nonblank_lines(text: str, first_lineno: int) -> list[tuple[int, str]]:
    """(line number, line) of the non-blank lines of ``text`` (numbered from ``first_lineno``).

    Lines end at ``\\n`` only (``\\r`` is whitespace), as the headers are read."""
    return [(first_lineno + i, line) for i, line in enumerate(text.split("\n")) if line.strip()]


# ----------------------------------------------------------------------------- writers

def _real_numeric(name: str, arr) -> np.ndarray:
    arr = np.asarray(arr)
    if np.iscomplexobj(arr):
        raise TypeError(f"{name} must be real; got a complex array (its imaginary part would be lost)")
    if not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise TypeError(f"{name} must be a real numeric array, got dtype {arr.dtype}")
    return arr


def validate_write(points, normals, colors):
    """(points float64, normals float64 | None, colors uint8 | None) for a writer, checked."""
    points = np.asarray(points)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be a numeric array of shape (n, 3), got shape {points.shape}")
    points = _real_numeric("points", points)
    if normals is not None:
        normals = _real_numeric("normals", normals)
        if normals.shape != points.shape:
            raise ValueError(f"normals must have shape {points.shape}, got {normals.shape}")
        normals = normals.astype(np.float64)
    if colors is not None:
        colors = np.asarray(colors)
        if colors.shape != points.shape:
            raise ValueError(f"colors must have shape {points.shape}, got {colors.shape}")
        if not np.issubdtype(colors.dtype, np.integer) or colors.min(initial=0) < 0 or colors.max(initial=0) > 255:
            raise ValueError("colors must be integers in [0, 255] (uint8 RGB)")
        colors = colors.astype(np.uint8)
    return points.astype(np.float64), normals, colors
