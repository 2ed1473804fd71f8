"""Tabletop initial densities (graspdens.learning.initial_tabletop): vision under reaching constraints."""
import math

import numpy as np
import pytest

import graspdens as gd
from graspdens.conventions import matrix_from_quat
from graspdens.learning import session
from graspdens.learning.initial_tabletop import cone_directions, object_tabletop_density, tabletop_density

UPRIGHT = (0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0)


@pytest.fixture(scope="module")
def goblet_on_table():
    sim = gd.grasp.GraspSimulator("goblet", table=UPRIGHT)
    model = gd.visual.mesh_surface_model(sim.object.trimesh(), seed=0)
    return sim, model


def test_cone_directions_are_uniform_on_the_cap():
    rng = np.random.default_rng(3)
    axis = np.array([0.3, -0.2, -1.0])
    axis /= np.linalg.norm(axis)
    half = math.radians(70)
    n = 20_000
    u = cone_directions(axis, half, n, rng)
    assert np.allclose(np.linalg.norm(u, axis=1), 1.0)
    c = u @ axis
    c0 = math.cos(half)
    assert c.min() >= c0 - 1e-12
    # Uniform on the cap ⇔ cos θ ~ U[c0, 1]: its mean and variance, within 5 standard errors.
    mean, var = (1 + c0) / 2, (1 - c0) ** 2 / 12
    assert abs(c.mean() - mean) < 5 * math.sqrt(var / n)
    assert abs(np.mean(c <= (1 + c0) / 2) - 0.5) < 5 * math.sqrt(0.25 / n)
    # The azimuth is uniform: the perpendicular components average to zero.
    perp = u - c[:, None] * axis
    assert np.linalg.norm(perp.mean(axis=0)) < 5 * math.sqrt(np.mean(np.sum(perp ** 2, 1)) / n)


def test_every_particle_is_executable_on_the_table(goblet_on_table):
    sim, model = goblet_on_table
    tilt = math.radians(80)
    q = tabletop_density(model, sim, n=40, max_tilt=tilt, seed=1)
    poses = q.particles
    assert poses.shape == (40, 7)
    approach = matrix_from_quat(poses[:, 3:])[:, :, 2]
    assert np.all(-approach[:, 2] >= math.cos(tilt) - 1e-9)      # within the arm's cone
    assert not sim.initial_collision(poses).any()                 # clear of table and object
    assert np.all(poses[:, 2] > 0.0)                              # palm above the table top
    # Each palm lies on the approach line through a surface point, 0–20 mm short of it.
    d = np.linalg.norm(model.particles[None, :, :3] - poses[:, None, :3], axis=2)
    assert np.all(d.min(axis=1) < 0.02 + 0.01)
    assert q.position_bandwidth == pytest.approx(0.001) and q.orientation_bandwidth == pytest.approx(0.01)


def test_seeded_and_deterministic(goblet_on_table):
    sim, model = goblet_on_table
    a = tabletop_density(model, sim, n=20, seed=5).particles
    b = tabletop_density(model, sim, n=20, seed=5).particles
    c = tabletop_density(model, sim, n=20, seed=6).particles
    assert np.array_equal(a, b)
    assert not np.array_equal(a, c)


def test_a_tilted_table_turns_the_cone(goblet_on_table):
    _, model = goblet_on_table
    # The table's frame turned 30° about x: "down" is the table's −z, not the object's.
    h = math.radians(15)
    table = (0.0, 0.0, 0.0, math.cos(h), math.sin(h), 0.0, 0.0)
    sim = gd.grasp.GraspSimulator("goblet", table=table)
    q = tabletop_density(model, sim, n=20, max_tilt=math.radians(45), seed=2)
    down = -matrix_from_quat(np.array(table[3:]))[:, 2]
    a = matrix_from_quat(q.particles[:, 3:])[:, :, 2]
    assert np.all(a @ down >= math.cos(math.radians(45)) - 1e-9)
    assert not sim.initial_collision(q.particles).any()


def test_bad_input_is_named(goblet_on_table):
    sim, model = goblet_on_table
    with pytest.raises(ValueError, match="has no table"):
        tabletop_density(model, gd.grasp.GraspSimulator("goblet"), n=5)
    with pytest.raises(ValueError, match="feasible tabletop grasps"):
        tabletop_density(model, sim, n=50, max_candidates=100)
    with pytest.raises(TypeError, match="n must be an int"):
        tabletop_density(model, sim, n=2.5)
    with pytest.raises(ValueError, match="max_tilt"):
        tabletop_density(model, sim, n=5, max_tilt=-0.1)
    with pytest.raises(TypeError, match="R3S2Density"):
        tabletop_density(np.zeros((3, 6)), sim, n=5)
    with pytest.raises(ValueError, match="not in simulator_options"):
        object_tabletop_density("goblet", n=5, simulator_options={"table": UPRIGHT})


def test_learn_on_a_table_starts_from_the_tabletop_density(monkeypatch, tmp_path):
    calls = {}

    def fake(obj, *, table, max_tilt, seed, simulator_options, progress):
        calls.update(obj=obj, table=table, max_tilt=max_tilt, options=simulator_options)
        return object_tabletop_density(obj, table=table, max_tilt=max_tilt, n=30, seed=seed,
                                       simulator_options=simulator_options)

    import graspdens.learning.initial_tabletop as tabletop
    monkeypatch.setattr(tabletop, "object_tabletop_density", fake)
    res = session.learn("goblet", trials=30, rounds=1, evaluation=0, workers=1, progress=False,
                        simulator_options={"table": UPRIGHT, "spread": 0.2}, max_approach_tilt=1.2)
    assert calls == {"obj": "goblet", "table": UPRIGHT, "max_tilt": 1.2, "options": {"spread": 0.2}}
    assert res.summary()["trials"] == 30


def test_unreachable_trials_are_stored_where_they_were_drawn(tmp_path):
    # Random orientations: about half approach from below and fail unexecuted, scattered through
    # each batch. Every trial must be stored once, under its own index, with its own reason.
    rng = np.random.default_rng(8)
    q = rng.normal(size=(200, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    pos = rng.uniform(-0.05, 0.05, (200, 3)) + [0, 0, 0.2]      # high above the goblet: no contact
    initial = gd.SE3Density(np.c_[pos, q], position_bandwidth=0.002, orientation_bandwidth=0.05)
    out = tmp_path / "run"
    res = session.learn("goblet", trials=80, rounds=1, evaluation=0, workers=1, progress=False,
                        initial=initial, out=out, simulator_options={"table": UPRIGHT},
                        max_approach_tilt=math.pi / 2)
    t = gd.learning.load_trials(out)
    assert np.array_equal(t.index, np.arange(80))
    assert np.array_equal(t.pose, res.trials.pose)
    below = -matrix_from_quat(t.pose[:, 3:])[:, 2, 2] < 0.0       # approach tilted beyond 90°
    assert 10 < below.sum() < 70
    assert np.array_equal(t.reason == "unreachable", below)
    assert np.array_equal(res.trials.reason, t.reason) and not t.success[below].any()
