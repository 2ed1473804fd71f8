"""Grasp trials: the SPEC §6 protocol's physical invariants, parallel execution, pictures, CLI."""

import json

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from graspdens.grasp import REASONS, GraspSimulator, ferrari_canny
from graspdens.grasp.cli import main as cli_main
from graspdens.grasp.render import render_trial

DEG = np.pi / 180
PROX_MAX, DIST_MAX = 144 * DEG, 48 * DEG


def pose(position, matrix):
    q = Rotation.from_matrix(matrix).as_quat()          # scipy: scalar last
    return np.r_[position, q[3], q[:3]]


# Hand z (approach) = world +y, hand y = world +x, hand x = world +z: fingers close in
# horizontal planes around an upright object standing in front of the palm.
SIDE = np.stack([[0, 0, 1], [1, 0, 0], [0, 1, 0]], axis=1).astype(float)
DOWN = np.diag([1.0, -1.0, -1.0])                       # approach = world −z


def random_poses(n, seed):
    """Hands around the object, approaching roughly towards its middle, random spin."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    target = np.array([0, 0, 0.05]) + rng.normal(scale=0.01, size=(n, 3))
    pos = target - d * rng.uniform(0.05, 0.11, size=(n, 1))
    out = []
    for p, z in zip(pos, d):
        x = np.cross(z, [0.3, 0.5, 0.8])
        x /= np.linalg.norm(x)
        m = np.stack([x, np.cross(z, x), z], 1) @ Rotation.from_rotvec(
            [0, 0, rng.uniform(0, 2 * np.pi)]).as_matrix()
        out.append(pose(p, m))
    return np.array(out)


@pytest.fixture(scope="module")
def mug():
    return GraspSimulator("mug")


@pytest.fixture(scope="module")
def cylinder(tmp_path_factory):
    d = tmp_path_factory.mktemp("cyl")
    mp = pytest.MonkeyPatch()
    mp.setenv("GRASPDENS_CACHE", str(d / "cache"))
    cyl = trimesh.creation.cylinder(radius=0.02, height=0.10, sections=48)
    cyl.apply_translation([0, 0, 0.05])
    cyl.export(d / "cylinder.stl")
    sim = GraspSimulator(str(d / "cylinder.stl"))
    mp.undo()
    return sim


@pytest.fixture(scope="module")
def mug_batch(mug):
    poses = random_poses(120, seed=11)
    return poses, [mug.trial(p) for p in poses]


# ---------------------------------------------------------------------------- protocol

def test_far_from_the_object_no_contact(mug):
    r = mug.trial(pose([0, 0, 0.6], DOWN))
    assert (r.reason, r.success, r.epsilon, len(r.contacts)) == ("no contact", False, 0.0, 0)
    assert r.approach == pytest.approx(0.005)
    # Every finger closed all the way: proximal at 144°, distal at 144°/3.
    np.testing.assert_allclose(r.joints[1:], [PROX_MAX, DIST_MAX] * 3, atol=1e-12)


def test_inside_the_object_is_an_initial_collision(mug):
    r = mug.trial(pose([0, 0, 0.05], np.eye(3)))     # palm in the cup, open fingers cut the wall
    assert r.reason == "initial collision" and not r.success and len(r.contacts) == 0
    np.testing.assert_array_equal(r.joints, 0.0)     # nothing moved


def test_wrap_on_a_cylinder_with_palm_is_force_closure(cylinder):
    # Palm face 4 mm from the surface: the approach stops at contact (< 4 mm), the fingers
    # wrap around; palm and fingers oppose each other.
    r = cylinder.trial(pose([0, -0.024, 0.05], SIDE))
    assert r.success and r.reason == "success" and r.epsilon > 0.05
    assert 0.0035 - 1e-9 <= r.approach < 0.004
    links = set(r.contacts.link_names)
    assert "palm" in links and {"f1_dist", "f2_dist", "f3_dist"} <= links
    c = r.contacts
    radial = np.hypot(c.positions[:, 0], c.positions[:, 1])
    fingers = c.links > 0
    # Finger contacts lie on the mantle (r = 2 cm, within the touch tolerance and the
    # 48-gon's flats), with normals pointing horizontally towards the axis.
    assert np.all(np.abs(radial[fingers] - 0.02) < 1.5e-3)
    inward = np.einsum("ij,ij->i", c.normals[:, :2], -c.positions[:, :2] / radial[:, None])
    assert np.all(inward[fingers] > 0.9) and np.all(np.abs(c.normals[fingers, 2]) < 1e-6)
    # Symmetry: fingers 1 and 2 (at z = 5 ± 2.5 cm) mirror each other through z = 5 cm,
    # and finger 3 mirrors them through the plane x = 0.
    np.testing.assert_allclose(r.joints[1:3], r.joints[3:5], atol=1e-12)
    p1 = c.positions[c.links == 2].mean(0)
    p2 = c.positions[c.links == 4].mean(0)
    p3 = c.positions[c.links == 6].mean(0)
    np.testing.assert_allclose([p1[2] - 0.05, p1[0]], [0.05 - p2[2], p2[0]], atol=1e-9)
    assert abs(p3[2] - 0.05) < 1e-9 and p3[0] * p1[0] < 0


def test_same_wrap_without_the_palm_is_not_force_closure(cylinder):
    # 2 cm further back the palm never arrives: fingertips alone only pull the object
    # towards the palm, nothing pushes it away: the origin is outside the wrench hull.
    r = cylinder.trial(pose([0, -0.04, 0.05], SIDE))
    assert r.reason == "not force-closure" and r.epsilon < 0 and r.approach == pytest.approx(0.005)
    assert "palm" not in r.contacts.link_names and len(r.contacts) > 0
    assert np.all(r.contacts.normals[:, 1] < 0)      # every push is towards the palm (−y)


def test_approach_stops_at_palm_contact(cylinder):
    # Palm 2 mm above the top face, approaching downwards: it moves 2 mm less half the
    # contact tolerance and touches with its face.
    r = cylinder.trial(pose([0, 0, 0.102], DOWN))
    assert r.approach == pytest.approx(0.002 - cylinder.touch / 2, abs=1e-8)  # STL: float32
    palm = r.contacts.links == 0
    assert palm.any()
    np.testing.assert_allclose(r.contacts.normals[palm], [[0, 0, -1]] * palm.sum(), atol=1e-9)


def test_protocol_invariants_on_random_mug_grasps(mug, mug_batch):
    poses, results = mug_batch
    reasons = {r.reason for r in results}
    assert reasons <= set(REASONS) and {"initial collision", "not force-closure"} <= reasons
    for r in results:
        assert r.success == (r.reason == "success") == (r.epsilon > mug.threshold)
        if r.reason == "initial collision":
            assert len(r.contacts) == 0
            continue
        assert 0 <= r.approach <= mug.approach + 1e-12
        c = r.contacts
        if len(c):
            # Contacts never interpenetrate (conservative advancement) and are within touch.
            assert np.all(c.distances > -1e-6) and np.all(c.distances <= mug.touch)
            np.testing.assert_allclose(np.linalg.norm(c.normals, axis=1), 1.0, atol=1e-9)
            mu = np.where(c.links == 0, mug.palm_friction, mug.friction)
            eps = ferrari_canny(c.positions, c.normals, friction=mu, center=mug.object.center,
                                radius=mug.object.radius)
            assert eps == r.epsilon
        elif r.reason == "no contact":
            assert r.epsilon == 0.0
        if r.approach < mug.approach - 1e-9:
            assert len(c) > 0                          # the approach stopped at a contact
        for k in range(3):
            prox, dist = r.joints[1 + 2 * k], r.joints[2 + 2 * k]
            assert -1e-12 <= prox <= PROX_MAX + 1e-12 and -1e-12 <= dist <= DIST_MAX + 1e-12
            # Breakaway: the distal follows flexion/3 and keeps closing after a proximal stop.
            assert dist >= prox / 3 - 1e-12
            if (c.links == 1 + 2 * k).sum() == 0:
                assert dist == pytest.approx(prox / 3, abs=1e-12)
            # A finger stops only at a distal contact or at its joint limit.
            assert (c.links == 2 + 2 * k).any() or dist == pytest.approx(DIST_MAX, abs=1e-12)


def test_trials_are_deterministic(mug, mug_batch):
    poses, results = mug_batch
    again = [mug.trial(p) for p in poses[:20]]
    assert [r.epsilon for r in again] == [r.epsilon for r in results[:20]]


def test_process_pool_matches_serial_in_order(mug, mug_batch):
    poses, results = mug_batch
    par = mug.trials(poses, workers=2, progress=False, chunksize=7)
    assert [r.reason for r in par] == [r.reason for r in results]
    assert [r.epsilon for r in par] == [r.epsilon for r in results]
    for a, b in zip(par, results):
        np.testing.assert_array_equal(a.joints, b.joints)
        np.testing.assert_array_equal(a.contacts.positions, b.contacts.positions)


def test_ray_matches_serial(mug, mug_batch):
    ray = pytest.importorskip("ray")
    poses, results = mug_batch
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        par = mug.trials(poses[:40], executor="ray", workers=2, progress=False)
    finally:
        ray.shutdown()
    assert [(r.reason, r.epsilon) for r in par] == [(r.reason, r.epsilon) for r in results[:40]]


# --------------------------------------------------------------------------- bad input

@pytest.mark.parametrize("bad, exc, match", [
    (np.zeros(6), ValueError, "shape"),
    ([0, 0, 0, 1, 0, 0, np.nan], ValueError, "NaN"),
    ([0, 0, 0, 1, 1, 0, 0], ValueError, "unit"),
    ("0 0 0 1 0 0 0", TypeError, "numeric"),
    (np.tile([0, 0, 0.3, 1, 0, 0, 0.0], (2, 1)), ValueError, "one pose"),
])
def test_bad_poses(mug, bad, exc, match):
    with pytest.raises(exc, match=match):
        mug.trial(bad)


def test_bad_arguments(mug):
    with pytest.raises(ValueError, match="executor"):
        mug.trials(np.array([[0, 0, 0.3, 1, 0, 0, 0.0]]), executor="dask")
    with pytest.raises(ValueError, match="workers"):
        mug.trials(np.array([[0, 0, 0.3, 1, 0, 0, 0.0]]), workers=0)
    assert mug.trials(np.zeros((0, 7))) == []
    with pytest.raises(ValueError, match="spread"):
        GraspSimulator(mug.object, spread=4.0)
    with pytest.raises(ValueError, match="touch"):
        GraspSimulator(mug.object, touch=0.05, lookahead=0.02)


# Settings that made trials unbounded or leaked foreign errors (issue 11): each refused with
# the documented range in the message, before any MuJoCo model is built.
@pytest.mark.parametrize("kwargs, match", [
    (dict(approach=1e6), r"approach must be within \[0, 0.1\] m"),
    (dict(approach=-1e-3), "approach must be within"),
    (dict(lookahead=1e300), r"touch < lookahead <= 0.05"),
    (dict(touch=1e-300), r"1e-06 <= touch"),
    (dict(friction=1e200), r"friction must be within \[0, 10\]"),
    (dict(palm_friction=11.0), r"palm_friction must be within \[0, 10\]"),
    (dict(edges=1000), r"edges must be an int within \[3, 64\]"),
    (dict(max_queries=10**9), r"max_queries must be an int within \[1, 100000\]"),
    (dict(friction=float("nan")), "finite"),
])
def test_settings_out_of_range_are_refused(mug, kwargs, match):
    with pytest.raises(ValueError, match=match):
        GraspSimulator(mug.object, **kwargs)


def test_largest_settings_still_run(mug):
    # The documented maxima are usable: a 0.1 m approach from 8 cm away ends at contact.
    sim = GraspSimulator(mug.object, approach=0.1, friction=10.0, palm_friction=10.0)
    r = sim.trial(pose([0, -0.12, 0.05], SIDE))
    assert r.reason != "initial collision"
    assert 0.0 < r.approach < 0.1


def test_directory_is_not_a_mesh(tmp_path):
    from pathlib import Path
    for obj in (Path(tmp_path), str(tmp_path)):
        with pytest.raises(ValueError, match="is a directory, expected a mesh file"):
            GraspSimulator(obj)


# ----------------------------------------------------------------------- pictures, CLI

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.mark.parametrize("backend", ["matplotlib", "auto"])
def test_render_writes_png(cylinder, tmp_path, backend):
    r = cylinder.trial(pose([0, -0.024, 0.05], SIDE))
    out = tmp_path / f"{backend}.png"
    used = render_trial(cylinder, r, out, width=320, height=240, backend=backend)
    assert used in ("mujoco", "matplotlib")
    assert out.read_bytes()[:8] == PNG and out.stat().st_size > 2000


def test_cli_trial(tmp_path, capsys):
    img = tmp_path / "t.png"
    code = cli_main(["trial", "mug", "--pose", "0 -0.09 0.05 0.7071068 -0.7071068 0 0",
                     "--image", str(img), "--backend", "matplotlib", "--json"])
    assert code == 0 and img.read_bytes()[:8] == PNG
    out = json.loads(capsys.readouterr().out)
    assert out["object"] == "mug" and out["reason"] in REASONS and len(out["joints_rad"]) == 7
    assert cli_main(["trial", "saucer", "--pose", "0 0 0 1 0 0 0"]) == 2
    with pytest.raises(SystemExit):
        cli_main(["trial", "mug", "--pose", "0 0 0 1"])
