"""Densities on SE(3) and R³×S²: properties against theory and an independent numpy reference."""
from __future__ import annotations

import numpy as np
import pytest
from scipy.special import iv, ive

import graspdens as gd
from graspdens import _core
from graspdens.density import MAX_BYTES, MAX_ROWS


def random_quats(n, rng):
    q = rng.standard_normal((n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def random_dirs(n, rng):
    v = rng.standard_normal((n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def se3_particles(n, rng, half=0.1):
    return np.concatenate([rng.uniform(-half, half, (n, 3)), random_quats(n, rng)], axis=1)


def r3s2_particles(n, rng, half=0.1):
    return np.concatenate([rng.uniform(-half, half, (n, 3)), random_dirs(n, rng)], axis=1)


# ---------------------------------------------------------------- an independent reference
def reference_density(particles, weights, st, sr, queries):
    """Normalised Gaussian × antipodal vMF written from the thesis' formulas (Eq. 2.8–2.20)
    with scipy's Bessel function; shares nothing with the Rust core."""
    dim = particles.shape[1] - 3
    if dim == 4:
        k = 1 / (1 - np.cos(sr / 2))
        c = k / (4 * np.pi**2 * iv(1, k)) if k < 700 else np.exp(np.log(k) - np.log(4 * np.pi**2) - np.log(ive(1, k)) - k)
    else:
        k = 1 / (1 - np.cos(sr))
        c = k / (2 * np.pi * (np.exp(k) - np.exp(-k)))
    w = weights / weights.sum()
    d2 = ((queries[:, None, :3] - particles[None, :, :3]) ** 2).sum(-1)
    dots = queries[:, 3:] @ particles[:, 3:].T
    gauss = (2 * np.pi * st**2) ** -1.5 * np.exp(-d2 / (2 * st**2))
    vmf = c * (np.exp(k * dots) + np.exp(-k * dots)) / 2
    return (gauss * vmf) @ w


@pytest.mark.parametrize("cls,make,sr", [(gd.SE3Density, se3_particles, 0.5), (gd.R3S2Density, r3s2_particles, 0.4)])
def test_matches_independent_reference(cls, make, sr):
    rng = np.random.default_rng(0)
    parts = make(300, rng)
    w = rng.uniform(0.1, 1.0, 300)
    d = cls(parts, w, position_bandwidth=0.02, orientation_bandwidth=sr)
    queries = d.sample(500, seed=1)
    ref = reference_density(parts, w, 0.02, sr, queries)
    got = d.evaluate(queries, normalized=True, method="linear")
    np.testing.assert_allclose(got, ref, rtol=1e-10)
    # Unnormalised values differ by the constant factor only (Eq. 2.12).
    un = d.evaluate(queries, method="linear")
    np.testing.assert_allclose(un * np.exp(d.log_normalizer), ref, rtol=1e-10)


def test_bessel_against_scipy():
    for x in [1e-6, 0.3, 1.0, 7.5, 19.999, 20.0, 20.001, 55.0, 1e3, 1e5]:
        assert _core.bessel_i1e(x) == pytest.approx(ive(1, x), rel=1e-13)


# ---------------------------------------------------------------- normalisation by Monte Carlo
@pytest.mark.parametrize("kernel", ["gaussian", "nuklei"])
@pytest.mark.parametrize("space", ["se3", "r3s2"])
def test_normalised_kernel_integrates_to_one(kernel, space):
    """∫ K = 1 over R³ × S³ (area 2π²) or R³ × S² (area 4π), estimated with uniform draws in a box
    × the sphere; tolerance from the estimator's own standard error."""
    rng = np.random.default_rng(7)
    st, half, n = 0.01, 0.05, 400_000
    if space == "se3":
        mu = np.array([[0.0, 0.0, 0.0, 0.5, 0.5, -0.5, 0.5]])
        d = gd.SE3Density(mu, position_bandwidth=st, orientation_bandwidth=1.0, kernel=kernel)
        ori, area = random_quats(n, rng), 2 * np.pi**2
    else:
        mu = np.array([[0.0, 0.0, 0.0, 0.0, 0.6, 0.8]])
        d = gd.R3S2Density(mu, position_bandwidth=st, orientation_bandwidth=0.7, kernel=kernel)
        ori, area = random_dirs(n, rng), 4 * np.pi
    pts = np.concatenate([rng.uniform(-half, half, (n, 3)), ori], axis=1)
    v = d.evaluate(pts, normalized=True, method="linear") * (2 * half) ** 3 * area
    est, se = v.mean(), v.std(ddof=1) / np.sqrt(n)
    # Nuklei's kernel is normalised with the exact exponential but evaluated with its fast one
    # (≤ 1e-3 relative): allow for that on top of sampling noise.
    slack = 1e-3 if kernel == "nuklei" else 0.0
    assert abs(est - 1.0) < 5 * se + slack, f"{est} ± {se}"


# ---------------------------------------------------------------- sampling statistics
def test_sample_position_moments_match_the_mixture():
    rng = np.random.default_rng(1)
    parts = se3_particles(50, rng)
    w = rng.uniform(0.0, 1.0, 50)
    st = 0.01
    d = gd.SE3Density(parts, w, position_bandwidth=st, orientation_bandwidth=0.3)
    n = 200_000
    s = d.sample(n, seed=3)[:, :3]
    wn = w / w.sum()
    mean = wn @ parts[:, :3]
    cov = st**2 * np.eye(3) + (parts[:, :3] - mean).T @ np.diag(wn) @ (parts[:, :3] - mean)
    se = np.sqrt(np.diag(cov) / n)
    assert np.all(np.abs(s.mean(0) - mean) < 5 * se)
    # Variance: standard error ≈ σ² √(2/n) for near-Gaussian marginals; the mixture has heavier
    # structure, so use the sample's own fourth moment.
    dev = s - s.mean(0)
    var_se = np.sqrt(((dev**2 - (dev**2).mean(0)) ** 2).mean(0) / n)
    assert np.all(np.abs((dev**2).mean(0) - np.diag(cov)) < 5 * var_se)


def mean_abs_cosine(k, p):
    """E|μ·x| for x ~ vMF(μ, κ) on S^{p−1}: the cosine W has density ∝ e^{κw}(1 − w²)^{(p−3)/2}
    on [−1, 1] (Wood 1994); integrated numerically, independently of the sampler."""
    from scipy.integrate import quad

    f = lambda w: np.exp(k * (w - 1)) * (1 - w * w) ** ((p - 3) / 2)  # noqa: E731
    z = quad(f, -1, 1, limit=200)[0]
    return quad(lambda w: abs(w) * f(w), -1, 1, limit=200, points=[0.0])[0] / z


@pytest.mark.parametrize("sr", [0.2, 0.6, 1.5, 3.0])
def test_sample_orientation_mean_resultant_length(sr):
    """E|μ·x| against theory; for concentrated kernels it is the vMF mean resultant length
    A_p(κ) = I_{p/2}(κ)/I_{p/2−1}(κ) (S³: I₂/I₁; S²: coth κ − 1/κ)."""
    n = 200_000
    q = np.array([0.2, -0.4, 0.8, 0.4]) / np.linalg.norm([0.2, -0.4, 0.8, 0.4])
    d = gd.SE3Density(np.concatenate([[0, 0, 0], q])[None], position_bandwidth=0.01, orientation_bandwidth=sr)
    dots = np.abs(d.sample(n, seed=4)[:, 3:] @ q)
    k = d.kappa
    assert abs(dots.mean() - mean_abs_cosine(k, 4)) < 5 * dots.std() / np.sqrt(n)
    if k > 20:
        assert mean_abs_cosine(k, 4) == pytest.approx(ive(2, k) / ive(1, k), rel=1e-6)
    signs = np.sign(d.sample(n, seed=5)[:, 3:] @ q)
    assert abs(signs.mean()) < 5 / np.sqrt(n)  # both antipodal lobes are drawn

    v = np.array([0.0, 0.6, 0.8])
    s = gd.R3S2Density(np.concatenate([[0, 0, 0], v])[None], position_bandwidth=0.01, orientation_bandwidth=sr)
    dots = np.abs(s.sample(n, seed=6)[:, 3:] @ v)
    k = s.kappa
    assert abs(dots.mean() - mean_abs_cosine(k, 3)) < 5 * dots.std() / np.sqrt(n)
    if k > 20:
        assert mean_abs_cosine(k, 3) == pytest.approx(1 / np.tanh(k) - 1 / k, rel=1e-6)


def test_bandwidth_angle_convention():
    """Unnormalised kernel falls to e⁻¹ at the bandwidth angle (Nuklei's convention, SPEC §9)."""
    sr = 0.3
    d = gd.SE3Density([[0, 0, 0, 1, 0, 0, 0]], position_bandwidth=0.01, orientation_bandwidth=sr)
    rotated = [0, 0, 0, np.cos(sr / 2), 0, 0, np.sin(sr / 2)]
    far_lobe = np.exp(-2 * d.kappa * np.cos(sr / 2))
    assert d.evaluate(rotated)[0] == pytest.approx(np.exp(-1) * (1 + far_lobe), rel=1e-12)
    s = gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=0.01, orientation_bandwidth=sr)
    assert s.evaluate([0, 0, 0, np.sin(sr), 0, np.cos(sr)])[0] == pytest.approx(np.exp(-1), rel=1e-6)


# ---------------------------------------------------------------- kd-tree vs linear
@pytest.mark.parametrize("cls,make", [(gd.SE3Density, se3_particles), (gd.R3S2Density, r3s2_particles)])
@pytest.mark.parametrize("kernel", ["gaussian", "nuklei"])
def test_kdtree_within_documented_bound(cls, make, kernel):
    rng = np.random.default_rng(2)
    d = cls(make(20_000, rng), rng.uniform(0, 1, 20_000), position_bandwidth=0.005, orientation_bandwidth=0.3,
            kernel=kernel)
    q = np.concatenate([d.sample(3000, seed=1), make(1000, rng)])
    exact = d.evaluate(q, method="linear")
    tree = d.evaluate(q, method="kdtree")
    auto = d.evaluate(q)
    np.testing.assert_array_equal(tree, auto)
    rounding = 1e-12 * exact  # the tree sums in another order
    assert np.all(tree <= exact + rounding)
    assert np.all(exact - tree <= d.truncation_bound + rounding)
    if kernel == "gaussian":
        assert d.truncation_bound == pytest.approx(2 * np.exp(-d.cutoff**2 / 2))
        # a tighter cutoff gives a tighter bound, still honoured
        tight = d.with_bandwidths(cutoff=6.0)
        assert np.all(exact - tight.evaluate(q, method="kdtree") <= tight.truncation_bound + rounding)
    else:
        np.testing.assert_allclose(tree, exact, rtol=1e-12, atol=1e-300)


# ---------------------------------------------------------------- Nuklei golden file
def test_nuklei_golden_file(shared_data):
    p1 = gd.io.read_nuklei_txt(shared_data / "nuklei" / "points1.txt")
    p2 = gd.io.read_nuklei_txt(shared_data / "nuklei" / "points2.txt")
    want = np.loadtxt(shared_data / "nuklei" / "kde_evaluate.output")
    # Nuklei's bandwidth 40 mm = 0.04 m; the triangular kernel is scale-free so values agree.
    d = gd.SE3Density(p1, position_bandwidth=0.040, orientation_bandwidth=0.4, kernel="nuklei")
    for method in ("linear", "kdtree"):
        got = d.evaluate(p2, method=method)
        np.testing.assert_allclose(got, want, rtol=1e-4)


# ---------------------------------------------------------------- determinism and threads
def test_identical_results_for_any_thread_count():
    rng = np.random.default_rng(3)
    d = gd.SE3Density(se3_particles(5000, rng), position_bandwidth=0.005, orientation_bandwidth=0.3)
    poses = np.tile(gd.IDENTITY_POSE, (50, 1))
    poses[:, :3] += rng.normal(0, 0.003, (50, 3))

    def run():
        s = d.sample(30_000, seed=11)
        return s, d.evaluate(s), gd.cross_correlation(d, d, poses, n_samples=300, seed=2), d.resample(100, seed=5).particles

    gd.set_num_threads(1)
    assert gd.num_threads() == 1
    one = run()
    gd.set_num_threads(2)
    two = run()
    for a, b in zip(one, two):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(d.sample(10, seed=11), d.sample(10, seed=12))


# ---------------------------------------------------------------- resampling and transforms
def test_systematic_resampling():
    rng = np.random.default_rng(4)
    w = rng.uniform(0, 1, 200) ** 3
    d = gd.SE3Density(se3_particles(200, rng), w, position_bandwidth=0.01, orientation_bandwidth=0.3)
    n = 10_000
    r = d.resample(n, seed=1)
    assert len(r) == n and np.allclose(r.weights, 1 / n)
    # Systematic resampling: every particle appears floor(n w) or ceil(n w) times.
    counts = np.array([np.sum(np.all(r.particles == p, axis=1)) for p in d.particles])
    expected = n * d.weights
    assert np.all(counts >= np.floor(expected) - 1e-9) and np.all(counts <= np.ceil(expected) + 1e-9)
    assert r.position_bandwidth == d.position_bandwidth


def test_transformed_is_the_pushforward():
    rng = np.random.default_rng(5)
    d = gd.SE3Density(se3_particles(100, rng), position_bandwidth=0.01, orientation_bandwidth=0.3)
    pose = np.array([0.1, -0.2, 0.3, *gd.conventions.quat_from_axis_angle([1, 2, 3], 0.8)])
    x = d.sample(200, seed=1)
    moved = np.concatenate([gd.conventions.transform_points(pose, x[:, :3]),
                            gd.conventions.quat_multiply(pose[3:], x[:, 3:])], axis=1)
    np.testing.assert_allclose(d.transformed(pose).evaluate(moved), d.evaluate(x), rtol=1e-9)
    s = gd.R3S2Density(r3s2_particles(100, rng), position_bandwidth=0.01, orientation_bandwidth=0.3)
    y = s.sample(200, seed=2)
    r = gd.conventions.matrix_from_quat(pose[3:])
    moved = np.concatenate([y[:, :3] @ r.T + pose[:3], y[:, 3:] @ r.T], axis=1)
    np.testing.assert_allclose(s.transformed(pose).evaluate(moved), s.evaluate(y), rtol=1e-9)


# ---------------------------------------------------------------- files
@pytest.mark.parametrize("cls,make", [(gd.SE3Density, se3_particles), (gd.R3S2Density, r3s2_particles)])
def test_save_load_round_trips_exactly(tmp_path, cls, make):
    import pickle

    rng = np.random.default_rng(6)
    d = cls(make(500, rng), rng.uniform(0, 1, 500), position_bandwidth=0.007, orientation_bandwidth=0.25, cutoff=5.0)
    path = d.save(tmp_path / "d.npz")
    e = gd.load_density(path)
    assert type(e) is cls
    np.testing.assert_array_equal(e.particles, d.particles)
    np.testing.assert_array_equal(e.weights, d.weights)
    assert (e.position_bandwidth, e.orientation_bandwidth, e.kernel, e.cutoff) == \
        (d.position_bandwidth, d.orientation_bandwidth, d.kernel, d.cutoff)
    q = d.sample(100, seed=1)
    np.testing.assert_array_equal(e.evaluate(q), d.evaluate(q))
    np.testing.assert_array_equal(e.sample(100, seed=3), d.sample(100, seed=3))
    f = pickle.loads(pickle.dumps(d))
    np.testing.assert_array_equal(f.particles, d.particles)
    assert cls.load(path).kernel == d.kernel
    assert not list(tmp_path.glob("*.tmp"))


def test_load_errors(tmp_path):
    with pytest.raises(FileNotFoundError):
        gd.load_density(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="not a readable"):
        gd.load_density(bad)
    other = tmp_path / "other.npz"
    np.savez(other, x=np.zeros(3))
    with pytest.raises(ValueError, match="not a graspdens density"):
        gd.load_density(other)
    d = gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match="holds a R3S2Density"):
        gd.SE3Density.load(d.save(tmp_path / "s.npz"))


# ---------------------------------------------------------------- bad input
ONE = [[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]]


@pytest.mark.parametrize("particles,weights,kw,exc,match", [
    ([[np.nan, 0, 0, 1, 0, 0, 0]], None, {}, ValueError, r"particles\[0\] has a non-finite position"),
    ([[0, 0, 0, 1, 0, 0]], None, {}, ValueError, r"shape \(n, 7\)"),
    (np.zeros((2, 7, 1)), None, {}, ValueError, r"shape \(n, 7\)"),
    ([[0, 0, 0, 2, 0, 0, 0]], None, {}, ValueError, "non-unit quaternion"),
    ([[0, 0, 0, 0, 0, 0, 0]], None, {}, ValueError, "non-unit quaternion"),
    ([[0, 0, 0, np.nan, 0, 0, 0]], None, {}, ValueError, "non-finite quaternion"),
    (np.zeros((0, 7)), None, {}, ValueError, "at least one particle"),
    (ONE, [-1.0], {}, ValueError, r"weights\[0\] is negative"),
    (ONE, [0.0], {}, ValueError, "positive finite sum"),
    (ONE, [np.inf], {}, ValueError, "not finite"),
    (ONE, [1.0, 2.0], {}, ValueError, r"weights must have shape \(1,\)"),
    (ONE, None, {"position_bandwidth": 0.0}, ValueError, "position_bandwidth must lie in"),
    (ONE, None, {"position_bandwidth": -1.0}, ValueError, "position_bandwidth must lie in"),
    (ONE, None, {"orientation_bandwidth": -0.1}, ValueError, "orientation_bandwidth must lie in"),
    (ONE, None, {"orientation_bandwidth": 4.0}, ValueError, "orientation_bandwidth must lie in"),
    (ONE, None, {"orientation_bandwidth": np.nan}, ValueError, "orientation_bandwidth must lie in"),
    (ONE, None, {"kernel": "epanechnikov"}, ValueError, "kernel must be"),
    (ONE, None, {"kernel": 3}, TypeError, "kernel must be a str"),
    ([["a", "b", "c", "d", "e", "f", "g"]], None, {}, TypeError, "particles must be an array of real numbers"),
    (ONE, None, {"position_bandwidth": "wide"}, TypeError, "position_bandwidth must be a real number"),
])
def test_bad_input_raises_precise_errors(particles, weights, kw, exc, match):
    args = {"position_bandwidth": 0.01, "orientation_bandwidth": 0.3} | kw
    with pytest.raises(exc, match=match):
        gd.SE3Density(particles, weights, **args)


def test_bad_queries_and_arguments():
    d = gd.SE3Density(ONE, position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match=r"points\[1\] has a non-unit quaternion"):
        d.evaluate([[0, 0, 0, 1, 0, 0, 0], [0, 0, 0, 0.5, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"points\[0\] has a non-finite position"):
        d.evaluate([[np.inf, 0, 0, 1, 0, 0, 0]])
    with pytest.raises(ValueError, match=r"shape \(n, 7\)"):
        d.evaluate(np.zeros((3, 6)))
    with pytest.raises(ValueError, match="method must be"):
        d.evaluate(ONE, method="fast")
    with pytest.raises(TypeError, match="seed must be an int"):
        d.sample(3, seed=1.5)
    with pytest.raises(ValueError, match="seed must be in"):
        d.sample(3, seed=-1)
    with pytest.raises(ValueError, match="n must be >= 0"):
        d.sample(-3)
    with pytest.raises(ValueError, match="resample needs n >= 1"):
        d.resample(0)
    with pytest.raises(ValueError, match="non-unit quaternion"):
        d.transformed([0, 0, 0, 1, 1, 0, 0])
    with pytest.raises(ValueError, match=r"shape \(7,\)"):
        d.transformed([0, 0, 0])
    s = gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match=r"points\[0\] has a non-unit direction"):
        s.evaluate([[0, 0, 0, 0, 0, 2]])
    with pytest.raises(TypeError, match="same space"):
        gd.cross_correlation(d, s, [gd.IDENTITY_POSE])
    assert d.sample(0).shape == (0, 7)
    assert d.evaluate(np.zeros((0, 7))).shape == (0,)


def test_quaternions_within_tolerance_are_accepted():
    q = np.array([1.0 + 3e-7, 0, 0, 0])
    d = gd.SE3Density([[0, 0, 0, *q]], position_bandwidth=0.01, orientation_bandwidth=0.3)
    np.testing.assert_allclose(np.linalg.norm(d.particles[0, 3:]), 1.0, atol=1e-15)


# ---------------------------------------------------------------- limits (issue 11)
TWO = [[0, 0, 0, 1, 0, 0, 0], [0.05, 0, 0, 0, 1, 0, 0]]
# n for which n × 7 × 8 wraps a 64-bit size to a small number.
WRAPPING_COUNT = 2635249153387078803


@pytest.mark.parametrize("n", [10**12, 2**61, WRAPPING_COUNT, 2**64 + 5, MAX_ROWS + 1])
def test_huge_counts_are_refused_before_allocation(n):
    from graspdens.correlation import cross_correlation, sample_cross_correlation

    d = gd.SE3Density(TWO, position_bandwidth=0.01, orientation_bandwidth=0.3)
    for call in (lambda: d.sample(n), lambda: d.resample(n),
                 lambda: sample_cross_correlation(d, d, n),
                 lambda: d.integrate_product(d, n_samples=n)):
        with pytest.raises(ValueError, match=f"n(_samples)? = {n} is too large"):
            call()
    with pytest.raises(ValueError, match=f"n_samples = {n} is too large"):
        cross_correlation(d, d, [[0, 0, 0, 1, 0, 0, 0]], n_samples=n)


def test_count_limit_by_bytes_names_the_largest_accepted_count():
    d = gd.SE3Density(TWO, position_bandwidth=0.01, orientation_bandwidth=0.3)
    largest = MAX_BYTES // 56   # 7 float64 per SE(3) row
    with pytest.raises(ValueError, match=f"56 bytes per row.*n <= {largest}"):
        d.sample(largest + 1)


@pytest.mark.parametrize("cls,row", [(gd.SE3Density, ONE[0]), (gd.R3S2Density, [0, 0, 0, 0, 0, 1])])
@pytest.mark.parametrize("bw", [dict(orientation_bandwidth=1.9e-8), dict(orientation_bandwidth=9.9e-5),
                                dict(orientation_bandwidth=3.2), dict(position_bandwidth=1e-160),
                                dict(position_bandwidth=0.9e-9), dict(position_bandwidth=1.1e9),
                                dict(position_bandwidth=1e300)])
def test_bandwidths_outside_the_exact_range_are_refused(cls, row, bw):
    args = dict(position_bandwidth=0.01, orientation_bandwidth=0.3) | bw
    (name, value), = bw.items()
    with pytest.raises(ValueError, match=rf"{name} must lie in \[.*\] (metres|radians)"):
        cls([row], **args)
    d = cls([row], position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match=f"{name} must lie in"):
        d.with_bandwidths(**bw)


@pytest.mark.parametrize("cls,row", [(gd.SE3Density, ONE[0]), (gd.R3S2Density, [0, 0, 0, 0, 0.6, 0.8])])
def test_smallest_bandwidths_peak_at_one_and_sample(cls, row):
    """At the edges of the accepted ranges the kernel still peaks at 1 at its own centre (both
    evaluation methods) and Wood's sampler terminates with draws within a few bandwidths."""
    (st, _), (sr, _) = _core.POSITION_BANDWIDTH_RANGE, _core.ORIENTATION_BANDWIDTH_RANGE
    d = cls([row], position_bandwidth=st, orientation_bandwidth=sr)
    for method in ("linear", "kdtree"):
        assert d.evaluate(row, method=method)[0] == pytest.approx(1.0, abs=1e-6)
    assert np.isfinite(d.evaluate(row, normalized=True)[0])
    s = d.sample(500, seed=1)
    assert np.abs(s[:, :3] - np.asarray(row)[:3]).max() < 10 * st
    cos = np.clip(np.abs(s[:, 3:] @ np.asarray(row)[3:]), 0, 1)
    angle = np.arccos(cos) * (2 if cls is gd.SE3Density else 1)
    assert angle.max() < 10 * sr


def test_transform_overflowing_positions_is_refused():
    d = gd.SE3Density([[1.5e308, 0, 0, 1, 0, 0, 0]], position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match="not finite"):
        d.transformed([1e308, 0, 0, 1, 0, 0, 0])
    s = gd.R3S2Density([[0, 1.2e308, 0, 0, 0, 1]], position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(ValueError, match="not finite"):
        s.transformed([0, 1e308, 0, 1, 0, 0, 0])


@pytest.mark.parametrize("bad", [np.array(TWO, dtype=complex), np.array(TWO).astype(str), [["0"] * 7] * 2,
                                 np.array(TWO, dtype=object).astype(str).astype(object), "0 0 0 1 0 0 0"])
def test_non_real_arrays_are_type_errors(bad):
    with pytest.raises(TypeError, match="particles must be an array of real numbers"):
        gd.SE3Density(bad, position_bandwidth=0.01, orientation_bandwidth=0.3)
    d = gd.SE3Density(TWO, position_bandwidth=0.01, orientation_bandwidth=0.3)
    with pytest.raises(TypeError, match="points must be an array of real numbers"):
        d.evaluate(bad)
    with pytest.raises(TypeError, match="weights must be an array of real numbers"):
        gd.SE3Density(TWO, np.array([1, 1j]), position_bandwidth=0.01, orientation_bandwidth=0.3)


def test_real_arrays_of_any_layout_agree_with_float64():
    p = np.array(TWO)
    ref = gd.SE3Density(p, position_bandwidth=0.01, orientation_bandwidth=0.3).evaluate(p)
    for layout in (p.astype(">f8"), np.asfortranarray(p), p.tolist(), np.array(p, dtype=object),
                   np.repeat(p, 2, axis=0)[::2]):
        d = gd.SE3Density(layout, position_bandwidth=0.01, orientation_bandwidth=0.3)
        np.testing.assert_array_equal(d.evaluate(layout), ref)


@pytest.mark.parametrize("bw", ["0.01", b"0.01", 0.01 + 0j, True, None, [0.01]])
def test_non_numeric_bandwidths_are_type_errors(bw):
    with pytest.raises(TypeError, match="position_bandwidth must be a real number"):
        gd.SE3Density(TWO, position_bandwidth=bw, orientation_bandwidth=0.3)
    with pytest.raises(TypeError, match="orientation_bandwidth must be a real number"):
        gd.R3S2Density([[0, 0, 0, 0, 0, 1]], position_bandwidth=0.01, orientation_bandwidth=bw)
    # NumPy scalars and 0-d arrays are numbers.
    d = gd.SE3Density(TWO, position_bandwidth=np.float32(0.01), orientation_bandwidth=np.array(0.3))
    assert d.position_bandwidth == pytest.approx(0.01)
