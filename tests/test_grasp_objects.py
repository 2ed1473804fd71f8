"""Built-in grasp objects, their convex parts, the hand asset, and user meshes."""

import numpy as np
import pytest
import trimesh
from scipy.spatial import ConvexHull

from graspdens.grasp import BUILTIN_OBJECTS, assets_dir, load_object
from graspdens.grasp import objects as objmod
from graspdens.grasp.hand import hand_mjcf
from graspdens.grasp.revolution import OBJECT_SECTORS


def ray_hits(mesh, origin, direction):
    """Number of triangles a ray crosses (Möller–Trumbore), without trimesh's rtree."""
    tri = mesh.triangles
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    d = np.asarray(direction, float)
    h = np.cross(d, e2)
    a = np.einsum("ij,ij->i", e1, h)
    ok = np.abs(a) > 1e-14
    f = np.where(ok, 1.0 / np.where(ok, a, 1), 0)
    s = np.asarray(origin) - tri[:, 0]
    u = f * np.einsum("ij,ij->i", s, h)
    q = np.cross(s, e1)
    v = f * (q @ d)
    t = f * np.einsum("ij,ij->i", e2, q)
    return int(np.sum(ok & (u >= 0) & (v >= 0) & (u + v <= 1) & (t > 1e-9)))


def in_any_part(obj, pts, tol=0.0):
    inside = np.zeros(len(pts), bool)
    for v, _ in obj.parts:
        eq = ConvexHull(v).equations
        inside |= np.all(pts @ eq[:, :3].T + eq[:, 3] <= tol, axis=1)
    return inside


@pytest.fixture(scope="module", params=BUILTIN_OBJECTS)
def builtin(request):
    return load_object(request.param)


def test_builtin_is_a_10cm_watertight_solid_standing_on_its_base(builtin):
    mesh = builtin.trimesh()
    assert mesh.is_watertight and mesh.is_winding_consistent
    assert mesh.volume > 0
    assert abs(builtin.vertices[:, 2].min()) < 1e-6           # base at z = 0
    assert abs(builtin.height - 0.10) < 2e-3                  # ~10 cm tall
    # The centre of mass sits above the base, near the z axis (the teapot's spout and handle
    # shift it a little along x).
    c = builtin.center
    assert 0.02 < c[2] < 0.07 and np.hypot(c[0], c[1]) < 0.01
    assert np.isclose(builtin.radius, np.max(np.linalg.norm(builtin.vertices - c, axis=1)))


def test_convex_parts_are_modest_and_follow_the_surface(builtin):
    # CoACD objects hold at most 32 parts. A solid of revolution holds one part per sector and
    # profile band (plus the parts on the axis): at most 8 bands per sector of its
    # OBJECT_SECTORS — 16 for the goblet, 64 for the wine glass, whose fingers must span
    # several parts at every yaw (graspdens.grasp.revolution, docs/grasp.md).
    if builtin.name in OBJECT_SECTORS:
        sectors, _ = OBJECT_SECTORS[builtin.name]
        assert sectors <= len(builtin.parts) <= 8 * sectors + 8
    else:
        assert 1 <= len(builtin.parts) <= 32
    lo, hi = builtin.vertices.min(0) - 5e-3, builtin.vertices.max(0) + 5e-3
    for v, f in builtin.parts:
        assert np.all(v >= lo) and np.all(v <= hi)
    # Points just inside the surface are covered by the parts (the decomposition is a
    # faithful solid, not a shell with gaps).
    mesh = builtin.trimesh()
    pts, face = trimesh.sample.sample_surface(mesh, 1500, seed=1)
    inner = pts - 3e-4 * mesh.face_normals[face]
    assert np.mean(in_any_part(builtin, inner, tol=1e-6)) > 0.98


@pytest.mark.parametrize("name, point, rays", [
    ("mug", [0, 0, 0.06], [[0, 0, 1]]),             # inside the cup: open towards +z
    ("mug", [0.052, 0, 0.053], [[0, 1, 0], [0, -1, 0]]),   # the handle's hole
    ("goblet", [0, 0, 0.09], [[0, 0, 1]]),
    ("wine_glass", [0, 0, 0.09], [[0, 0, 1]]),
    ("teapot", [-0.075, 0, 0.045], [[0, 1, 0], [0, -1, 0]]),   # the handle's hole
])
def test_cavities_and_holes_stay_open(name, point, rays):
    obj = load_object(name)
    mesh = obj.trimesh()
    for d in rays:
        assert ray_hits(mesh, point, d) == 0          # free line of sight out: not inside
    assert not in_any_part(obj, np.array([point]))[0]   # and no convex part fills it


def test_mug_has_a_handle_and_teapot_a_spout():
    mug, pot = load_object("mug"), load_object("teapot")
    assert mug.vertices[:, 0].max() > 0.065 and -mug.vertices[:, 0].min() < 0.04
    assert pot.vertices[:, 0].max() > 0.10 and pot.vertices[:, 0].min() < -0.09


def test_committed_hand_asset_matches_builder():
    assert (assets_dir() / "barrett_hand.xml").read_text() == hand_mjcf()


def test_assets_dir_env_override(tmp_path, monkeypatch):
    monkeypatch.setenv("GRASPDENS_ASSETS", str(tmp_path))
    with pytest.raises(FileNotFoundError, match="objects"):
        assets_dir()
    (tmp_path / "objects").mkdir()
    assert assets_dir() == tmp_path


def test_parts_file_roundtrip(tmp_path):
    parts = [(np.random.default_rng(0).normal(size=(8, 3)), np.array([[0, 1, 2], [2, 3, 4]])),
             (np.eye(3), np.array([[0, 1, 2]]))]
    objmod.write_parts(tmp_path / "p.obj", parts)
    back = objmod.read_parts(tmp_path / "p.obj")
    assert len(back) == 2
    for (v, f), (v2, f2) in zip(parts, back):
        np.testing.assert_allclose(v, v2, atol=1e-6)
        np.testing.assert_array_equal(f, f2)


# --------------------------------------------------------------------------- user meshes

def test_user_mesh_is_decomposed_once_and_cached(tmp_path, monkeypatch):
    monkeypatch.setenv("GRASPDENS_CACHE", str(tmp_path / "cache"))
    box = trimesh.creation.box([0.04, 0.05, 0.08])
    box.apply_translation([0, 0, 0.04])
    path = tmp_path / "box.stl"
    box.export(path)
    obj = load_object(str(path))
    assert obj.name == "box" and len(obj.parts) >= 1
    np.testing.assert_allclose(obj.center, [0, 0, 0.04], atol=1e-9)
    cached = list((tmp_path / "cache" / "meshes").glob("*/collision.obj"))
    assert len(cached) == 1

    def no_decompose(*a, **k):
        raise AssertionError("cache not used")
    monkeypatch.setattr(objmod, "decompose", no_decompose)
    again = load_object(path)           # a PathLike works too
    assert len(again.parts) == len(obj.parts)


def test_user_mesh_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        load_object(str(tmp_path / "missing.obj"))
    with pytest.raises(ValueError, match="unknown object"):
        load_object("teacup")
    with pytest.raises(TypeError):
        load_object(3.5)
    bad = tmp_path / "notes.txt"
    bad.write_text("hello")
    with pytest.raises(ValueError, match="unsupported"):
        load_object(str(bad))
    garbage = tmp_path / "garbage.stl"
    garbage.write_bytes(b"\x00\x01garbage")
    with pytest.raises(ValueError):
        load_object(str(garbage))
    open_box = trimesh.creation.box([0.05, 0.05, 0.05])
    open_box.update_faces(np.arange(len(open_box.faces)) != 0)   # punch a hole
    open_box.export(tmp_path / "open.obj")
    with pytest.raises(ValueError, match="watertight"):
        load_object(str(tmp_path / "open.obj"))
    big = trimesh.creation.box([50.0, 50.0, 100.0])               # millimetres by mistake
    big.export(tmp_path / "mm.stl")
    with pytest.raises(ValueError, match="metres"):
        load_object(str(tmp_path / "mm.stl"))
