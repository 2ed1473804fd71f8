"""Fuzzing the public constructors and entry points (issue 11): hostile floats (NaN, ±inf, huge,
tiny, negative), wrong shapes, non-real dtypes and huge counts may only raise the documented
``ValueError``/``TypeError`` — never a panic, an abort, a hang or another exception — and
whatever is accepted agrees with the same data given cleanly (float64, C order).

Seeded (``derandomize=True``); a watchdog ends the process with a traceback if one example
hangs, so a hang fails the run instead of blocking it.
"""
from __future__ import annotations

import faulthandler

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import graspdens as gd
from graspdens.conventions import transform_points
from graspdens.correlation import cross_correlation, sample_cross_correlation
from graspdens.density import MAX_ROWS
from graspdens.grasp import ferrari_canny
from graspdens.pose import estimate_pose

DOCUMENTED = (ValueError, TypeError)
FUZZ = settings(derandomize=True, deadline=None, max_examples=100, database=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
SMALL_FUZZ = settings(FUZZ, max_examples=40)


@pytest.fixture(autouse=True)
def watchdog():
    """Kill the run (with every thread's traceback) if a test hangs: a hang inside Rust holds
    no Python frame a signal could interrupt, but faulthandler's thread still fires."""
    faulthandler.dump_traceback_later(120, exit=True)
    yield
    faulthandler.cancel_dump_traceback_later()


def attempt(f):
    """``f()``'s result, or the documented exception it raised (anything else propagates)."""
    try:
        return f()
    except DOCUMENTED as e:
        return e


# ----------------------------------------------------------------------------- strategies

HOSTILE_FLOATS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([0.0, -0.0, 1e-320, 1e-160, 1e-9, 1e-5, 1e-4, 0.01, 0.3, 1.0, np.pi, 3.2, 1e9, 1e200,
                     1e308, -1e-5, -0.3, np.nan, np.inf, -np.inf]),
)
# Scalars of every kind a user may pass where a number is expected.
HOSTILE_SCALARS = st.one_of(
    HOSTILE_FLOATS,
    st.integers(-3, 3),
    st.sampled_from(["0.01", b"0.3", None, True, 0.01 + 0j, [0.01], np.float32(0.01), np.array(0.3)]),
)
HUGE_COUNTS = st.sampled_from([10**12, 2**61, 2635249153387078803, 2**63, 2**64, 2**64 + 5, MAX_ROWS + 1])
COUNTS = st.one_of(st.integers(-3, 40), HUGE_COUNTS, st.sampled_from([2.0, "5", None, True, np.int64(3)]))
SEEDS = st.one_of(st.integers(0, 2**64 - 1), st.sampled_from([-1, 2**64, 1.5, "1", None]))
DTYPES = st.sampled_from(["float64", "float32", ">f8", "int64", "complex128", "object", "str", "fortran"])


def unit_rows(rng, n, cols):
    """``n`` valid rows: positions in a 0.1 m cube, unit orientations."""
    o = rng.standard_normal((n, cols - 3))
    o /= np.linalg.norm(o, axis=1, keepdims=True)
    return np.c_[rng.uniform(-0.05, 0.05, (n, 3)), o]


@st.composite
def row_arrays(draw, cols):
    """Particle/query arrays: valid rows, rows with hostile entries, wrong shapes, odd dtypes."""
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    n = draw(st.integers(0, 5))
    c = draw(st.sampled_from([cols, cols, cols, cols - 1, cols + 1]))
    a = unit_rows(rng, n, max(c, 4))[:, :c]
    if draw(st.booleans()) and a.size:
        idx = draw(st.integers(0, a.size - 1))
        a.flat[idx] = draw(HOSTILE_FLOATS)
    if draw(st.integers(0, 9)) == 0:
        a = a.reshape(-1) if draw(st.booleans()) else a[None]
    return cast(a, draw(DTYPES))


def cast(a, dtype):
    if dtype == "fortran":
        return np.asfortranarray(a)
    if dtype == "object":
        return a.astype(object)
    if dtype == "str":
        return a.astype(str)
    with np.errstate(invalid="ignore", over="ignore"):
        return a.astype(dtype)


def clean(a):
    return np.ascontiguousarray(np.asarray(a, dtype=np.float64))


def is_real(a) -> bool:
    return np.asarray(a).dtype.kind in "fiub"


CLASSES = st.sampled_from([(gd.SE3Density, 7), (gd.R3S2Density, 6)])


def density(cls, cols, n=6, seed=0, **kw):
    args = dict(position_bandwidth=0.01, orientation_bandwidth=0.3) | kw
    return cls(unit_rows(np.random.default_rng(seed), n, cols), **args)


# ----------------------------------------------------------------------------- densities

@FUZZ
@given(CLASSES, st.data())
def test_constructor(cls_cols, data):
    cls, cols = cls_cols
    particles = data.draw(row_arrays(cols))
    st_ = data.draw(HOSTILE_SCALARS)
    sr = data.draw(HOSTILE_SCALARS)
    kernel = data.draw(st.sampled_from(["gaussian", "nuklei", "Gaussian", 3, None]))
    cutoff = data.draw(st.one_of(st.just(4.0), HOSTILE_SCALARS))
    d = attempt(lambda: cls(particles, position_bandwidth=st_, orientation_bandwidth=sr, kernel=kernel,
                            cutoff=cutoff))
    if isinstance(d, Exception):
        return
    assert is_real(particles)
    ref = cls(clean(particles), position_bandwidth=float(st_), orientation_bandwidth=float(sr), kernel=kernel,
              cutoff=float(cutoff))
    np.testing.assert_array_equal(d.particles, ref.particles)
    v = d.evaluate(d.particles, method="linear")
    assert np.all(np.isfinite(v)) and np.all(v >= 0)
    # Every kernel peaks at its own centre: the value there is at least its weight's share.
    assert np.all(v >= d.weights * (1 - 1e-6))
    np.testing.assert_array_equal(v, ref.evaluate(ref.particles, method="linear"))


@FUZZ
@given(CLASSES, st.data())
def test_evaluate(cls_cols, data):
    cls, cols = cls_cols
    d = density(cls, cols, n=80)    # enough particles for the kd-tree under "auto"
    points = data.draw(row_arrays(cols))
    method = data.draw(st.sampled_from(["auto", "linear", "kdtree", "fast", 1]))
    normalized = data.draw(st.booleans())
    v = attempt(lambda: d.evaluate(points, method=method, normalized=normalized))
    if isinstance(v, Exception):
        return
    assert np.all(np.isfinite(v)) and np.all(v >= 0)
    np.testing.assert_array_equal(v, d.evaluate(clean(points), method=method, normalized=normalized))
    # The kd-tree stays within its truncation bound of the exact sum.
    exact = d.evaluate(clean(points), method="linear", normalized=normalized)
    bound = d.truncation_bound * (np.exp(d.log_normalizer) if normalized else 1.0)
    assert np.all(exact - v <= bound * (1 + 1e-9) + 1e-12 * exact)


@FUZZ
@given(CLASSES, COUNTS, SEEDS)
def test_sample_and_resample(cls_cols, n, seed):
    cls, cols = cls_cols
    d = density(cls, cols)
    s = attempt(lambda: d.sample(n, seed=seed))
    if not isinstance(s, Exception):
        assert s.shape == (int(n), cols) and np.all(np.isfinite(s))
        if seed is not None:    # None draws a fresh seed
            np.testing.assert_array_equal(s, d.sample(int(n), seed=int(seed)))
    r = attempt(lambda: d.resample(n, seed=seed))
    if not isinstance(r, Exception):
        assert len(r) == int(n) >= 1
        assert np.isin(r.particles, d.particles).all()


@FUZZ
@given(CLASSES, st.data())
def test_transformed(cls_cols, data):
    cls, cols = cls_cols
    far = data.draw(st.sampled_from([0.0, 1e300, 1.7e308]))
    d = density(cls, cols)
    if far:
        p = d.particles
        p[:, 0] += far
        d = cls(p, position_bandwidth=0.01, orientation_bandwidth=0.3)
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    q = rng.standard_normal(4)
    pose = np.r_[rng.uniform(-1, 1, 3), q / np.linalg.norm(q)]
    if data.draw(st.booleans()):
        pose[data.draw(st.integers(0, 6))] = data.draw(HOSTILE_FLOATS)
    pose = cast(pose, data.draw(DTYPES))
    moved = attempt(lambda: d.transformed(pose))
    if isinstance(moved, Exception):
        return
    assert np.all(np.isfinite(moved.particles))
    ref = clean(pose)
    ref[3:] /= np.linalg.norm(ref[3:])   # the core renormalises near-unit (e.g. float32) quaternions
    np.testing.assert_allclose(moved.positions, transform_points(ref, d.positions), rtol=1e-12, atol=1e-12)


@FUZZ
@given(CLASSES, st.data())
def test_with_bandwidths(cls_cols, data):
    cls, cols = cls_cols
    d = density(cls, cols)
    kw = {k: data.draw(HOSTILE_SCALARS) for k in data.draw(
        st.sets(st.sampled_from(["position_bandwidth", "orientation_bandwidth", "cutoff"])))}
    e = attempt(lambda: d.with_bandwidths(**kw))
    if isinstance(e, Exception):
        return
    ref = cls(d.particles, position_bandwidth=e.position_bandwidth, orientation_bandwidth=e.orientation_bandwidth,
              cutoff=e.cutoff)
    np.testing.assert_array_equal(e.evaluate(d.particles), ref.evaluate(d.particles))


@FUZZ
@given(CLASSES, st.data())
def test_cross_correlation(cls_cols, data):
    cls, cols = cls_cols
    f, g = density(cls, cols, seed=1), density(cls, cols, seed=2)
    poses = data.draw(row_arrays(7))
    n = data.draw(st.one_of(st.integers(-2, 30), HUGE_COUNTS, st.sampled_from([1.5, "3"])))
    normalized = data.draw(st.booleans())
    c = attempt(lambda: cross_correlation(f, g, poses, n_samples=n, seed=3, normalized=normalized))
    if not isinstance(c, Exception):
        assert np.all(np.isfinite(c)) and np.all(c >= 0)
        np.testing.assert_array_equal(c, cross_correlation(f, g, clean(poses), n_samples=int(n), seed=3,
                                                           normalized=normalized))
    s = attempt(lambda: sample_cross_correlation(f, g, n, seed=4))
    if not isinstance(s, Exception):
        assert s.shape == (int(n), 7) and np.all(np.isfinite(s))


# ----------------------------------------------------------------------------- pose search

INT_SETTINGS = ["steps", "model_points", "screen_points", "refine_steps", "anchors", "pool_size", "icp_iterations"]
REAL_SETTINGS = ["independent_fraction", "anneal_fraction", "saturation", "free_space_weight"]
PAIR_SETTINGS = ["temperature", "local_position", "local_orientation"]


@st.composite
def pose_settings(draw):
    """A few settings, each small and valid or hostile (never a valid but huge count)."""
    kw = {}
    for name in draw(st.sets(st.sampled_from(INT_SETTINGS + REAL_SETTINGS + PAIR_SETTINGS + ["verify"]),
                             max_size=3)):
        if name in INT_SETTINGS:
            kw[name] = draw(st.one_of(st.integers(-2, 12), HUGE_COUNTS, st.sampled_from([2.5, "4", True])))
        elif name in REAL_SETTINGS:
            kw[name] = draw(HOSTILE_SCALARS)
        elif name in PAIR_SETTINGS:
            kw[name] = draw(st.one_of(st.tuples(HOSTILE_SCALARS, HOSTILE_SCALARS),
                                      st.sampled_from([(0.1,), "ab", 0.1])))
        else:
            kw[name] = draw(st.sampled_from([True, False, 1, "yes"]))
    return kw


PLANE = gd.R3S2Density(np.c_[np.random.default_rng(5).uniform(-0.05, 0.05, (30, 2)), np.zeros(30),
                             np.tile([0.0, 0.0, 1.0], (30, 1))], position_bandwidth=0.01, orientation_bandwidth=0.3)


@SMALL_FUZZ
@given(pose_settings(), st.one_of(st.integers(-1, 3), HUGE_COUNTS, st.sampled_from([1.0, "2"])),
       st.sampled_from(["fast", "reference", "slow", None]))
def test_estimate_pose_options(kw, chains, method):
    kw.setdefault("steps", 5)
    kw.setdefault("refine_steps", 2)
    est = attempt(lambda: estimate_pose(PLANE, PLANE, chains=chains, method=method, seed=1, **kw))
    if isinstance(est, Exception):
        return
    assert est.pose.shape == (7,) and np.all(np.isfinite(est.pose))
    assert abs(np.linalg.norm(est.pose[3:]) - 1) < 1e-9


# ----------------------------------------------------------------------------- grasp quality

@FUZZ
@given(st.data())
def test_ferrari_canny(data):
    rng = np.random.default_rng(data.draw(st.integers(0, 2**32 - 1)))
    k = data.draw(st.integers(0, 4))
    normals = rng.standard_normal((k, 3))
    points = -0.05 * normals / np.maximum(np.linalg.norm(normals, axis=1, keepdims=True), 1e-300)
    if data.draw(st.booleans()) and k:
        (points if data.draw(st.booleans()) else normals).flat[data.draw(st.integers(0, 3 * k - 1))] = \
            data.draw(HOSTILE_FLOATS)
    points = cast(points, data.draw(DTYPES))
    friction = data.draw(st.one_of(HOSTILE_SCALARS, st.just(list(rng.uniform(0, 12, k)))))
    radius = data.draw(st.one_of(st.just(0.05), HOSTILE_SCALARS))
    edges = data.draw(st.one_of(st.integers(-1, 70), st.sampled_from([1000, 2**64, 8.0, "8"])))
    eps = attempt(lambda: ferrari_canny(points, normals, friction=friction, center=np.zeros(3), radius=radius,
                                        edges=edges))
    if isinstance(eps, Exception):
        return
    assert np.isfinite(eps)
    assert eps == ferrari_canny(clean(points), normals, friction=friction, center=[0.0, 0.0, 0.0],
                                radius=float(radius), edges=int(edges))
