"""Learning by exploration (SPEC §10): balance-heuristic weights, bandwidths from the trials,
run directories that resume bit for bit, and the ``graspdens learn`` command."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import graspdens as gd
from graspdens.conventions import matrix_from_quat
from graspdens.learning import (FunctionRunner, RunConfigError, explore, load_trials, log_mixture,
                                success_integral)
from graspdens.learning.explore import round_seed, round_sizes

# The synthetic oracle: a grasp succeeds iff its palm is within R of C and its approach axis
# within ALPHA of +z. Its success set has measure (4/3)πR³ · 2π² (1 − cos α)/2 on R³ × S³.
C = np.array([0.02, 0.0, 0.0])
R = 0.03
ALPHA = np.radians(40.0)
VOLUME = 4 / 3 * np.pi * R**3 * 2 * np.pi**2 * (1 - np.cos(ALPHA)) / 2


def oracle(x):
    z = matrix_from_quat(x[:, 3:])[:, :, 2]
    return (np.linalg.norm(x[:, :3] - C, axis=1) < R) & (z[:, 2] > np.cos(ALPHA))


def broad_initial(seed: int, n: int = 300) -> gd.SE3Density:
    rng = np.random.default_rng(seed)
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    return gd.SE3Density(np.hstack([rng.uniform(-0.06, 0.06, (n, 3)), q]),
                         position_bandwidth=0.02, orientation_bandwidth=0.6)


def run_oracle(seed=0, trials=3000, rounds=3, out=None, **kw):
    return explore(broad_initial(seed), FunctionRunner(oracle, name="ball-and-cone"), trials=trials,
                   rounds=rounds, seed=seed, out=out, progress=False, **kw)


def test_log_mixture_matches_a_direct_sum():
    d1, d2 = broad_initial(0, 50), broad_initial(1, 80)
    x = np.vstack([d1.sample(30, seed=1), d2.sample(40, seed=2)])
    q = np.vstack([d.evaluate(x, normalized=True, method="linear") for d in (d1, d2)])
    direct = np.log((30 * q[0] + 70 * q[1]) / 100)
    assert np.allclose(log_mixture(np.log(q), [30, 70]), direct, rtol=1e-12, atol=1e-12)


def test_importance_weights_are_unbiased_across_rounds():
    """The balance-heuristic estimate of ∫ P(success|x) dx over all rounds agrees with the
    analytic measure of the success set: the mean over seeded runs lies within 3 standard
    errors (from the runs' spread) of the truth."""
    ratios = []
    for seed in range(6):
        res = run_oracle(seed, trials=3000, rounds=3)
        est, se = res.rounds[-1].success_integral
        assert se > 0
        ratios.append(est / VOLUME)
    ratios = np.array(ratios)
    sem = ratios.std(ddof=1) / np.sqrt(len(ratios))
    assert abs(ratios.mean() - 1) < 3 * sem + 0.02, (ratios, sem)


def test_one_round_estimate_is_plain_importance_sampling():
    res = run_oracle(3, trials=2000, rounds=1)
    t = res.trials
    plain = np.where(t.success, np.exp(-t.log_proposal), 0.0).mean()
    assert res.rounds[0].success_integral[0] == pytest.approx(plain, rel=1e-9)


def test_learned_mass_concentrates_on_the_success_set():
    res = run_oracle(1, trials=4000, rounds=4)
    n = 4000
    before = oracle(broad_initial(1).sample(n, seed=9)).mean()
    after = oracle(res.density.sample(n, seed=9)).mean()
    # Binomial standard error of the estimate after learning, at most 0.5/sqrt(n) = 0.008.
    assert before < 0.05
    assert after > 0.8, after
    rates = [r.success_rate for r in res.rounds]
    assert rates[-1] > rates[0] + 0.5


def test_bandwidths_are_chosen_from_the_data():
    res = run_oracle(2, trials=3000, rounds=3)
    chosen = [r.bandwidths for r in res.rounds if r.bandwidths is not None and r.bandwidths.selected]
    assert chosen, "no round selected bandwidths"
    for c in chosen:
        assert c.position_bandwidth in c.position_grid and c.orientation_bandwidth in c.orientation_grid
        i, j = c.position_grid.index(c.position_bandwidth), c.orientation_grid.index(c.orientation_bandwidth)
        assert c.scores[i, j] == np.max(c.scores)
    # The initial kernels (2 cm, 0.6 rad) spill out of a 3 cm ball: learning narrows them.
    assert chosen[-1].position_bandwidth < 0.02


def test_rounds_and_seeds_are_pure_functions():
    assert round_sizes(10, 3) == [4, 3, 3] and sum(round_sizes(12345, 7)) == 12345
    assert round_seed(5, 2) == round_seed(5, 2) != round_seed(5, 3)
    a, b = run_oracle(4, trials=900, rounds=3), run_oracle(4, trials=900, rounds=3)
    assert np.array_equal(a.trials.pose, b.trials.pose)
    assert np.array_equal(a.density.particles, b.density.particles)
    assert np.array_equal(a.density.weights, b.density.weights)


class _Interrupt(Exception):
    pass


def _interrupting(after_chunks: int):
    calls = {"n": 0}

    def fn(x):
        calls["n"] += 1
        if calls["n"] > after_chunks:
            raise _Interrupt
        return oracle(x)
    return fn


@pytest.mark.parametrize("after_chunks", [0, 3, 6, 11])
def test_an_interrupted_run_resumes_to_the_same_result(tmp_path, after_chunks):
    full = run_oracle(5, trials=2400, rounds=3, evaluation=300)
    out = tmp_path / "run"
    with pytest.raises(_Interrupt):
        explore(broad_initial(5), FunctionRunner(_interrupting(after_chunks), name="ball-and-cone"),
                trials=2400, rounds=3, seed=5, out=out, evaluation=300, progress=False)
    stored = load_trials(out)
    assert len(stored) <= after_chunks * 256 and (after_chunks == 0) == (len(stored) == 0)
    resumed = run_oracle(5, trials=2400, rounds=3, evaluation=300, out=out)
    again = load_trials(out)
    for f in ("index", "pose", "success", "epsilon", "round", "log_proposal"):
        assert np.array_equal(getattr(again, f), getattr(full.trials, f)), f
    assert np.array_equal(resumed.density.particles, full.density.particles)
    assert np.array_equal(resumed.density.weights, full.density.weights)
    assert gd.load_density(out / "density.npz").position_bandwidth == full.density.position_bandwidth
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["trials"] == 2400
    assert [r["successes"] for r in summary["rounds"]] == [r.successes for r in full.rounds]


def test_a_killed_process_resumes_without_losing_or_repeating_trials(tmp_path):
    """SIGKILL at an arbitrary moment, then the same command: identical trials and density."""
    out = tmp_path / "run"
    script = tmp_path / "run_oracle.py"       # no __main__ guard, as users write scripts
    script.write_text(textwrap.dedent(f"""
        import sys, time
        sys.path.insert(0, {str(os.path.dirname(__file__))!r})
        import numpy as np
        from test_learning import broad_initial, oracle
        from graspdens.learning import FunctionRunner, explore
        def slow(x):
            time.sleep(0.02)
            return oracle(x)
        explore(broad_initial(7), FunctionRunner(slow, name="ball-and-cone", chunksize=64),
                trials=3000, rounds=3, seed=7, out={str(out)!r}, progress=False)
        print("done")
    """))
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.time() + 60
    while time.time() < deadline and len(list((out / "trials").glob("*.npz")) if (out / "trials").exists() else []) < 12:
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    partial = len(load_trials(out))
    assert 0 < partial < 3000
    done = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    ref = explore(broad_initial(7), FunctionRunner(oracle, name="ball-and-cone", chunksize=64), trials=3000,
                  rounds=3, seed=7, progress=False)
    got = load_trials(out)
    assert np.array_equal(got.index, np.arange(3000))
    assert np.array_equal(got.pose, ref.trials.pose) and np.array_equal(got.success, ref.trials.success)
    d = gd.load_density(out / "density.npz")
    assert np.array_equal(d.particles, ref.density.particles) and np.array_equal(d.weights, ref.density.weights)


def test_another_configuration_is_refused(tmp_path):
    run_oracle(0, trials=300, rounds=1, out=tmp_path)
    with pytest.raises(RunConfigError, match="trials: 300 here, 400 asked"):
        run_oracle(0, trials=400, rounds=1, out=tmp_path)
    with pytest.raises(RunConfigError, match="seed"):
        run_oracle(1, trials=300, rounds=1, out=tmp_path)


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(trials=0), ValueError, "trials must be in"),
    (dict(trials=10, rounds=11), ValueError, "rounds must be in"),
    (dict(trials=2.5), TypeError, "trials must be an int"),
    (dict(trials=10, evaluation=-1), ValueError, "evaluation"),
    (dict(trials=10, bandwidth="magic"), ValueError, "bandwidth must be"),
])
def test_bad_arguments(kwargs, error, match):
    with pytest.raises(error, match=match):
        explore(broad_initial(0), FunctionRunner(oracle, name="o"), progress=False, **kwargs)


def test_bad_initial_and_run_directories(tmp_path):
    with pytest.raises(TypeError, match="SE3Density"):
        explore(gd.R3S2Density([[0, 0, 0, 0, 0, 1.0]], position_bandwidth=0.01, orientation_bandwidth=0.1),
                FunctionRunner(oracle, name="o"), trials=10, progress=False)
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(NotADirectoryError):
        run_oracle(0, trials=10, rounds=1, out=f)
    with pytest.raises(FileNotFoundError):
        load_trials(tmp_path / "missing")
    with pytest.raises(ValueError, match="not a run directory"):
        load_trials(tmp_path)


def test_success_integral_rejects_mismatched_shapes():
    with pytest.raises(ValueError, match="success must have shape"):
        success_integral(np.zeros((1, 3)), [3], [True, False])


def test_learn_command_on_the_mug(tmp_path):
    """A small MuJoCo run through the command line: files, summary, resume."""
    out = tmp_path / "mug"
    cmd = [sys.executable, "-m", "graspdens.cli", "learn", "mug", "--trials", "600", "--rounds", "2",
           "--evaluation", "0", "--workers", "1", "--out", str(out), "--no-progress"]
    first = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert first.returncode in (0, 1), first.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["complete"] and summary["trials"] == 600
    assert [r["trials"] for r in summary["rounds"]] == [300, 300]
    index, pose, success, epsilon, rnd = load_trials(out)
    assert np.array_equal(index, np.arange(600)) and pose.shape == (600, 7)
    assert np.array_equal(np.bincount(rnd), [300, 300])
    assert np.all(epsilon[success] > 0.05) and np.all(epsilon[~success] <= 0.05)
    if first.returncode == 0:
        d = gd.load_density(out / "density.npz")
        assert len(d) == success.sum()
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert again.returncode == first.returncode
    assert np.array_equal(load_trials(out).pose, pose)
    other = subprocess.run(cmd[:6] + ["700"] + cmd[7:], capture_output=True, text=True, timeout=300)
    assert other.returncode == 2 and "holds another run" in other.stderr


def test_unreachable_grasps_fail_without_a_trial():
    from graspdens.conventions import quat_from_axis_angle
    from graspdens.learning import SimulatorRunner

    sim = gd.grasp.GraspSimulator("mug")
    up = np.r_[0.0, -0.09, 0.05, quat_from_axis_angle([1, 0, 0], -np.pi / 2)]   # approach along +y
    tilt = [np.pi / 2 - 0.3, np.pi / 2 + 0.3]      # approach 0.3 rad below / above the horizontal
    poses = []
    for t in tilt:
        q = quat_from_axis_angle([1, 0, 0], np.pi - t)   # hand +z tilted t from straight down (−z)
        poses.append(np.r_[0.0, 0.0, 0.2, q])
    runner = SimulatorRunner(sim, workers=1, max_approach_tilt=np.pi / 2)
    assert runner.reachable(np.array(poses)).tolist() == [True, False]
    with runner:
        chunks = list(runner.run(np.vstack([poses, [up]])))
    reasons = {}
    for where, ok, eps, why in chunks:
        idx = np.atleast_1d(np.arange(where, where + len(ok)) if np.ndim(where) == 0 else where)
        reasons.update(dict(zip(idx.tolist(), why)))
    assert reasons[1] == "unreachable" and reasons[0] != "unreachable" and reasons[2] != "unreachable"
    with pytest.raises(ValueError, match="max_approach_tilt"):
        SimulatorRunner(sim, max_approach_tilt=4.0)
