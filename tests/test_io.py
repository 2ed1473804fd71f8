"""Point-cloud and mesh I/O: readers against a second library, writers round trip, real files.

plyfile (a second PLY implementation) writes and reads the PLY cases; PCD cases are built
byte by byte here, with a small greedy LZF compressor written for the test, and checked
against the real PCL/Kinect files of shared/data when that folder is present.
"""

from __future__ import annotations

import struct
import warnings

import numpy as np
import pytest
from graspdens import io as gio
from graspdens._lzf import lzf_decompress

from _data import SHARED_DATA as DATA
from _lzf_reference import lzf_compress, lzf_decompress_reference

needs_data = pytest.mark.skipif(not DATA.exists(), reason=f"shared data folder {DATA} is absent")


# ----------------------------------------------------------------------------- fixtures

@pytest.fixture
def cloud():
    rng = np.random.default_rng(7)
    n = 200
    pts = rng.uniform(-0.5, 0.5, (n, 3)).astype(np.float32).astype(np.float64)
    nrm = rng.normal(size=(n, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32).astype(np.float64)
    col = rng.integers(0, 256, (n, 3), dtype=np.uint8)
    return pts, nrm, col


# ----------------------------------------------------------------------------- LZF

def _lzf_payloads():
    rng = np.random.default_rng(3)
    nan_rows = np.full((500, 3), np.nan, np.float32)
    nan_rows[::7] = rng.normal(size=(len(nan_rows[::7]), 3))
    return {
        "random": rng.integers(0, 256, 3000, dtype=np.uint8).tobytes(),
        "zeros": bytes(5000),                         # overlapping offset-1 runs, length 264
        "period3": b"abc" * 1000,                     # overlapping offset-3 runs
        "mixed": (b"hello world " * 40 + rng.integers(0, 4, 2000, dtype=np.uint8).tobytes()) * 3,
        "nan-floats": nan_rows.tobytes(),
        "one-byte": b"x",
    }


@pytest.mark.parametrize("name", list(_lzf_payloads()))
def test_lzf_round_trip(name):
    data = _lzf_payloads()[name]
    comp = lzf_compress(data)
    assert lzf_decompress(comp, len(data)) == data
    assert lzf_decompress_reference(comp, len(data)) == data


def test_lzf_rejects_corrupt_streams():
    data = b"abcabcabcabc" * 20 + bytes(600)
    comp = lzf_compress(data)
    with pytest.raises(ValueError, match="truncated"):
        lzf_decompress(comp[:-1], len(data))
    with pytest.raises(ValueError, match="expected"):
        lzf_decompress(comp, len(data) + 1)
    with pytest.raises(ValueError, match="before the start"):
        lzf_decompress(bytes([0, ord("a"), (1 << 5) | 0, 5]), 4)   # offset 6 after 1 byte
    with pytest.raises(ValueError, match="empty"):
        lzf_decompress(b"", 3)
    assert lzf_decompress(b"", 0) == b""


# ----------------------------------------------------------------------------- PLY

@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_read_ply_written_by_plyfile(tmp_path, cloud, fmt):
    plyfile = pytest.importorskip("plyfile", reason="plyfile (test extra): a second PLY library")
    pts, nrm, col = cloud
    vert = np.empty(len(pts), dtype=[("x", "f8"), ("y", "f8"), ("z", "f8"), ("nx", "f4"), ("ny", "f4"),
                                     ("nz", "f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                                     ("quality", "i2")])
    for i, c in enumerate("xyz"):
        vert[c], vert["n" + c] = pts[:, i], nrm[:, i]
    vert["red"], vert["green"], vert["blue"] = col.T
    vert["quality"] = np.arange(len(pts))
    faces = np.empty(3, dtype=[("vertex_indices", "i4", (3,))])
    faces["vertex_indices"] = [[0, 1, 2], [2, 3, 4], [4, 5, 6]]
    # A list element *before* the vertices: the reader must skip it.
    els = [plyfile.PlyElement.describe(faces, "face"), plyfile.PlyElement.describe(vert, "vertex")]
    path = tmp_path / "a.ply"
    plyfile.PlyData(els, text=(fmt == "ascii"), byte_order="<" if "little" in fmt else ">").write(str(path))
    pc = gio.read_ply(path, units="m")
    np.testing.assert_allclose(pc.points, pts, rtol=0, atol=1e-9)
    np.testing.assert_allclose(pc.normals, nrm, atol=1e-6)
    np.testing.assert_array_equal(pc.colors, col)
    assert pc.dropped_nan == 0 and pc.source_units == "m" and not pc.units_assumed


@pytest.mark.parametrize("fmt", ["ascii", "binary_little_endian", "binary_big_endian"])
def test_write_ply_read_by_plyfile_and_back(tmp_path, cloud, fmt):
    plyfile = pytest.importorskip("plyfile", reason="plyfile (test extra): a second PLY library")
    pts, nrm, col = cloud
    path = tmp_path / "b.ply"
    gio.write_ply(path, pts, nrm, col, format=fmt)
    ply = plyfile.PlyData.read(str(path))
    v = ply["vertex"]
    np.testing.assert_allclose(np.column_stack([v["x"], v["y"], v["z"]]), pts, atol=1e-7)
    np.testing.assert_array_equal(np.column_stack([v["red"], v["green"], v["blue"]]), col)
    back = gio.read_point_cloud(path)
    np.testing.assert_allclose(back.points, pts, atol=1e-7)
    np.testing.assert_allclose(back.normals, nrm, atol=1e-6)
    np.testing.assert_array_equal(back.colors, col)


def test_ply_units_and_nan(tmp_path, cloud):
    pts, _, _ = cloud
    pts = pts.copy()
    pts[[3, 10, 11], 1] = np.nan
    path = tmp_path / "mm.ply"
    gio.write_ply(path, pts, units="mm")
    pc = gio.read_ply(path, units="mm")
    assert pc.dropped_nan == 3 and len(pc) == len(pts) - 3
    np.testing.assert_allclose(pc.points, np.delete(pts, [3, 10, 11], axis=0), atol=1e-6)
    # Read without units, the millimetre values look like a 1000 × larger cloud: warned.
    with pytest.warns(gio.UnitsWarning, match="units='mm'"):
        assumed = gio.read_ply(path)
    assert assumed.units_assumed and assumed.source_units == "m"
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        gio.read_ply(path, units="m")  # explicit: no warning


@pytest.mark.parametrize("content, problem", [
    (b"plx\nformat ascii 1.0\nend_header\n", "not a PLY"),
    (b"ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\n", "end_header"),
    (b"ply\nformat utf8 1.0\nend_header\n", "format"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nend_header\n1 2\n",
     "lacks coordinate"),
    ((b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 3\n4 5 6\n"), "truncated"),
    ((b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\n"
     b"end_header\n1 2 abc\n"), "non-numeric"),
    (b"ply\nformat binary_little_endian 1.0\nelement vertex 4\nproperty float x\nproperty float y\n"
     b"property float z\nend_header\n" + bytes(20), "truncated"),
    (b"ply\nformat ascii 1.0\nelement face 1\nproperty list uchar int vertex_indices\nend_header\n",
     "no 'vertex'"),
    (b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float128 x\nend_header\n", "property"),
])
def test_malformed_ply(tmp_path, content, problem):
    path = tmp_path / "bad.ply"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=problem):
        gio.read_ply(path)


# ----------------------------------------------------------------------------- PCD

def _pcd_header(fields, sizes, types, counts, width, height, data):
    return (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {' '.join(fields)}\nSIZE {' '.join(map(str, sizes))}\n"
            f"TYPE {' '.join(types)}\nCOUNT {' '.join(map(str, counts))}\nWIDTH {width}\n"
            f"HEIGHT {height}\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {width * height}\nDATA {data}\n").encode()


def test_read_pcd_binary_compressed_synthetic(tmp_path, cloud):
    """Organised 10 × 20 cloud with NaN pixels, padding, a 3-count field, rgba, column-major."""
    pts, nrm, col = cloud
    pts = pts.copy()
    pts[::9] = np.nan
    n = len(pts)
    rgba = (np.uint32(255) << 24) | (col[:, 0].astype(np.uint32) << 16) | \
        (col[:, 1].astype(np.uint32) << 8) | col[:, 2].astype(np.uint32)
    columns = [pts[:, 0].astype("<f4"), pts[:, 1].astype("<f4"), pts[:, 2].astype("<f4"),
               np.zeros(n, "<u1"), rgba.astype("<u4"), np.arange(3 * n, dtype="<f4"),
               nrm[:, 0].astype("<f4"), nrm[:, 1].astype("<f4"), nrm[:, 2].astype("<f4")]
    raw = b"".join(c.tobytes() for c in columns)
    comp = lzf_compress(raw)
    header = _pcd_header(["x", "y", "z", "_", "rgba", "hist", "normal_x", "normal_y", "normal_z"],
                         [4, 4, 4, 1, 4, 4, 4, 4, 4], ["F", "F", "F", "U", "U", "F", "F", "F", "F"],
                         [1, 1, 1, 1, 1, 3, 1, 1, 1], 20, 10, "binary_compressed")
    path = tmp_path / "c.pcd"
    path.write_bytes(header + struct.pack("<II", len(comp), len(raw)) + comp)
    pc = gio.read_pcd(path, units="m")
    keep = np.isfinite(pts).all(axis=1)
    assert pc.dropped_nan == n - keep.sum()
    np.testing.assert_allclose(pc.points, pts[keep], atol=1e-7)
    np.testing.assert_allclose(pc.normals, nrm[keep], atol=1e-6)
    np.testing.assert_array_equal(pc.colors, col[keep])


@pytest.mark.parametrize("data", ["ascii", "binary"])
def test_write_pcd_round_trip(tmp_path, cloud, data):
    pts, nrm, col = cloud
    path = tmp_path / f"{data}.pcd"
    gio.write_pcd(path, pts, nrm, col, data=data)
    pc = gio.read_point_cloud(path)
    np.testing.assert_allclose(pc.points, pts, atol=1e-7)
    np.testing.assert_allclose(pc.normals, nrm, atol=1e-6)
    np.testing.assert_array_equal(pc.colors, col)  # packed rgb survives ascii exactly


def test_pcd_read_by_open3d(tmp_path, cloud):
    """A third implementation, when installed: Open3D reads what we write and vice versa."""
    o3d = pytest.importorskip("open3d")
    pts, nrm, col = cloud
    path = tmp_path / "o.pcd"
    gio.write_pcd(path, pts, nrm, col, data="binary")
    np.testing.assert_allclose(np.asarray(o3d.io.read_point_cloud(str(path)).points), pts, atol=1e-7)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    pc.colors = o3d.utility.Vector3dVector(col / 255.0)
    out = tmp_path / "oc.pcd"
    o3d.io.write_point_cloud(str(out), pc, compressed=True)   # binary_compressed
    assert b"binary_compressed" in out.read_bytes()[:400]
    back = gio.read_pcd(out, units="m")
    np.testing.assert_allclose(back.points, pts, atol=1e-7)
    np.testing.assert_array_equal(back.colors, col)


@pytest.mark.parametrize("content, problem", [
    (b"VERSION 0.7\nSIZE 4\nTYPE F\nWIDTH 1\nHEIGHT 1\nDATA ascii\n1\n", "FIELDS"),
    (b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nDATA ascii\n1 2 3\n",
     "different lengths"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nPOINTS 3\nDATA ascii\n", "POINTS=3"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F Q\nWIDTH 1\nHEIGHT 1\nDATA ascii\n1 2 3\n", "unsupported TYPE"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nDATA ascii\n1 2 3\n", "expected 2 points"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nDATA binary\n" + bytes(12), "truncated"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nDATA binary_compressed\n"
     + struct.pack("<II", 5, 24) + b"\x01ab", "truncated"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nHEIGHT 1\nDATA binary_compressed\n"
     + struct.pack("<II", 3, 20) + b"\x01ab", "uncompressed size"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nDATA binary_compressed\n"
     + struct.pack("<II", 3, 12) + b"\x01ab", "corrupt"),
    (b"FIELDS x y\nSIZE 4 4\nTYPE F F\nWIDTH 1\nHEIGHT 1\nDATA ascii\n1 2\n", "lacks field"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\nDATA lzma\n", "DATA type"),
    (b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 1\nHEIGHT 1\n", "no DATA"),
])
def test_malformed_pcd(tmp_path, content, problem):
    path = tmp_path / "bad.pcd"
    path.write_bytes(content)
    with pytest.raises(ValueError, match=problem):
        gio.read_pcd(path)


# ----------------------------------------------------------------------------- XYZ, Nuklei, dispatch

def test_xyz_layouts(tmp_path, cloud):
    pts, nrm, col = cloud
    p3, p6, prgb = tmp_path / "a.xyz", tmp_path / "b.txt", tmp_path / "c.xyzrgb"
    np.savetxt(p3, pts, header="comment line")
    np.savetxt(p6, np.hstack([pts, nrm]), delimiter=",")
    np.savetxt(prgb, np.hstack([pts, col / 255.0]), fmt="%.9g")
    np.testing.assert_allclose(gio.read_point_cloud(p3, units="m").points, pts)
    b = gio.read_point_cloud(p6, units="m")
    np.testing.assert_allclose(b.normals, nrm, atol=1e-9)
    np.testing.assert_array_equal(gio.read_point_cloud(prgb, units="m").colors, col)
    np.testing.assert_allclose(gio.read_xyz(p3, units="cm").points, pts / 100)


def test_xyz_errors(tmp_path):
    ragged = tmp_path / "r.xyz"
    ragged.write_text("1 2 3\n4 5\n")
    with pytest.raises(ValueError, match="line 2 has 2 columns"):
        gio.read_xyz(ragged)
    seven = tmp_path / "s.txt"
    seven.write_text("1 2 3 1 0 0 0\n")
    with pytest.raises(ValueError, match="read_nuklei_txt"):
        gio.read_point_cloud(seven)
    empty = tmp_path / "e.xyz"
    empty.write_text("# nothing\n\n")
    with pytest.raises(ValueError, match="no data rows"):
        gio.read_xyz(empty)
    with pytest.raises(ValueError, match="layout 'xyzn' needs 6"):
        gio.read_xyz(seven, layout="xyzn")


def test_nuklei_txt_variants(tmp_path):
    rng = np.random.default_rng(1)
    q = rng.normal(size=(5, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    t = rng.uniform(-500, 500, (5, 3))
    p = tmp_path / "se3.txt"
    np.savetxt(p, np.hstack([t, q]))
    se3 = gio.read_nuklei_txt(p)
    np.testing.assert_allclose(se3[:, :3], t / 1000)
    np.testing.assert_allclose(se3[:, 3:], q)
    d = tmp_path / "r3s2.txt"
    np.savetxt(d, np.hstack([t, q[:, :3] / np.linalg.norm(q[:, :3], axis=1, keepdims=True)]))
    assert gio.read_nuklei_txt(d).shape == (5, 6)
    r3 = tmp_path / "r3.txt"
    np.savetxt(r3, t)
    np.testing.assert_allclose(gio.read_nuklei_txt(r3, units="m"), t)
    bad = tmp_path / "bad.txt"
    np.savetxt(bad, np.hstack([t, 2 * q]))
    with pytest.raises(ValueError, match="quaternion has norm 2"):
        gio.read_nuklei_txt(bad)
    four = tmp_path / "four.txt"
    np.savetxt(four, rng.normal(size=(3, 4)))
    with pytest.raises(ValueError, match="4 columns"):
        gio.read_nuklei_txt(four)


def test_argument_and_path_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        gio.read_point_cloud(tmp_path / "missing.ply")
    with pytest.raises(TypeError, match="path"):
        gio.read_point_cloud(42)
    other = tmp_path / "x.obj"
    other.write_text("v 0 0 0\n")
    with pytest.raises(ValueError, match="unknown point-cloud extension"):
        gio.read_point_cloud(other)
    xyz = tmp_path / "a.xyz"
    xyz.write_text("1 2 3\n")
    with pytest.raises(ValueError, match="unknown units"):
        gio.read_xyz(xyz, units="inch")
    with pytest.raises(TypeError, match="units"):
        gio.read_xyz(xyz, units=1000)
    with pytest.raises(ValueError, match="shape"):
        gio.write_ply(tmp_path / "w.ply", np.zeros((3, 2)))
    with pytest.raises(ValueError, match="colors"):
        gio.write_pcd(tmp_path / "w.pcd", np.zeros((2, 3)), colors=np.full((2, 3), 300))
    with pytest.raises(ValueError, match="PLY format"):
        gio.write_ply(tmp_path / "w.ply", np.zeros((2, 3)), format="binary")


def test_read_mesh_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        gio.read_mesh(tmp_path / "none.obj")
    cloud_only = tmp_path / "pts.ply"
    gio.write_ply(cloud_only, np.random.default_rng(0).normal(size=(10, 3)), format="ascii")
    with pytest.raises(ValueError, match="no triangles"):
        gio.read_mesh(cloud_only)
    garbage = tmp_path / "g.stl"
    garbage.write_bytes(b"\x00\x01garbage" * 3)
    with pytest.raises(ValueError, match="g.stl"):
        gio.read_mesh(garbage)


# ----------------------------------------------------------------------------- real files

@needs_data
def test_real_kinect_binary_compressed():
    """PCL's 640 × 480 Kinect frame: our decoder against the byte-by-byte reference."""
    path = DATA / "scans" / "milk_cartoon_all_small_clorox.pcd"
    pc = gio.read_pcd(path)
    raw = path.read_bytes()
    pos = raw.index(b"DATA binary_compressed\n") + len(b"DATA binary_compressed\n")
    csize, usize = struct.unpack_from("<II", raw, pos)
    ref = lzf_decompress_reference(raw[pos + 8:pos + 8 + csize], usize)
    n = 640 * 480
    xyz = np.frombuffer(ref, "<f4", count=3 * n).reshape(3, n).T   # column-major x, y, z
    rgba = np.frombuffer(ref, "<u4", count=n, offset=12 * n)
    keep = np.isfinite(xyz).all(axis=1)
    assert len(pc) + pc.dropped_nan == n
    assert pc.dropped_nan == n - keep.sum() > 0
    np.testing.assert_array_equal(pc.points, xyz[keep].astype(np.float64))
    np.testing.assert_array_equal(pc.colors[:, 0], (rgba[keep] >> 16) & 255)
    # A Kinect sees 0.5–4 m in front of it (metres, camera frame, z forward).
    assert 0.45 < pc.points[:, 2].min() and pc.points[:, 2].max() < 4.5


@needs_data
def test_real_files_units_and_shapes():
    bun0 = gio.read_point_cloud(DATA / "scans" / "bun0.pcd")
    assert len(bun0) == 397 and bun0.normals is not None
    np.testing.assert_allclose(np.linalg.norm(bun0.normals, axis=1), 1.0)
    spray = gio.read_point_cloud(DATA / "nuklei" / "spray_view.pcd", units="mm")
    assert len(spray) == 8215 and spray.colors is not None
    assert 0.5 < np.median(spray.points[:, 2]) < 0.8    # 636 mm away
    with pytest.warns(gio.UnitsWarning):
        gio.read_point_cloud(DATA / "scans" / "parasaurolophus_6700.ply")
    dino = gio.read_point_cloud(DATA / "scans" / "parasaurolophus_6700.ply", units="mm")
    assert len(dino) == 6700
    assert 0.3 < np.linalg.norm(np.ptp(dino.points, axis=0)) < 0.4   # diameter ≈ 364 mm
    bottle = gio.read_point_cloud(DATA / "nuklei" / "bottle.xyz", units="mm")
    assert len(bottle) == 659
    se3 = gio.read_nuklei_txt(DATA / "nuklei" / "points1.txt")
    assert se3.shape == (100, 7)
    raw = np.loadtxt(DATA / "nuklei" / "points1.txt")
    np.testing.assert_allclose(se3[:, :3], raw[:, :3] / 1000)


@needs_data
def test_real_meshes():
    bunny = gio.read_mesh(DATA / "scans" / "stanford-bunny.obj")
    assert len(bunny.faces) == 69451
    assert 0.15 < np.ptp(bunny.vertices, axis=0).max() < 0.2
    dino = gio.read_mesh(DATA / "scans" / "parasaurolophus_6700.ply", units="mm")
    assert len(dino.faces) == 9140 and np.ptp(dino.vertices, axis=0).max() < 0.3


# ----------------------------------------------------------------------------- issue 11: reliability
# One regression test per reader finding of the fuzzing pass (issue 11).

_ALL_READERS = {
    "read_ply": (gio.read_ply, "a.ply"), "read_pcd": (gio.read_pcd, "a.pcd"),
    "read_xyz": (gio.read_xyz, "a.xyz"), "read_nuklei_txt": (gio.read_nuklei_txt, "a.txt"),
    "read_segments": (gio.read_segments, "a.txt"), "read_point_cloud": (gio.read_point_cloud, "a.ply"),
    "read_mesh": (gio.read_mesh, "a.ply"),
}


def _call_with_deadline(fn, *args, seconds=10.0):
    """Run ``fn(*args)`` in a thread; the exception it raised, or fail if it is still running."""
    import threading
    box = {}

    def run():
        try:
            fn(*args)
        except BaseException as exc:  # noqa: BLE001 - handed to the test
            box["exc"] = exc
    t = threading.Thread(target=run, daemon=True)
    t.start()
    t.join(seconds)
    return t, box.get("exc")


@pytest.mark.skipif(not hasattr(__import__("os"), "mkfifo"), reason="needs POSIX FIFOs")
@pytest.mark.parametrize("reader", list(_ALL_READERS))
def test_readers_refuse_a_fifo_without_blocking(tmp_path, reader):
    import os
    fn, name = _ALL_READERS[reader]
    fifo = tmp_path / name
    os.mkfifo(fifo)
    t, exc = _call_with_deadline(fn, fifo)
    if t.is_alive():   # blocked in open(): release it so the test run can go on, then fail
        with open(fifo, "wb"):
            pass
        t.join(5)
        pytest.fail(f"{reader} blocked on a FIFO")
    assert isinstance(exc, ValueError) and "FIFO" in str(exc) and str(fifo) in str(exc)


@pytest.mark.skipif(not __import__("os").path.exists("/dev/zero"), reason="needs /dev/zero")
@pytest.mark.parametrize("reader", list(_ALL_READERS))
def test_readers_refuse_devices(reader):
    fn, _ = _ALL_READERS[reader]
    t, exc = _call_with_deadline(fn, "/dev/zero")
    assert not t.is_alive(), f"{reader} kept reading /dev/zero"
    assert isinstance(exc, ValueError) and "character device" in str(exc)


def test_directory_and_missing_paths_raise_their_documented_types(tmp_path):
    for fn, _ in _ALL_READERS.values():
        with pytest.raises(IsADirectoryError):
            fn(tmp_path)
        with pytest.raises(FileNotFoundError):
            fn(tmp_path / "missing.ply")
        with pytest.raises(FileNotFoundError):            # a parent that is a file
            fn(__file__ + "/x.ply")


def _compressed_pcd(n: int, payload: bytes | None = None, claim: int | None = None) -> bytes:
    raw = bytes(12 * n) if payload is None else payload
    comp = lzf_compress(raw)
    usize = len(raw) if claim is None else claim
    return (_pcd_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], [1, 1, 1], n, 1,
                        "binary_compressed") + struct.pack("<II", len(comp), usize) + comp)


def test_lzf_decodes_with_memory_proportional_to_the_output():
    """Before: ~31 bytes of working memory per output byte (3 GB for a 96 MB cloud)."""
    import tracemalloc
    data = bytes(1_500_000) + b"abc" * 50_000 + bytes(range(256)) * 400
    comp = lzf_compress(data)
    tracemalloc.start()
    try:
        out = lzf_decompress(comp, len(data))
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert out == data
    # The output itself plus a copy of the input; nothing per output byte beyond that.
    assert peak < len(data) + 2 * len(comp) + 1_000_000, peak


def _zero_run_stream(size: int) -> bytes:
    """LZF stream of ``size`` zero bytes: a 1-byte literal, then 264-byte offset-1 runs."""
    k, rem = divmod(size - 1, 264)
    tail = b"" if rem == 0 else (bytes([rem - 1]) + bytes(rem) if rem < 9 else bytes([7 << 5, rem - 9, 0]))
    return bytes([0, 0]) + bytes([7 << 5, 255, 0]) * k + tail


def test_pcd_binary_compressed_huge_claims_refused_before_allocating(tmp_path):
    """Before: a valid 1 MB file declaring 8 M points took 38 s and 3 GB."""
    import tracemalloc
    n = 250_000          # small: tracemalloc slows the per-token loop ~50x
    usize = 12 * n
    stream = _zero_run_stream(usize)
    for size in (1, 2, 9, 10, 264, 265, 1000, 1001):   # the stream builder, checked by the reference
        assert lzf_decompress_reference(_zero_run_stream(size), size) == bytes(size)
    head = _pcd_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], [1, 1, 1], n, 1, "binary_compressed")
    path = tmp_path / "c.pcd"
    path.write_bytes(head + struct.pack("<II", len(stream), usize) + stream)   # 34 kB file
    tracemalloc.start()
    try:
        pc = gio.read_pcd(path, units="m")
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    assert len(pc) == n and pc.dropped_nan == 0 and not pc.points.any()
    # The decoded bytes (1x), the float32 stack (1x) and the float64 result (2x) of the
    # output size, not the ~31x of the old decoder.
    assert peak < 5 * usize, peak / usize
    # 8 M points declared on a stream that cannot hold them: refused at the header.
    head = _pcd_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], [1, 1, 1], 8_000_000, 1,
                       "binary_compressed")
    path.write_bytes(head + struct.pack("<II", 1000, 96_000_000) + bytes(1000))
    with pytest.raises(ValueError, match="88x at most"):
        gio.read_pcd(path)
    path.write_bytes(head + struct.pack("<II", 2**31, 96_000_000) + bytes(1000))
    with pytest.raises(ValueError, match="truncated"):
        gio.read_pcd(path)


def _ply_bytes(header_lines: list[str], body: bytes) -> bytes:
    return ("\n".join(["ply", *header_lines, "end_header"]) + "\n").encode() + body


def test_ply_end_header_only_as_a_whole_line(tmp_path, cloud):
    pts = cloud[0][:20]
    body = pts.astype("<f4").tobytes()
    path = tmp_path / "e.ply"
    path.write_bytes(_ply_bytes(["format binary_little_endian 1.0",
                                 "comment the word end_header in a comment is not the end",
                                 f"element vertex {len(pts)}", "property float x",
                                 "property float y", "property float z"], body))
    np.testing.assert_array_equal(gio.read_ply(path, units="m").points, pts)
    flags = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("end_header_flag", "u1")])
    for i, c in enumerate("xyz"):
        flags[c] = pts[:, i]
    path.write_bytes(_ply_bytes(["format binary_little_endian 1.0", f"element vertex {len(pts)}",
                                 "property float x", "property float y", "property float z",
                                 "property uchar end_header_flag"], flags.tobytes()))
    np.testing.assert_array_equal(gio.read_ply(path, units="m").points, pts)


_XYZ_PROPS = ["format ascii 1.0", "element vertex 2", "property float x", "property float y",
              "property float z"]


def test_ascii_rows_are_checked_one_by_one(tmp_path):
    """`1 2` then `3 4 5 6` has the right total (6 values) but no row is a point."""
    ply = tmp_path / "r.ply"
    ply.write_bytes(_ply_bytes(_XYZ_PROPS, b"1 2\n3 4 5 6\n"))
    with pytest.raises(ValueError, match=r"line 8: PLY vertex row has 2 values, expected 3"):
        gio.read_ply(ply)
    pcd = tmp_path / "r.pcd"
    pcd.write_bytes(_pcd_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], [1, 1, 1], 2, 1, "ascii")
                    + b"1 2\n3 4 5 6\n")
    with pytest.raises(ValueError, match=r"line 12: PCD ascii row has 2 values, expected 3"):
        gio.read_pcd(pcd)
    pcd.write_bytes(_pcd_header(["x", "y", "z"], [4, 4, 4], ["F", "F", "F"], [1, 1, 1], 2, 1, "ascii")
                    + b"1 2 3\n4 5 6\n7 8 9\n")
    with pytest.raises(ValueError, match="3 rows, expected 2 points"):
        gio.read_pcd(pcd)


@pytest.mark.parametrize("value, problem", [
    ("nan", "not an integer"), ("1e30", "not an integer"), ("2.7", "not an integer"),
    ("256", r"outside the range of uint8 \[0, 255\]"), ("-1", "outside the range of uint8"),
])
def test_ascii_integer_properties_parse_as_integers_in_range(tmp_path, value, problem):
    path = tmp_path / "i.ply"
    path.write_bytes(_ply_bytes(_XYZ_PROPS[:1] + ["element vertex 2"] + _XYZ_PROPS[2:]
                                + ["property uchar red", "property uchar green", "property uchar blue"],
                                f"1 2 3 10 20 30\n4 5 6 {value} 0 0\n".encode()))
    with pytest.raises(ValueError, match=problem):
        gio.read_ply(path)
    pcd = tmp_path / "i.pcd"
    pcd.write_bytes(_pcd_header(["x", "y", "z", "label"], [4, 4, 4, 1], ["F", "F", "F", "U"],
                                [1, 1, 1, 1], 2, 1, "ascii") + f"1 2 3 4\n4 5 6 {value}\n".encode())
    with pytest.raises(ValueError, match=problem):
        gio.read_pcd(pcd)


def test_ascii_integer_properties_keep_their_values(tmp_path):
    path = tmp_path / "i.ply"
    path.write_bytes(_ply_bytes(_XYZ_PROPS[:1] + ["element vertex 2"] + _XYZ_PROPS[2:]
                                + ["property uchar red", "property uchar green", "property uchar blue"],
                                b"1 2 3 +10 20 255\n4 5 6 0 007 1\n"))
    np.testing.assert_array_equal(gio.read_ply(path, units="m").colors, [[10, 20, 255], [0, 7, 1]])


_PCD_XYZ = dict(fields=["x", "y", "z"], sizes=[4, 4, 4], types=["F", "F", "F"], counts=[1, 1, 1])


@pytest.mark.parametrize("edit, problem", [
    ((b"WIDTH 2", b"WIDTH -1"), "WIDTH must be one integer >= 0"),
    ((b"POINTS 2", b"POINTS -1"), "POINTS must be one integer >= 0"),
    ((b"POINTS 2", b"POINTS 2.0"), "POINTS must be one integer"),
    ((b"FIELDS x y z", b"FIELDS x y x"), "names 'x' twice"),
    ((b"HEIGHT 1", b"HEIGHT 1\nHEIGHT 1"), "HEIGHT twice"),
    ((b"VERSION 0.7", b"VERSON 0.7"), "not a PCD header keyword"),
    ((b"COUNT 1 1 1", b"COUNT 1 1 3"), "'z' has COUNT 3"),
])
def test_pcd_header_inconsistencies(tmp_path, edit, problem):
    content = _pcd_header(**_PCD_XYZ, width=2, height=1, data="binary") + bytes(24)
    assert edit[0] in content
    path = tmp_path / "h.pcd"
    path.write_bytes(content.replace(edit[0], edit[1], 1))
    with pytest.raises(ValueError, match=problem):
        gio.read_pcd(path)


@pytest.mark.parametrize("size, type_", [(1, "U"), (8, "F"), (2, "I")])
def test_pcd_rgb_of_the_wrong_size_is_a_precise_error(tmp_path, size, type_):
    path = tmp_path / "rgb.pcd"
    path.write_bytes(_pcd_header(["x", "y", "z", "rgb"], [4, 4, 4, size], ["F", "F", "F", type_],
                                 [1, 1, 1, 1], 1, 1, "binary") + bytes(12 + size))
    with pytest.raises(ValueError, match=f"'rgb' has SIZE {size}; packed colours .* have SIZE 4"):
        gio.read_pcd(path)


def test_pcd_accepts_any_number_of_comment_lines(tmp_path, cloud):
    pts = cloud[0][:5]
    path = tmp_path / "c.pcd"
    gio.write_pcd(path, pts, data="ascii")
    path.write_bytes(b"# a comment\n" * 500 + b"\n" * 10 + path.read_bytes())
    np.testing.assert_allclose(gio.read_pcd(path, units="m").points, pts, atol=1e-7)


def test_pcd_binary_must_hold_exactly_the_declared_points(tmp_path, cloud):
    pts = cloud[0][:10]
    path = tmp_path / "b.pcd"
    gio.write_pcd(path, pts)
    good = path.read_bytes()
    path.write_bytes(good[:-1])
    with pytest.raises(ValueError, match="truncated"):
        gio.read_pcd(path)
    path.write_bytes(good + bytes(12))
    with pytest.raises(ValueError, match="trailing bytes"):
        gio.read_pcd(path)


def _write_binary_mesh(path, vertices, faces, declared_faces=None, fmt="binary_little_endian"):
    e = "<" if "little" in fmt else ">"
    verts = np.asarray(vertices, dtype=e + "f4")
    f = np.zeros(len(faces), dtype=[("n", "u1"), ("idx", e + "i4", (3,))])
    f["n"], f["idx"] = 3, np.asarray(faces, dtype=int).reshape(-1, 3)
    head = [f"format {fmt} 1.0", f"element vertex {len(verts)}", "property float x", "property float y",
            "property float z", f"element face {len(faces) if declared_faces is None else declared_faces}",
            "property list uchar int vertex_indices"]
    path.write_bytes(_ply_bytes(head, verts.tobytes() + f.tobytes()))


_TETRA_V = [[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]]
_TETRA_F = [[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]]


def test_read_mesh_validates_faces(tmp_path):
    path = tmp_path / "m.ply"
    _write_binary_mesh(path, _TETRA_V, _TETRA_F)
    mesh = gio.read_mesh(path)
    np.testing.assert_array_equal(mesh.faces, _TETRA_F)
    np.testing.assert_array_equal(mesh.vertices, _TETRA_V)
    _write_binary_mesh(path, _TETRA_V, _TETRA_F[:3] + [[1, 2, 9]])
    with pytest.raises(ValueError, match=r"face 3 refers to vertex 9, outside \[0, 4\)"):
        gio.read_mesh(path)
    _write_binary_mesh(path, _TETRA_V, _TETRA_F[:3] + [[1, -2, 3]])
    with pytest.raises(ValueError, match="refers to vertex -2"):
        gio.read_mesh(path)
    _write_binary_mesh(path, _TETRA_V, _TETRA_F[:3], declared_faces=4)     # one face missing
    with pytest.raises(ValueError, match="truncated"):
        gio.read_mesh(path)
    _write_binary_mesh(path, _TETRA_V, [], declared_faces=0)
    with pytest.raises(ValueError, match="no triangles"):
        gio.read_mesh(path)
    ascii_ply = tmp_path / "a.ply"
    ascii_ply.write_bytes(_ply_bytes(["format ascii 1.0", "element vertex 3", "property float x",
                                      "property float y", "property float z", "element face 2",
                                      "property list uchar int vertex_indices"],
                                     b"0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"))
    with pytest.raises(ValueError, match="truncated"):
        gio.read_mesh(ascii_ply)
    ascii_ply.write_bytes(ascii_ply.read_bytes().replace(b"3 0 1 2\n", b"3 0 1 2\n3 0 1\n"))
    with pytest.raises(ValueError, match="list length 3 requires 4"):
        gio.read_mesh(ascii_ply)
    obj = tmp_path / "m.obj"
    obj.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n")
    with pytest.raises(ValueError, match="m.obj"):
        gio.read_mesh(obj)


def test_truncated_binary_ply_is_an_error_at_every_cut(tmp_path, cloud):
    pts, nrm, col = cloud
    path = tmp_path / "t.ply"
    gio.write_ply(path, pts[:8], nrm[:8], col[:8])
    good = path.read_bytes()
    body = good.index(b"end_header\n") + len(b"end_header\n")
    for cut in range(body, len(good)):
        path.write_bytes(good[:cut])
        with pytest.raises(ValueError, match="truncated"):
            gio.read_ply(path)
    path.write_bytes(good + b"\0")
    with pytest.raises(ValueError, match="the header does not describe the data"):
        gio.read_ply(path)


def test_writers_refuse_complex_arrays(tmp_path):
    pts = np.zeros((3, 3), dtype=complex)
    for write in (gio.write_ply, gio.write_pcd):
        with pytest.raises(TypeError, match="complex"):
            write(tmp_path / "c.out", pts)
        with pytest.raises(TypeError, match="complex"):
            write(tmp_path / "c.out", np.zeros((3, 3)), normals=pts + 1j)
        with pytest.raises(TypeError, match="real numeric"):
            write(tmp_path / "c.out", np.zeros((3, 3)).astype(str))
