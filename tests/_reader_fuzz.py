"""Shared by tests/test_fuzz_readers.py (hypothesis, in-process) and benches/fuzz_readers.py
(thousands of cases, one subprocess per batch): the seed corpus of valid files written by our
writers, mutation operations as plain data, and the oracle that judges one reader call.

A mutation is a tuple ``(kind, *params)`` with params in [0, 1) or small ints, so hypothesis
can draw and shrink them and a seeded ``random.Random`` can make them by the thousand:

* ``("flip", at, xor)``: one byte XOR-ed; ``("set", at, byte)``;
* ``("truncate", at)``: the file cut at fraction ``at``;
* ``("insert", at, k)``: hostile token ``HOSTILE_TOKENS[k]`` inserted;
* ``("dup_line", at)`` / ``("del_line", at)``: the line around ``at`` doubled / removed;
* ``("count", k, v)``: the ``k``-th declared count of the header (``element``, ``WIDTH``,
  ``HEIGHT``, ``POINTS``, OFF counts) replaced by ``HUGE_COUNTS[v]``.

*Neutral* edits (:func:`neutral_variant`) change a file without changing what it means —
comment lines (one containing ``end_header``), CRLF header lines, extra whitespace, blank
lines, commas for spaces in text tables — and the reader must return the clean data.
"""

from __future__ import annotations

import io
import random
import re
import struct
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from _lzf_reference import lzf_compress

#: What a reader may raise for a bad *file* (documented in graspdens.io).
DOCUMENTED = (ValueError, FileNotFoundError, IsADirectoryError)

HOSTILE_TOKENS = [b"\n", b" ", b"nan", b"-1", b"1e309", b"end_header\n", b"#", b"\x00", b"\r\n",
                  b"99999999999999999999", b",", b"2.7", b"\xff\xfe", b"comment end_header\n",
                  b"inf", b"-0", b"1e30", b"\t", b"0x10", b"+"]
HUGE_COUNTS = [b"-1", b"0", b"1", b"4294967295", b"4294967296", b"1000000000000",
               b"18446744073709551616", b"7.5", b"1e3", b"2147483648", b"99999999999999999999999"]

_COUNT_LINE = re.compile(rb"^(element \S+ |WIDTH |HEIGHT |POINTS )(\S+)", re.M)
_OFF_COUNTS = re.compile(rb"\A(OFF\s*\n)(\d+)( )(\d+)", re.M)


# ----------------------------------------------------------------------------- seed corpus

@dataclass
class Seed:
    """A valid file and what it holds (as written: float32-rounded where the format is)."""
    reader: str
    name: str          # file name (the extension selects the format)
    data: bytes
    expect: dict = field(default_factory=dict)


def _cloud(rng: np.random.Generator, n: int):
    pts = rng.uniform(-0.4, 0.4, (n, 3)).astype(np.float32).astype(np.float64)
    nrm = rng.normal(size=(n, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    col = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    return pts, nrm, col


def _written(write, tmp: Path, name: str, *args, **kw) -> bytes:
    path = tmp / name
    write(path, *args, **kw)
    return path.read_bytes()


def _compressed_pcd(pts, nrm) -> bytes:
    """PCL's binary_compressed layout (column-major, LZF), written by the test compressor."""
    n = len(pts)
    cols = [pts[:, i].astype("<f4") for i in range(3)] + [nrm[:, i].astype("<f4") for i in range(3)]
    raw = b"".join(c.tobytes() for c in cols)
    comp = lzf_compress(raw)
    names = "x y z normal_x normal_y normal_z"
    head = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {names}\nSIZE 4 4 4 4 4 4\nTYPE F F F F F F\n"
            f"COUNT 1 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
            f"DATA binary_compressed\n").encode()
    return head + struct.pack("<II", len(comp), len(raw)) + comp


def build_corpus(tmp: Path, seed: int = 0, n: int = 12) -> list[Seed]:
    """Valid files for every reader and variant, written by graspdens' writers (PLY, PCD),
    numpy (text tables), the test LZF compressor (binary_compressed) and trimesh (meshes)."""
    from graspdens import io as gio
    rng = np.random.default_rng(seed)
    pts, nrm, col = _cloud(rng, n)
    cloud = {"points": pts, "normals": nrm, "colors": col}
    seeds = []
    for fmt in ("ascii", "binary_little_endian", "binary_big_endian"):
        seeds.append(Seed("read_ply", f"{fmt}.ply", _written(gio.write_ply, tmp, "s.ply", pts, nrm, col,
                                                             format=fmt), dict(cloud)))
        seeds.append(Seed("read_ply", f"{fmt}_xyz.ply", _written(gio.write_ply, tmp, "s.ply", pts,
                                                                 format=fmt), {"points": pts}))
    for data in ("ascii", "binary"):
        seeds.append(Seed("read_pcd", f"{data}.pcd", _written(gio.write_pcd, tmp, "s.pcd", pts, nrm, col,
                                                              data=data), dict(cloud)))
    seeds.append(Seed("read_pcd", "compressed.pcd", _compressed_pcd(pts, nrm),
                      {"points": pts, "normals": nrm}))

    def table(rows: np.ndarray, fmt="%.17g", delimiter=" ", header="") -> bytes:
        buf = io.BytesIO()
        np.savetxt(buf, rows, fmt=fmt, delimiter=delimiter, header=header)
        return buf.getvalue()

    seeds.append(Seed("read_xyz", "a.xyz", table(pts, header="x y z"), {"points": pts}))
    seeds.append(Seed("read_xyz", "a.xyzn", table(np.hstack([pts, nrm]), delimiter=","),
                      {"points": pts, "normals": nrm}))
    seeds.append(Seed("read_xyz", "a.xyzrgb", table(np.hstack([pts, col]), fmt="%.17g"),
                      {"points": pts, "colors": col}))
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    mm = pts * 1000
    for k, rows in ((3, mm), (6, np.hstack([mm, nrm])), (7, np.hstack([mm, q]))):
        expect = np.hstack([mm / 1000, rows[:, 3:] / np.linalg.norm(rows[:, 3:], axis=1, keepdims=True)]) \
            if k > 3 else mm / 1000
        seeds.append(Seed("read_nuklei_txt", f"n{k}.txt", table(rows), {"particles": expect}))
    seg = np.hstack([pts, pts[::-1]])
    seeds.append(Seed("read_segments", "s6.txt", table(seg), {"segments": seg.reshape(-1, 2, 3)}))
    seg_col = np.hstack([seg, col / 255.0, col[::-1] / 255.0])
    seeds.append(Seed("read_segments", "s12.txt", table(seg_col), {"segments": seg.reshape(-1, 2, 3)}))
    seeds += _mesh_seeds()
    return seeds


def _mesh_seeds() -> list[Seed]:
    import trimesh
    box = trimesh.creation.box(extents=(0.1, 0.2, 0.3))
    out = []
    for name, kw in (("bin.ply", {"file_type": "ply"}), ("ascii.ply", {"file_type": "ply", "encoding": "ascii"}),
                     ("m.obj", {"file_type": "obj"}), ("m.off", {"file_type": "off"}),
                     ("m.stl", {"file_type": "stl"})):
        data = box.export(**kw)
        data = data if isinstance(data, bytes) else data.encode()
        # The clean reference: trimesh itself on the clean bytes (STL repeats vertices per face).
        clean = trimesh.load(file_obj=io.BytesIO(data), file_type=kw["file_type"], force="mesh", process=False)
        out.append(Seed("read_mesh", name, data, {"vertices": np.asarray(clean.vertices, dtype=np.float64),
                                                  "faces": np.asarray(clean.faces)}))
    return out


# ----------------------------------------------------------------------------- mutations

def _line_span(data: bytes, at: int) -> tuple[int, int]:
    start = data.rfind(b"\n", 0, at) + 1
    end = data.find(b"\n", at)
    return start, (len(data) if end < 0 else end + 1)


def apply_op(data: bytes, op: tuple) -> bytes:
    kind = op[0]
    if kind == "count":
        _, k, v = op
        spans = [(m.start(2), m.end(2)) for m in _COUNT_LINE.finditer(data[:4096])]
        off = _OFF_COUNTS.match(data)
        if off:
            spans += [(off.start(2), off.end(2)), (off.start(4), off.end(4))]
        if not spans:
            return data
        a, b = spans[k % len(spans)]
        return data[:a] + HUGE_COUNTS[v % len(HUGE_COUNTS)] + data[b:]
    if not data:
        return data
    at = min(int(op[1] * len(data)), len(data) - 1)
    if kind == "flip":
        return data[:at] + bytes([data[at] ^ (1 + op[2] % 255)]) + data[at + 1:]
    if kind == "set":
        return data[:at] + bytes([op[2] % 256]) + data[at + 1:]
    if kind == "truncate":
        return data[:at]
    if kind == "insert":
        return data[:at] + HOSTILE_TOKENS[op[2] % len(HOSTILE_TOKENS)] + data[at:]
    a, b = _line_span(data, at)
    if kind == "dup_line":
        return data[:b] + data[a:b] + data[b:]
    if kind == "del_line":
        return data[:a] + data[b:]
    raise ValueError(f"unknown mutation {kind!r}")


def apply_ops(data: bytes, ops) -> bytes:
    for op in ops:
        data = apply_op(data, op)
    return data


def random_ops(rnd: random.Random) -> list[tuple]:
    """1–3 mutations, the kinds equally likely (the bench's generator)."""
    ops = []
    for _ in range(rnd.choice((1, 1, 2, 3))):
        kind = rnd.choice(("flip", "set", "truncate", "insert", "dup_line", "del_line", "count"))
        if kind == "count":
            ops.append((kind, rnd.randrange(8), rnd.randrange(len(HUGE_COUNTS))))
        elif kind in ("truncate", "dup_line", "del_line"):
            ops.append((kind, rnd.random()))
        else:
            ops.append((kind, rnd.random(), rnd.randrange(256)))
    return ops


def neutral_variant(seed: Seed, rnd: random.Random) -> bytes:
    """The seed file with edits that leave its meaning unchanged (see the module docstring)."""
    data, ext = seed.data, Path(seed.name).suffix
    if ext == ".ply":
        head_end = data.index(b"\nend_header\n") + 1
        head, body = data[:head_end - 1].split(b"\n"), data[head_end:]
        extra = [b"comment a comment that mentions end_header", b"obj_info fuzz", b"comment"]
        for line in rnd.sample(extra, rnd.randint(1, 3)):
            head.insert(rnd.randint(1, len(head)), line)
        sep = b"\r\n" if rnd.random() < 0.5 else b"\n"
        if b"format ascii" in data and rnd.random() < 0.7:
            body = body.replace(b" ", b" \t ") + b"\n\n"
        return sep.join(head) + sep + body
    if ext == ".pcd":
        head_end = data.index(b"DATA ")
        nl = data.index(b"\n", head_end) + 1
        head, body = data[:nl - 1].split(b"\n"), data[nl:]
        for _ in range(rnd.randint(1, 80)):
            head.insert(rnd.randint(0, len(head) - 1), b"# comment " + b"x" * rnd.randint(0, 9))
        if rnd.random() < 0.3:
            head.insert(rnd.randint(0, len(head) - 1), b"")
        sep = b"\r\n" if rnd.random() < 0.5 else b"\n"
        if b"DATA ascii" in data and rnd.random() < 0.7:
            body = body.replace(b" ", b"   ") + b"\n\n"
        return sep.join(head) + sep + body
    if ext in (".xyz", ".xyzn", ".xyzrgb", ".txt"):
        lines = data.split(b"\n")
        for _ in range(rnd.randint(1, 5)):
            lines.insert(rnd.randint(0, len(lines)), rnd.choice([b"# note", b"", b"   ", b"#1 2 3"]))
        out = b"\n".join(lines)
        if rnd.random() < 0.5:
            out = out.replace(b"\n", b"\r\n")
        if rnd.random() < 0.5:
            out = out.replace(b" ", b" , ") if b"," not in out else out.replace(b",", b" ")
        return out
    return data


# ----------------------------------------------------------------------------- oracle

def reader_call(reader: str, path: Path):
    from graspdens import io as gio
    fn = getattr(gio, reader)
    units = {"read_nuklei_txt": "mm", "read_segments": "m", "read_mesh": "m"}.get(reader, "m")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return fn(path, units=units)


def check_result(reader: str, result) -> None:
    """Invariants of any successful read (raises AssertionError)."""
    from graspdens.io import PointCloud
    if reader in ("read_ply", "read_pcd", "read_xyz"):
        assert isinstance(result, PointCloud)
        assert np.isfinite(result.points).all() and result.dropped_nan >= 0
        if result.normals is not None:
            assert np.allclose(np.linalg.norm(result.normals, axis=1), 1.0)
    elif reader == "read_nuklei_txt":
        assert result.ndim == 2 and result.shape[1] in (3, 6, 7) and np.isfinite(result).all()
    elif reader == "read_segments":
        assert result.ndim == 3 and result.shape[1:] == (2, 3) and np.isfinite(result).all()
    elif reader == "read_mesh":
        v, f = np.asarray(result.vertices), np.asarray(result.faces)
        assert len(f) > 0 and np.isfinite(v).all()
        assert f.min() >= 0 and f.max() < len(v)


def agrees(seed: Seed, result) -> None:
    """The result equals the data the seed was written from (raises AssertionError)."""
    e = seed.expect
    if seed.reader == "read_mesh":
        np.testing.assert_allclose(np.asarray(result.vertices), e["vertices"], atol=1e-6)
        np.testing.assert_array_equal(np.asarray(result.faces), e["faces"])
    elif seed.reader == "read_nuklei_txt":
        np.testing.assert_allclose(result, e["particles"], rtol=1e-12, atol=1e-12)
    elif seed.reader == "read_segments":
        np.testing.assert_allclose(result, e["segments"], rtol=1e-12, atol=1e-15)
    else:
        assert result.dropped_nan == 0
        np.testing.assert_allclose(result.points, e["points"], rtol=1e-7, atol=1e-9)
        if "normals" in e:
            np.testing.assert_allclose(result.normals, e["normals"], atol=1e-6)
        if "colors" in e:
            np.testing.assert_array_equal(result.colors, e["colors"])


def declares_its_size(seed: Seed) -> bool:
    """Formats whose header says how much data follows (a truncation must be an error)."""
    return Path(seed.name).suffix in (".ply", ".pcd")


def is_binary(seed: Seed) -> bool:
    return b"format binary" in seed.data[:200] or b"DATA binary" in seed.data[:400] or seed.name.endswith(".stl")
