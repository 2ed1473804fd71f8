"""The grasp-trial pool: same results as serial, never hangs, survives dead workers, no orphans.

Worker deaths are injected with the test-only hook of ``graspdens.grasp._worker``
(``GRASPDENS_TEST_CRASH_AT_POSE``: the worker about to run that pose calls ``os._exit``) or
by SIGKILL from outside, as the kernel's OOM killer would.
"""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

import graspdens as gd
from graspdens.grasp import GraspSimulator
from graspdens.grasp._worker import CRASH_AT_ENV, CRASH_ONCE_ENV
from graspdens.grasp.parallel import (TrialPool, WorkerCrashError, WorkerDiedWarning, iter_trials,
                                      run_trials)
from graspdens.grasp.simulator import validate_poses

N = 60
# Generous: a subprocess that imports graspdens and starts two workers takes a few seconds
# on a loaded 2-core machine; a hang is what this bound catches.
SCRIPT_TIMEOUT = 120


@pytest.fixture(scope="module")
def mug():
    return GraspSimulator("mug")


@pytest.fixture(scope="module")
def poses():
    # Includes successes, initial collisions and misses, so every result field is exercised.
    return gd.grasp.initial_density("mug").sample(N, seed=0)


@pytest.fixture(scope="module")
def serial(mug, poses):
    return [mug.trial(p) for p in poses]


def _key(r):
    """Everything a trial result holds, exactly (bit-identical floats)."""
    return (r.success, r.reason, r.epsilon, r.approach, r.joints.tobytes(), r.pose.tobytes(),
            r.contacts.positions.tobytes(), r.contacts.normals.tobytes(),
            r.contacts.links.tobytes())


def _same(results, expected):
    assert len(results) == len(expected)
    assert [_key(r) for r in results] == [_key(r) for r in expected]


def _alive(pid: int) -> bool:
    """True while ``pid`` runs (a zombie has exited: its parent just has not reaped it)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")


# --------------------------------------------------------------------------- results

def test_pool_map_and_imap_match_serial(mug, poses, serial):
    with TrialPool(mug, workers=2, chunksize=7) as pool:
        _same(pool.map(poses, progress=False), serial)
        pids = pool.pids
        seen = np.zeros(N, dtype=int)
        out = [None] * N
        for start, res in pool.imap(poses, progress=False):
            seen[start:start + len(res)] += 1
            out[start:start + len(res)] = res
        assert np.all(seen == 1)                 # every pose exactly once
        _same(out, serial)
        assert pool.pids == pids                 # the second call reused the same workers
    assert all(not _alive(p) for p in pids) or not sys.platform.startswith("linux")


def test_one_shot_helpers_and_in_process_pool(mug, poses, serial):
    got = [None] * N
    for start, res in iter_trials(mug, poses, workers=2, progress=False, chunksize=11):
        got[start:start + len(res)] = res
    _same(got, serial)
    # run_trials is GraspSimulator.trials' engine: it takes poses already validated.
    _same(run_trials(mug, validate_poses(poses), workers=2, progress=False), serial)
    with TrialPool(mug, workers=1) as pool:      # in this process: no worker at all
        assert pool.pids == []
        _same(pool.map(poses, progress=False), serial)


def test_progress_bar_shows_running_success_rate(mug, poses, serial, capsys):
    with TrialPool(mug, workers=1) as pool:
        pool.map(poses[:20], progress=True)
    rate = 100.0 * sum(r.success for r in serial[:20]) / 20
    assert f"success={rate:.1f}%" in capsys.readouterr().err


def test_bad_use(mug, poses):
    with pytest.raises(ValueError, match="workers"):
        TrialPool(mug, workers=0)
    with pytest.raises(ValueError, match="chunksize"):
        TrialPool(mug, chunksize=True)
    with pytest.raises(ValueError, match="executor"):
        TrialPool(mug, executor="threads")
    pool = TrialPool(mug, workers=1)
    with pytest.raises(ValueError, match="shape"):
        pool.map(np.zeros((3, 6)))
    first = pool.imap(poses, progress=False)
    next(first)
    second = pool.imap(poses[:5], progress=False)      # abandons the first: one call at a time
    with pytest.raises(RuntimeError, match="abandoned"):
        next(first)
    assert sum(len(res) for _, res in second) == 5
    assert pool.map(poses[:0]) == []
    pool.close()
    with pytest.raises(RuntimeError, match="closed"):
        pool.map(poses)


def test_exception_in_a_worker_reaches_the_caller(mug):
    # Rows of 6 numbers bypass validation (private entry) and break the trial itself.
    with TrialPool(mug, workers=2) as pool:
        with pytest.raises(ValueError, match="unpack") as info:
            pool._map(np.zeros((4, 6)), False, None)
        assert "in the grasp-trial worker process" in str(info.value.__cause__)
        assert len(pool.map(np.array([[0, 0, 0.3, 1, 0, 0, 0.0]]), progress=False)) == 1


# --------------------------------------------------------------------------- never hang

SCRIPT = textwrap.dedent("""\
    import graspdens as gd
    from graspdens.grasp import GraspSimulator
    sim = GraspSimulator("mug")
    poses = gd.grasp.initial_density("mug").sample({n}, seed=0)
    res = sim.trials(poses, workers=2, progress=False, chunksize=4)
    print("RESULT", len(res), repr(sum(r.epsilon for r in res)), sum(r.success for r in res))
    """)


@pytest.mark.parametrize("how", ["file", "stdin", "dash-c", "interactive"])
def test_unguarded_scripts_run(how, tmp_path, serial):
    """No ``if __name__ == "__main__":`` guard anywhere, the case that used to hang."""
    n = 12
    code = SCRIPT.format(n=n)
    script = tmp_path / "unguarded.py"
    script.write_text(code)
    args, stdin = {"file": ([str(script)], None), "stdin": (["-"], code),
                   "dash-c": (["-c", code], None), "interactive": (["-i", "-q"], code)}[how]
    out = subprocess.run([sys.executable, *args], input=stdin, capture_output=True, text=True,
                         timeout=SCRIPT_TIMEOUT, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    line = next(s for s in out.stdout.replace(">>> ", "").splitlines() if s.startswith("RESULT"))
    want = serial[:n]
    assert line.split() == ["RESULT", str(n), repr(sum(r.epsilon for r in want)),
                            str(sum(r.success for r in want))]


# --------------------------------------------------------------------------- dead workers

def test_killed_worker_costs_only_a_retry(mug, poses, serial, tmp_path, monkeypatch):
    monkeypatch.setenv(CRASH_AT_ENV, "23")
    monkeypatch.setenv(CRASH_ONCE_ENV, str(tmp_path / "crashed"))
    with TrialPool(mug, workers=2, chunksize=8) as pool:
        with pytest.warns(WorkerDiedWarning, match=r"exit code 86\) holding poses 16\.\.23"):
            got = pool.map(poses, progress=False)
    _same(got, serial)
    assert (tmp_path / "crashed").exists()       # a worker did die at pose 23


def test_pose_that_kills_every_worker_is_named(mug, poses, monkeypatch):
    monkeypatch.setenv(CRASH_AT_ENV, "37")
    with TrialPool(mug, workers=2, chunksize=8) as pool:
        with pytest.raises(WorkerCrashError, match=r"poses 32\.\.39.*pose 37 killed it too"), \
                pytest.warns(WorkerDiedWarning):
            pool.map(poses, progress=False)
        monkeypatch.delenv(CRASH_AT_ENV)
        # Replacement workers start with the hook off: the pool is still usable.
        got = pool.map(poses[:10], progress=False)
    assert [r.reason for r in got] == [r.reason for r in pool.sim.trials(poses[:10], workers=1,
                                                                        progress=False)]


@pytest.mark.filterwarnings("ignore::graspdens.grasp.parallel.WorkerDiedWarning")
def test_workers_that_cannot_start_fail_fast(mug, poses, monkeypatch):
    monkeypatch.setenv("PYTHONHOME", "/nonexistent")   # the worker interpreter cannot boot
    with TrialPool(mug, workers=2) as pool:
        with pytest.raises(WorkerCrashError, match="fail to start.*while starting"):
            pool.map(poses[:10], progress=False)


@linux_only
@pytest.mark.filterwarnings("ignore::graspdens.grasp.parallel.WorkerDiedWarning")
def test_worker_killed_from_outside(mug, poses, serial):
    with TrialPool(mug, workers=2, chunksize=3) as pool:
        out = [None] * N
        for k, (start, res) in enumerate(pool.imap(poses, progress=False)):
            if k == 0:
                victim = pool.pids[0]
                os.kill(victim, signal.SIGKILL)          # as the OOM killer would
            out[start:start + len(res)] = res
        assert victim not in pool.pids
        assert not _alive(victim)
    _same(out, serial)


def test_early_break_then_reuse(mug, poses, serial):
    with TrialPool(mug, workers=2, chunksize=5) as pool:
        before = pool.pids
        for _ in pool.imap(poses, progress=False):
            break                  # both workers hold chunks still: dropping the loop stops them
        assert pool.pids == [] and not any(_alive(p) for p in before)
        _same(pool.map(poses, progress=False), serial)      # fresh workers take over


# --------------------------------------------------------------------------- no orphans

LONG_RUN = textwrap.dedent("""\
    import signal
    import sys
    # Ctrl-C must reach the script as in a terminal even when the tests themselves run in the
    # background: a non-interactive shell starts background jobs with SIGINT ignored, children
    # inherit that, and Python then installs no KeyboardInterrupt handler.
    signal.signal(signal.SIGINT, signal.default_int_handler)
    import graspdens as gd
    from graspdens.grasp import GraspSimulator
    from graspdens.grasp.parallel import TrialPool
    sim = GraspSimulator("mug")
    poses = gd.grasp.initial_density("mug").sample(50000, seed=0)
    pool = TrialPool(sim, workers=2, chunksize=20)
    for k, _ in enumerate(pool.imap(poses, progress=False)):
        if k == 0:
            print("PIDS", *pool.pids, flush=True)
    """)


def _start_long_run(tmp_path):
    script = tmp_path / "long_run.py"
    script.write_text(LONG_RUN)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, start_new_session=True)
    line = proc.stdout.readline()
    assert line.startswith("PIDS"), proc.stderr.read() if proc.poll() is not None else line
    return proc, [int(p) for p in line.split()[1:]]


@linux_only
def test_ctrl_c_stops_and_reaps_workers(tmp_path):
    proc, pids = _start_long_run(tmp_path)
    assert len(pids) == 2 and all(_alive(p) for p in pids)
    os.killpg(proc.pid, signal.SIGINT)       # Ctrl-C in a terminal: the whole process group
    _, err = proc.communicate(timeout=SCRIPT_TIMEOUT)
    assert "KeyboardInterrupt" in err
    assert not any(_alive(p) for p in pids)  # the parent reaped them before exiting


@linux_only
def test_workers_exit_when_parent_is_killed(tmp_path):
    proc, pids = _start_long_run(tmp_path)
    proc.kill()                              # no chance to clean up: workers see their pipe close
    proc.communicate(timeout=SCRIPT_TIMEOUT)
    deadline = time.monotonic() + SCRIPT_TIMEOUT
    while any(_alive(p) for p in pids) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert not any(_alive(p) for p in pids)


# --------------------------------------------------------------------------- Ray

def test_ray_actor_death_is_retried(mug, poses, serial, tmp_path, monkeypatch):
    ray = pytest.importorskip("ray")
    monkeypatch.setenv(CRASH_AT_ENV, "13")
    monkeypatch.setenv(CRASH_ONCE_ENV, str(tmp_path / "crashed"))
    ray.init(num_cpus=2, include_dashboard=False, log_to_driver=False, ignore_reinit_error=True)
    try:
        with TrialPool(mug, workers=2, executor="ray", chunksize=5) as pool, \
                pytest.warns(WorkerDiedWarning) as died:
            got = pool.map(poses[:30], progress=False)
        # The actor held up to two chunks (two in flight per actor): each was retried.
        assert any("holding poses 10..14" in str(w.message) for w in died)
    finally:
        ray.shutdown()
    assert (tmp_path / "crashed").exists()
    _same(got, serial[:30])
