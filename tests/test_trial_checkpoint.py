"""``GraspSimulator.trials(poses, out=DIR)``: results written as they finish, resumed exactly."""
from __future__ import annotations

import numpy as np
import pytest

import graspdens as gd
from graspdens.grasp import GraspSimulator


@pytest.fixture(scope="module")
def sim_and_poses():
    return GraspSimulator("mug"), gd.grasp.initial_density("mug", n=200, seed=0).sample(120, seed=3)


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b):
        assert (x.success, x.epsilon, x.reason, x.approach) == (y.success, y.epsilon, y.reason, y.approach)
        assert np.array_equal(x.joints, y.joints) and np.array_equal(x.pose, y.pose)
        assert np.array_equal(x.contacts.positions, y.contacts.positions)
        assert np.array_equal(x.contacts.links, y.contacts.links)


def test_checkpointed_trials_equal_plain_ones_and_resume(tmp_path, sim_and_poses):
    sim, poses = sim_and_poses
    plain = sim.trials(poses, workers=1, progress=False)
    out = tmp_path / "t"
    _same(sim.trials(poses, workers=1, progress=False, out=out, chunksize=16), plain)
    chunks = sorted(out.glob("chunk-*.npz"))
    assert len(chunks) == 8
    # Lose some chunks (as a kill would), then resume: only those trials run again.
    for p in chunks[2:5]:
        p.unlink()
    before = {p.name for p in out.glob("chunk-*.npz")}
    _same(sim.trials(poses, workers=2, progress=False, out=out, chunksize=16), plain)
    after = {p.name for p in out.glob("chunk-*.npz")}
    assert before < after and len(after) >= 8


def test_a_directory_of_other_poses_is_refused(tmp_path, sim_and_poses):
    sim, poses = sim_and_poses
    sim.trials(poses[:10], workers=1, progress=False, out=tmp_path)
    with pytest.raises(ValueError, match="other poses or settings"):
        sim.trials(poses[:11], workers=1, progress=False, out=tmp_path)
    f = tmp_path / "file"
    f.write_text("")
    with pytest.raises(NotADirectoryError):
        sim.trials(poses[:2], workers=1, progress=False, out=f)
