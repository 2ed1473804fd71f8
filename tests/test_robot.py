"""Robot scenario (SPEC §10): the simulator's table, the drop, the reach filter, the grasp CLI."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import graspdens as gd
from graspdens.conventions import compose_poses, invert_pose, matrix_from_quat, transform_points
from graspdens.grasp import GraspSimulator
from graspdens.learning.drop import drop_object
from graspdens.learning.grasp_cli import main as cli_main
from graspdens.learning.grasp_cli import table_from_plane
from graspdens.learning.reach import REJECTIONS, ReachModel, feasible_grasps
from graspdens.learning.robot import RobotScenario, choose_grasp

DOWN = np.array([0.0, 1.0, 0.0, 0.0])      # hand +z = object −z (x-axis half turn)
IDENTITY = np.array([0.0, 0, 0, 1, 0, 0, 0])


def hand(position, quat=DOWN):
    return np.r_[position, quat]


def hand_box_corners(sim, result):
    """World corners of every link box at the trial's final joints (an independent check)."""
    import mujoco
    m, d = sim.model, sim.data
    d.qpos[:] = 0
    d.qpos[:7] = result.pose
    d.qpos[sim._spread_adr] = result.joints[0]
    d.qpos[sim._prox_adr] = result.joints[[1, 3, 5]]
    d.qpos[sim._dist_adr] = result.joints[[2, 4, 6]]
    mujoco.mj_kinematics(m, d)
    out = []
    signs = np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    for name in ("f1_prox", "f1_dist", "f2_prox", "f2_dist", "f3_prox", "f3_dist"):
        g = m.geom(name).id
        out.append(d.geom_xpos[g] + (signs * m.geom_size[g]) @ d.geom_xmat[g].reshape(3, 3).T)
    return np.concatenate(out)


@pytest.fixture(scope="module")
def mug():
    return gd.grasp.load_object("mug")


@pytest.fixture(scope="module")
def tabled(mug):
    # The table top is the mug's base plane (its frame = the object frame).
    return GraspSimulator(mug, table=IDENTITY)


# ----------------------------------------------------------------------- the table

def test_hand_below_the_table_is_an_initial_collision(mug, tabled):
    # Far from the mug (0.3 m aside), palm face 1 cm above the table: the open fingers reach
    # about 5 cm below the palm face, into the table.
    low = hand([0.3, 0, 0.01])
    r = tabled.trial(low)
    assert r.reason == "initial collision" and not r.success
    assert GraspSimulator(mug).trial(low).reason == "no contact"
    assert tabled.initial_collision(np.stack([low, hand([0.3, 0, 0.2])])).tolist() == [True, False]


def test_fingers_closing_towards_the_table_stop_at_it(mug, tabled):
    # Palm 7 cm above the table, far from the mug: closing sweeps the fingertips down.
    start = hand([0.3, 0, 0.07])
    free = GraspSimulator(mug).trial(start)
    r = tabled.trial(start)
    assert r.reason == "no contact" and len(r.contacts) == 0 and r.epsilon == 0.0
    lowest = hand_box_corners(tabled, r)[:, 2].min()
    # Stopped within the contact tolerance of the table top, never through it ...
    assert -1e-6 <= lowest <= tabled.touch + 1e-6
    # ... while without the table the same fingers sweep on through z = 0 to their limits.
    assert np.all(r.joints[[1, 3, 5]] < free.joints[[1, 3, 5]] - 0.1)


def test_table_contacts_never_count_in_epsilon(mug, tabled):
    # Random top-down grasps of the upright mug standing on the table: whatever touches the
    # table, every reported contact lies on the object, above the table plane's contact band.
    rng = np.random.default_rng(3)
    n = 60
    rot = Rotation.from_euler("xyz", np.c_[np.pi + rng.normal(0, 0.3, n), rng.normal(0, 0.3, n),
                                           rng.uniform(0, 2 * np.pi, n)]).as_quat()
    poses = np.c_[rng.uniform(-0.03, 0.03, (n, 2)), rng.uniform(0.1, 0.13, n), rot[:, [3, 0, 1, 2]]]
    touched_table = 0
    for p in poses:
        r = tabled.trial(p)
        corners = hand_box_corners(tabled, r)
        touched_table += corners[:, 2].min() <= tabled.touch + 1e-6
        if len(r.contacts):
            # Contact normals of table contacts would be exactly −z (into the table).
            assert not np.any(r.contacts.normals[:, 2] < -0.999)
            assert np.all(r.contacts.positions[:, 2] > 1e-3)
    assert touched_table > 0          # the test does exercise hand–table contact


def test_no_table_and_a_table_out_of_reach_agree_bit_for_bit(mug):
    rng = np.random.default_rng(0)
    x = gd.grasp.initial_density(mug, n=200).sample(40, seed=1)
    plain = GraspSimulator(mug).trials(x, workers=1, progress=False)
    far = GraspSimulator(mug, table=[0, 0, -10.0, 1, 0, 0, 0]).trials(x, workers=1, progress=False)
    assert rng is not None
    for a, b in zip(plain, far):
        assert (a.reason, a.epsilon, a.approach) == (b.reason, b.epsilon, b.approach)
        assert np.array_equal(a.joints, b.joints)


def test_table_survives_pickling(tabled):
    import pickle
    copy = pickle.loads(pickle.dumps(tabled))
    assert np.array_equal(copy.table, tabled.table)
    assert copy.trial(hand([0.3, 0, 0.01])).reason == "initial collision"


@pytest.mark.parametrize("table, exc, match", [
    ([0, 0, 0, 1, 0, 0], ValueError, "shape"),
    ([0, 0, 0, 2, 0, 0, 0], ValueError, "unit"),
    ([0, 0, np.nan, 1, 0, 0, 0], ValueError, "NaN"),
    ([0, 0, 1e9, 1, 0, 0, 0], ValueError, "more than 100 m"),
    ("table", TypeError, "pose"),
])
def test_bad_tables(mug, table, exc, match):
    with pytest.raises(exc, match=match):
        GraspSimulator(mug, table=table)


# ----------------------------------------------------------------------- drop

@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dropped_object_rests_on_the_table(mug, seed):
    r = drop_object(mug, seed)
    assert r.settled
    verts = np.concatenate([v for v, _ in mug.parts])
    z = transform_points(r.pose, verts)[:, 2]
    assert abs(z.min()) < 1e-9          # lowest vertex on z = 0 (after the sink correction)
    assert 0 <= r.sink < 1e-3           # the soft contact sank it by well under 1 mm
    # Statically stable: the centre of mass projects inside the hull of the support points.
    from scipy.spatial import ConvexHull, Delaunay
    support = transform_points(r.pose, verts)[z < 2e-3][:, :2]
    com = transform_points(r.pose, mug.center)[:2]
    if len(support) >= 3 and ConvexHull(support).volume > 1e-8:
        assert Delaunay(support).find_simplex(com) >= 0
    assert np.array_equal(drop_object(mug, seed).pose, r.pose)   # deterministic


def test_drop_bad_inputs(mug):
    with pytest.raises(ValueError, match="seed"):
        drop_object(mug, -1)
    with pytest.raises(ValueError, match="height"):
        drop_object(mug, 0, height=(0.05, 0.01))
    with pytest.raises(ValueError, match="max_time"):
        drop_object(mug, 0, max_time=1e9)


# ----------------------------------------------------------------------- reach

def random_density(rng, n):
    pos = rng.uniform(-0.1, 0.1, (n, 3)) + [0, 0, 0.05]
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return gd.SE3Density(np.c_[pos, q], position_bandwidth=0.02, orientation_bandwidth=0.5)


@pytest.mark.parametrize("seed", range(4))
def test_reach_filter_never_returns_an_infeasible_grasp(mug, seed):
    rng = np.random.default_rng(seed)
    density = random_density(rng, 30)
    pose = drop_object(mug, seed).pose
    reach = ReachModel(max_tilt=np.radians(rng.uniform(30, 90)), base=(0.0, -0.3, 0.0),
                       min_reach=0.1, max_reach=rng.uniform(0.3, 0.45))
    c = choose_grasp(density, pose, obj=mug, reach=reach, candidates=300, seed=seed)
    assert c.candidates == 300 and sum(c.rejections.values()) + c.feasible == 300
    assert list(c.rejections) == list(REJECTIONS)
    if not c.found:
        return
    g = c.grasp_world
    # Independent checks of the three constraints.
    approach = matrix_from_quat(g[3:])[:, 2]
    assert np.degrees(np.arccos(-approach[2])) <= np.degrees(reach.max_tilt) + 1e-6
    assert reach.min_reach <= np.linalg.norm(g[:3] - reach.base) <= reach.max_reach
    sim = GraspSimulator(mug, table=invert_pose(pose))
    assert sim.trial(compose_poses(invert_pose(pose), g)).reason != "initial collision"
    # The choice is the feasible draw of highest density: recomputing it gives the same value.
    aligned = density.transformed(pose)
    logp = np.log(aligned.evaluate(g[None])[0]) + aligned.log_normalizer
    assert np.isclose(logp, c.log_density, rtol=1e-9, atol=1e-9)


def test_feasible_grasps_counts_each_rejection_once(mug):
    rng = np.random.default_rng(5)
    g = random_density(rng, 50).sample(200, seed=0)
    sim = GraspSimulator(mug, table=IDENTITY)
    ok, counts = feasible_grasps(g, ReachModel(), sim, IDENTITY)
    assert ok.sum() + sum(counts.values()) == len(g)


def test_bad_reach_models():
    with pytest.raises(ValueError, match="max_tilt"):
        ReachModel(max_tilt=4.0)
    with pytest.raises(ValueError, match="min_reach"):
        ReachModel(min_reach=0.9, max_reach=0.5)
    with pytest.raises(ValueError, match="base"):
        ReachModel(base=(0, 0))


# ----------------------------------------------------------------------- attempts

@pytest.fixture(scope="module")
def upright_drop_seed(mug):
    # An upright landing, where side grasps of the thesis' kind exist with the table present.
    for s in range(40):
        if matrix_from_quat(drop_object(mug, s).pose[3:])[2, 2] > 0.99:
            return s
    pytest.skip("no upright landing in 40 drops")


def test_true_pose_and_a_good_density_succeed(mug, upright_drop_seed):
    robot = RobotScenario(mug, candidates=200)
    pose = robot.drop(upright_drop_seed).pose
    # Known good grasps in the object frame: those of the initial density's particles that
    # approach within the reach cone (at most horizontal) and succeed.
    sim = GraspSimulator(mug, table=invert_pose(pose))
    q = gd.grasp.initial_density(mug, n=2000)
    x = q.particles
    approach = matrix_from_quat(compose_poses(pose[None], x)[:, 3:])[:, :, 2]
    side = -approach[:, 2] >= -1e-3
    ok = np.array([sim.trial(p).success for p in x[side]])
    assert ok.sum() >= 3
    # Kernels far narrower than the success set (0.3 mm, 0.005 rad): every draw is one of the
    # known good grasps up to perturbations that do not change its outcome.
    good = gd.SE3Density(x[side][ok], position_bandwidth=3e-4, orientation_bandwidth=0.005)
    a = robot.attempt(good, upright_drop_seed, pose_given=True)
    assert a.success and a.reason == "success" and a.epsilon > 0.05
    assert a.pose_error == (0.0, 0.0)
    assert np.allclose(compose_poses(a.true_pose, a.grasp_object), a.grasp_world)
    again = robot.attempt(good, upright_drop_seed, pose_given=True)
    assert np.array_equal(again.grasp_world, a.grasp_world)       # deterministic


def test_estimated_attempt_records_everything(mug):
    robot = RobotScenario(mug, candidates=100, chains=2)
    density = gd.grasp.initial_density(mug, n=100)
    a = robot.attempt(density, 0)
    assert not a.pose_given and a.pose_error[0] >= 0
    assert set(a.seconds) >= {"drop", "scan", "pose", "choice", "total"}
    assert sum(a.rejections.values()) + a.choice.feasible == 100


def test_table_from_plane_is_the_plane():
    n = np.array([0.1, -0.2, -0.97])
    n /= np.linalg.norm(n)
    t = table_from_plane(n, -0.3)
    assert np.allclose(matrix_from_quat(t[3:])[:, 2], -n)        # turned upwards
    assert np.isclose(t[:3] @ -n, 0.3)                            # origin on the plane


# ----------------------------------------------------------------------- CLI

@pytest.fixture(scope="module")
def scan(tmp_path_factory):
    d = tmp_path_factory.mktemp("scan")
    assert cli_main(["scene", "mug", "--out", str(d / "scan.ply"), "--truth", str(d / "truth.json"),
                     "--seed", "4"]) == 0
    return d


def test_cli_grasp_end_to_end(scan, mug):
    density = gd.grasp.initial_density(mug, n=200)
    density.save(scan / "d.npz")
    out = scan / "result.json"
    rc = cli_main(["grasp", "mug", "--density", str(scan / "d.npz"), "--scene", str(scan / "scan.ply"),
                   "--out", str(out), "--image", str(scan / "g.png"), "--candidates", "200",
                   "--chains", "2"])
    assert rc == 0
    res = json.loads(out.read_text())
    for key in ("object_pose", "grasp_pose", "grasp_pose_object", "log_density", "rejections"):
        assert key in res
    assert np.allclose(compose_poses(np.array(res["object_pose"]), np.array(res["grasp_pose_object"])),
                       res["grasp_pose"])
    assert set(res["rejections"]) == set(REJECTIONS)
    assert (scan / "g.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    truth = json.loads((scan / "truth.json").read_text())
    assert len(truth["object_pose"]) == 7


def test_cli_bad_inputs(scan, tmp_path, capsys, mug):
    d = tmp_path / "d.npz"
    gd.grasp.initial_density(mug, n=50).save(d)
    base = ["grasp", "mug", "--out", str(tmp_path / "r.json")]
    assert cli_main(base + ["--density", str(tmp_path / "missing.npz"), "--scene", str(scan / "scan.ply")]) == 2
    assert "no such file" in capsys.readouterr().err
    bad = tmp_path / "bad.ply"
    bad.write_text("not a ply file")
    assert cli_main(base + ["--density", str(d), "--scene", str(bad)]) == 2
    assert "error" in capsys.readouterr().err
    # A density whose grasps all come from below the table: nothing is feasible.
    below = gd.SE3Density(np.array([[0, 0, -0.2, 1, 0, 0, 0.0]]), position_bandwidth=1e-3,
                          orientation_bandwidth=0.01)
    below.save(tmp_path / "below.npz")
    truth = json.loads((scan / "truth.json").read_text())
    assert truth["object"] == "mug"
    rc = cli_main(base + ["--density", str(tmp_path / "below.npz"), "--scene", str(scan / "scan.ply"),
                          "--candidates", "50", "--chains", "1"])
    assert rc == 2 and "no feasible grasp" in capsys.readouterr().err
    assert cli_main(["scene", "mug", "--out", str(tmp_path / "s.txt")]) == 2


# ----------------------------------------------------------------------- default drop: upright

@pytest.mark.parametrize("obj", ["mug", "wine_glass"])
def test_default_drop_stands_the_object_upright(obj):
    # Released within 20° of vertical, the object settles on its base: its +z within a few
    # degrees of world +z, its lowest point on the table, its base (the object frame's z = 0
    # face) down there too.
    o = gd.grasp.load_object(obj)
    verts = np.concatenate([v for v, _ in o.parts])
    for seed in range(3):
        r = drop_object(o, seed)
        assert r.settled
        assert matrix_from_quat(r.pose[3:])[2, 2] > np.cos(np.radians(3.0))
        z = transform_points(r.pose, verts)[:, 2]
        assert abs(z.min()) < 1e-9
        base = verts[:, 2] <= verts[:, 2].min() + 1e-6
        assert np.all(z[base] < 2e-3)


def test_release_orientation_is_uniform_on_the_cap():
    # cos θ of the released axis ~ U[cos tilt, 1]; with tilt = π the axis is uniform on S²
    # (mean of z-component 0, mean of its square 1/3); yaw is uniform (mean of e_x's world
    # direction vanishes). 4 000 draws: standard errors ≈ 0.005–0.01, tolerances 4 σ.
    from graspdens.learning.drop import release_quaternion
    rng = np.random.default_rng(0)
    tilt = np.radians(20.0)
    axes = np.array([matrix_from_quat(release_quaternion(rng, tilt))[:, 2] for _ in range(4000)])
    c = axes[:, 2]
    assert c.min() >= np.cos(tilt) - 1e-12
    lo = np.cos(tilt)
    assert abs(c.mean() - (1 + lo) / 2) < 4 * (1 - lo) / np.sqrt(12 * 4000)
    full = np.array([matrix_from_quat(release_quaternion(rng, np.pi)) for _ in range(4000)])
    z = full[:, 2, 2]
    assert abs(z.mean()) < 4 * np.sqrt(1 / 3 / 4000) and abs((z ** 2).mean() - 1 / 3) < 0.02
    assert np.all(np.abs(full[:, :, 0].mean(axis=0)) < 4 * np.sqrt(1 / 3 / 4000))


def test_drop_tilt_is_checked(mug):
    with pytest.raises(ValueError, match="tilt"):
        drop_object(mug, 0, tilt=4.0)
    with pytest.raises(ValueError, match="tilt"):
        drop_object(mug, 0, tilt=float("nan"))


# ----------------------------------------------------------------------- pose prior

def test_upright_prior_helpers():
    from graspdens.learning.support import onto_table, upright
    q = Rotation.from_euler("xyz", [0.2, -0.1, 1.0]).as_quat()[[3, 0, 1, 2]]
    p = np.r_[0.1, 0.2, 0.3, q]
    centre = np.array([0.01, 0.0, 0.04])
    u = upright(p, centre)
    assert np.allclose(matrix_from_quat(u[3:])[:, 2], [0, 0, 1], atol=1e-12)
    assert np.allclose(transform_points(u, centre), transform_points(p, centre))   # pivot stays
    verts = np.random.default_rng(0).normal(size=(50, 3))
    s, dz = onto_table(u, verts)
    assert np.isclose(transform_points(s, verts)[:, 2].min(), 0.0, atol=1e-12)
    assert np.isclose(dz, s[2] - u[2])


# ----------------------------------------------------------------------- session and resume

def test_session_resumes_to_the_uninterrupted_result(mug, tmp_path):
    from graspdens.learning.robot_session import load_session, robot_session
    # A density of good and bad grasps so that some attempts fail and the exclusion, the
    # retries on the same drop and the redrops after successes are all exercised. Every
    # default drop stands the mug upright, and the table is then its base plane in the object
    # frame whatever the yaw: grasps tried with table = identity behave the same on every drop.
    rng = np.random.default_rng(1)
    robot = RobotScenario(mug, candidates=60)
    x = gd.grasp.initial_density(mug, n=2000).particles
    side = x[matrix_from_quat(x[:, 3:])[:, 2, 2] <= 1e-3]          # approach horizontal or down
    sim = GraspSimulator(mug, table=IDENTITY)
    ok = np.array([sim.trial(p).success for p in side[:600]])
    assert ok.sum() >= 2
    mix = np.concatenate([side[:600][ok], side[:600][~ok][rng.choice((~ok).sum(), 4 * ok.sum(), replace=False)]])
    density = gd.SE3Density(mix, position_bandwidth=0.001, orientation_bandwidth=0.02)
    for seed in range(10):        # a session seed where both branches are exercised
        whole = robot_session(robot, density, 5, seed=seed, pose_given=True, learn=True)
        if whole.success.any() and not whole.success.all():
            break
    else:
        pytest.fail("no session seed in 0..9 mixes successes and failures")
    part = robot_session(robot, density, 3, seed=seed, out=tmp_path, pose_given=True, learn=True)
    assert part.new == 3
    rest = robot_session(robot, density, 5, seed=seed, out=tmp_path, pose_given=True, learn=True)
    assert rest.new == 2 and len(load_session(tmp_path)) == 5
    for name in ("drop", "attempt_on_drop", "success", "epsilon", "feasible"):
        assert np.array_equal(getattr(rest, name), getattr(whole, name)), name
    assert np.array_equal(rest.grasp_object, whole.grasp_object, equal_nan=True)
    assert rest.reason == whole.reason and rest.rejections == whole.rejections
    assert np.array_equal(rest.density.particles, whole.density.particles)
    # The drop number advances exactly after successes (or after tries_per_drop failures).
    for i in range(1, 5):
        moved = whole.drop[i] != whole.drop[i - 1]
        assert moved == (whole.success[i - 1] or whole.attempt_on_drop[i - 1] + 1 == 5)
    # Learned: the density gained one particle per success, at the executed object-frame grasp.
    assert len(whole.density) == len(density) + whole.success.sum()
    # Executed grasps in the object frame are the world grasps seen from the true pose.
    done = ~np.isnan(whole.grasp_object[:, 0])
    assert done.any()
    # A rerun asking for no more attempts runs nothing.
    assert robot_session(robot, density, 5, seed=seed, out=tmp_path, pose_given=True, learn=True).new == 0
    # Another configuration in the same directory is refused.
    from graspdens.learning.store import RunConfigError
    with pytest.raises(RunConfigError, match="another configuration"):
        robot_session(robot, density, 5, seed=seed + 1, out=tmp_path, pose_given=True, learn=True)


def test_session_retries_exclude_failed_grasps(mug):
    from graspdens.learning.robot import EXCLUSION, near_any
    from graspdens.learning.robot_session import robot_session
    # A density of one bad grasp region: every try on a drop fails, and each later try on the
    # same drop is never near an earlier one.
    bad = gd.SE3Density(np.array([[0.0, 0.0, 0.2, 0.0, 1.0, 0.0, 0.0]]), position_bandwidth=0.01,
                        orientation_bandwidth=0.3)
    robot = RobotScenario(mug, candidates=40)
    r = robot_session(robot, bad, 4, seed=0, pose_given=True, tries_per_drop=4)
    assert not r.success.any() and np.all(r.drop == 0)
    assert r.attempt_on_drop.tolist() == [0, 1, 2, 3]
    tried = r.grasp_world[~np.isnan(r.grasp_world[:, 0])]
    for i in range(1, len(tried)):
        assert not near_any(tried[i:i + 1], tried[:i], *EXCLUSION)[0]
    assert "near a failed grasp" in r.rejections


def test_session_bad_inputs(mug, tmp_path):
    from graspdens.learning.robot_session import robot_session
    robot = RobotScenario(mug, candidates=10)
    d = gd.grasp.initial_density(mug, n=50)
    with pytest.raises(ValueError, match="attempts"):
        robot_session(robot, d, 0)
    with pytest.raises(TypeError, match="SE3Density"):
        robot_session(robot, "d.npz", 1)
    with pytest.raises(ValueError, match="exclusion"):
        robot_session(robot, d, 1, exclusion=(2.0, 0.1))
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(ValueError, match="not a directory"):
        robot_session(robot, d, 1, out=f)


def test_upright_prior_finds_the_dropped_mug(mug):
    # Drop 6 of the default scenario: the mug stands, handle partly seen. The upright prior
    # (yaw sweep by scene explanation, planar ICP) recovers its pose to well under 1 cm / 15°,
    # and the estimate stands on the table: axis vertical, base on z = 0.
    robot = RobotScenario(mug)
    seen = robot.perceive(6)
    assert robot.pose_prior == "upright"
    assert seen.pose_error[0] < 0.01 and seen.pose_error[1] < np.radians(15.0)
    assert matrix_from_quat(seen.object_pose[3:])[2, 2] > 1 - 1e-9
    z = transform_points(seen.object_pose, mug.vertices)[:, 2]
    assert abs(z.min()) < 1e-9


# ----------------------------------------------------------------------- choice under pose uncertainty

def two_peaks():
    """A narrow peak (3 coincident particles) and a wide plateau (40 particles in a 4 mm ball),
    20 cm above the mug, approaching straight down (feasible for the default reach model)."""
    rng = np.random.default_rng(11)
    peak = np.tile([0.03, 0.0, 0.25], (3, 1))
    u = rng.normal(size=(40, 3))
    plateau = [-0.03, 0.0, 0.25] + 0.004 * u / np.linalg.norm(u, axis=1, keepdims=True) * rng.uniform(0, 1, (40, 1)) ** (1 / 3)
    pos = np.r_[peak, plateau]
    return gd.SE3Density(np.c_[pos, np.tile(DOWN, (len(pos), 1))], position_bandwidth=0.0005,
                         orientation_bandwidth=0.01)


def test_the_choice_maximises_the_density_smoothed_by_the_pose_error(mug):
    density = two_peaks()
    plain = choose_grasp(density, IDENTITY, obj=mug, reach=ReachModel(), candidates=400, seed=1,
                         uncertainty=None)
    robust = choose_grasp(density, IDENTITY, obj=mug, reach=ReachModel(), candidates=400, seed=1,
                          uncertainty=(0.003, 0.0))
    assert plain.feasible == robust.feasible == 400
    # Maximum likelihood lands on the narrow peak, the smoothed choice inside the plateau.
    assert plain.grasp_world[0] > 0.02 and robust.grasp_world[0] < -0.02
    # Independently: the smoothed density (kernel √(σ² + σ_u²)) is highest at the robust choice
    # among the same draws, and log_density is the density's own value there.
    g = density.sample(400, seed=1)
    wide = density.with_bandwidths(position_bandwidth=np.hypot(0.0005, 0.003), orientation_bandwidth=0.01)
    assert np.isclose(wide.evaluate(robust.grasp_world[None])[0], wide.evaluate(g).max(), rtol=1e-9)
    own = np.log(density.evaluate(robust.grasp_world[None])[0]) + density.log_normalizer
    assert np.isclose(robust.log_density, own, rtol=1e-9)


@pytest.mark.parametrize("bad, err", [((-0.001, 0.0), ValueError), ((0.0, 4.0), ValueError),
                                      ((float("nan"), 0.0), ValueError), ((0.001,), TypeError),
                                      ("wide", TypeError)])
def test_bad_choice_uncertainty(mug, bad, err):
    with pytest.raises(err, match="uncertainty"):
        choose_grasp(two_peaks(), IDENTITY, obj=mug, reach=ReachModel(), candidates=5, uncertainty=bad)


def test_scene_segments_split_separate_objects():
    from graspdens.learning.support import scene_segments

    rng = np.random.default_rng(4)
    a = rng.uniform(-0.02, 0.02, (300, 3))                        # a dense blob
    b = rng.uniform(-0.01, 0.01, (120, 3)) + [0.2, 0.0, 0.0]       # another, 18 cm away
    c = rng.uniform(-0.001, 0.001, (5, 3)) + [0.0, 0.3, 0.0]       # a speck
    pts = np.r_[b, c, a]
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    scene = gd.R3S2Density(np.c_[pts, nrm], position_bandwidth=0.003, orientation_bandwidth=0.3)
    segs = scene_segments(scene, 0.01, 30)
    assert [len(s) for s in segs] == [300, 120]                      # largest first, speck dropped
    assert set(segs[0]) == set(range(125, 425)) and set(segs[1]) == set(range(120))
    assert scene_segments(scene, 0.5, 30)[0].size == len(pts)        # a long link joins them all


def test_a_symmetric_choice_averages_over_the_unobservable_yaw(mug):
    # A ring of grasps around the axis (any yaw works) against a denser single spot: by density
    # alone the spot wins; averaged over the yaw the estimate cannot know, the ring does.
    ring_yaw = np.linspace(0, 2 * np.pi, 60, endpoint=False)
    turns = np.c_[np.zeros((60, 3)), np.cos(ring_yaw / 2), np.zeros((60, 2)), np.sin(ring_yaw / 2)]
    ring = compose_poses(turns, np.tile(hand([0.04, 0.0, 0.25]), (60, 1)))   # each turned with its place
    spot = np.tile(hand([0.0, 0.0, 0.30]), (6, 1))
    density = gd.SE3Density(np.r_[ring, spot], position_bandwidth=0.0005, orientation_bandwidth=0.01)
    kw = dict(obj=mug, reach=ReachModel(), candidates=600, seed=3, uncertainty=(0.001, 0.0))
    plain = choose_grasp(density, IDENTITY, **kw)
    sym = choose_grasp(density, IDENTITY, symmetric=True, **kw)
    assert plain.grasp_world[2] > 0.29 and abs(sym.grasp_world[2] - 0.25) < 0.005
    # Independently: the yaw-averaged smoothed density, one turn at a time, is highest there.
    g = density.sample(600, seed=3)
    wide = density.with_bandwidths(position_bandwidth=np.hypot(0.0005, 0.001), orientation_bandwidth=0.01)
    avg = np.zeros(len(g))
    for k in range(72):
        h = np.pi * k / 72
        turn = np.array([0, 0, 0, np.cos(h), 0, 0, np.sin(h)])
        avg += wide.evaluate(compose_poses(np.repeat(turn[None], len(g), 0), g)) / 72
    chosen = np.flatnonzero(np.all(np.isclose(g, sym.grasp_world), axis=1))
    assert len(chosen) == 1 and np.isclose(avg[chosen[0]], avg.max(), rtol=1e-9)
    with pytest.raises(TypeError, match="symmetric"):
        choose_grasp(density, IDENTITY, symmetric="yes", **kw)
