"""Rehearsal of the best grasp candidates on the believed scene (graspdens.learning.rehearsal)."""

from dataclasses import dataclass

import numpy as np
import pytest

import graspdens as gd
from graspdens.conventions import (compose_poses, invert_pose, matrix_from_quat, quat_from_axis_angle,
                                   transform_points)
from graspdens.grasp import GraspSimulator
from graspdens.learning.reach import ReachModel
from graspdens.learning.rehearsal import REHEARSAL_DRAWS, check_rehearsal, planar_errors, rehearse
from graspdens.learning.robot import RobotScenario, choose_grasp

IDENTITY = np.array([0.0, 0, 0, 1, 0, 0, 0])


def tilted_table():
    q = quat_from_axis_angle([1.0, 2.0, 0.5], 0.4)
    return np.r_[[0.1, -0.2, 0.7], q]


def test_planar_errors_keep_the_table_plane_and_follow_their_law():
    table = tilted_table()
    n = matrix_from_quat(table[3:])[:, 2]
    obj = np.r_[transform_points(table, [0.05, 0.02, 0.0]), 1.0, 0, 0, 0]
    draws, (st, sr) = 4000, (0.002, 0.05)
    e = planar_errors(obj, table, (st, sr), draws, seed=3)
    assert np.allclose(e[0], IDENTITY)
    # A point of the table plane stays in it, and the plane's normal stays the normal.
    p = transform_points(table, [[0.3, -0.1, 0.0]])[0]
    moved = np.einsum("kij,j->ki", matrix_from_quat(e[:, 3:]), p) + e[:, :3]
    assert np.allclose((moved - table[:3]) @ n, 0.0, atol=1e-12)
    assert np.allclose(np.einsum("kij,j->ki", matrix_from_quat(e[:, 3:]), n), n, atol=1e-12)
    # The object's position moves in the plane by s ~ N(0, st² I₂); the turn angle ~ N(0, sr²).
    c = obj[:3]
    shift = np.einsum("kij,j->ki", matrix_from_quat(e[1:, 3:]), c) + e[1:, :3] - c
    assert np.allclose(shift @ n, 0.0, atol=1e-12)
    m = draws - 1
    # Sample variance of m normal draws: relative standard error √(2/m) ≈ 2.2 %; allow 4 of them.
    tol = 4 * np.sqrt(2 / m)
    assert abs(np.mean(np.sum(shift ** 2, axis=1)) / (2 * st ** 2) - 1) < tol
    angle = 2 * np.arctan2(e[1:, 4:] @ n, e[1:, 3])
    assert abs(np.var(angle) / sr ** 2 - 1) < tol
    assert np.array_equal(e, planar_errors(obj, table, (st, sr), draws, seed=3))


@dataclass
class _Result:
    success: bool
    epsilon: float


class _Oracle:
    """A stand-in simulator: a grasp succeeds when its position is within ``radius`` of the
    object origin; ε falls linearly with the distance (known answers for the ranking)."""

    def __init__(self, radius):
        self.radius = radius
        self.calls = []

    def trials(self, poses, workers=1, progress=False):
        poses = np.asarray(poses)
        self.calls.append(len(poses))
        d = np.linalg.norm(poses[:, :3], axis=1)
        return [_Result(bool(x < self.radius), float(max(0.0, 0.1 - x))) for x in d]


def test_rehearse_refuses_empty_sets_and_bad_draw_counts():
    with pytest.raises(ValueError, match="at least one grasp"):
        rehearse(_Oracle(0.01), np.zeros((0, 7)), IDENTITY, IDENTITY)
    for bad in (0, 2.5, True, 10**6):
        with pytest.raises(ValueError, match="draws"):
            rehearse(_Oracle(0.01), IDENTITY[None], IDENTITY, IDENTITY, draws=bad)


def test_rehearsal_picks_the_most_robust_candidate():
    oracle = _Oracle(radius=0.002)
    pose = np.r_[[0.2, 0.1, 0.0], 1.0, 0, 0, 0]
    # Candidates (world) at 1.9 mm, 0 mm and 0.5 mm from the object's origin: the centred one is
    # robust to a 1 mm planar error, the 1.9 mm one fails under most draws.
    g = np.array([np.r_[pose[:3] + [0.0019, 0, 0], 1.0, 0, 0, 0],
                  np.r_[pose[:3], 1.0, 0, 0, 0],
                  np.r_[pose[:3] + [0.0005, 0, 0], 1.0, 0, 0, 0]])
    r = rehearse(oracle, g, pose, IDENTITY, error=(0.001, 0.0), draws=16, seed=0)
    assert oracle.calls == [48] and r.draws == 16
    assert r.successes[0] < r.successes[1] and r.chosen == 1
    assert r.successes[1] >= r.successes[2]
    # Ties are broken by the mean ε, then by rank: two copies of the same grasp -> the first.
    r2 = rehearse(_Oracle(0.002), np.stack([g[1], g[1]]), pose, IDENTITY, error=(0.001, 0.0), draws=4)
    assert r2.chosen == 0


@pytest.fixture(scope="module")
def mug_and_good_density():
    # Successful particles of the mug's initial density, as a density with kernels (1 mm,
    # 0.03 rad) wide enough that its draws succeed sometimes, not always: rehearsal has choices.
    mug = gd.grasp.load_object("mug")
    x = gd.grasp.initial_density(mug, n=600).particles
    ok = np.array([t.success for t in GraspSimulator(mug).trials(x, workers=1, progress=False)])
    assert ok.sum() >= 10
    return mug, gd.SE3Density(x[ok], position_bandwidth=1e-3, orientation_bandwidth=0.03)


FAR_TABLE = np.array([0.0, 0, -1, 1, 0, 0, 0])       # 1 m below the mug: never in the way


def test_choose_grasp_rehearses_the_best_feasible_candidates(mug_and_good_density):
    mug, density = mug_and_good_density
    kw = dict(obj=mug, reach=ReachModel(max_tilt=np.pi), candidates=120, seed=2, uncertainty=None,
              table_world=FAR_TABLE)
    plain = choose_grasp(density, IDENTITY, **kw)
    assert plain.rehearsal is None
    chosen = choose_grasp(density, IDENTITY, rehearse=6, **kw)
    r = chosen.rehearsal
    assert r is not None and len(r.successes) == 6 and r.draws == REHEARSAL_DRAWS
    # The same candidates and filter: the rehearsal only reorders the best six.
    assert chosen.feasible == plain.feasible and chosen.rejections == plain.rejections
    assert r.successes[r.chosen] == r.successes.max() and r.successes.max() > 0
    # Rehearsing one candidate changes nothing.
    one = choose_grasp(density, IDENTITY, rehearse=1, **kw)
    assert np.array_equal(one.grasp_world, plain.grasp_world)
    # Replaying the chosen grasp's rehearsal draws on an independent simulator gives its count.
    sim = GraspSimulator(mug, table=FAR_TABLE)
    errors = planar_errors(IDENTITY, FAR_TABLE, (0.001, 0.02), REHEARSAL_DRAWS, seed=2)
    local = compose_poses(invert_pose(errors), np.broadcast_to(chosen.grasp_world, errors.shape))
    ok = [t.success for t in sim.trials(local, workers=1, progress=False)]
    assert sum(ok) == r.successes[r.chosen]


@pytest.mark.parametrize("k, error, exc, match", [
    (-1, (0.001, 0.02), ValueError, "rehearse"),
    (True, (0.001, 0.02), ValueError, "rehearse"),
    (2.5, (0.001, 0.02), ValueError, "rehearse"),
    (4, (0.001,), TypeError, "pair"),
    (4, (np.nan, 0.02), ValueError, "rehearsal_error"),
    (4, (0.001, -0.1), ValueError, "rehearsal_error"),
])
def test_bad_rehearsal_settings_are_named(k, error, exc, match):
    if k == 4:
        with pytest.raises(exc, match="error"):
            rehearse(_Oracle(0.01), IDENTITY[None], IDENTITY, IDENTITY, error=error)
    with pytest.raises(exc, match=match):
        check_rehearsal(k, error)
    with pytest.raises(exc, match=match):
        RobotScenario("mug", rehearse=k, rehearsal_error=error)
