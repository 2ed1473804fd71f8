//! Properties of densities checked against theory (integration tests of the public API).

use graspdens_core::correlation;
use graspdens_core::parallel;
use graspdens_core::rng::Rng;
use graspdens_core::rotation::{self, Pose};
use graspdens_core::*;
use std::f64::consts::PI;

fn se3(rows: &[f64], kind: KernelKind, st: f64, sr: f64) -> SE3Density {
    SE3Density::from_rows(
        rows,
        None,
        Kernel::new(kind, st, sr, kernel::DEFAULT_CUTOFF).unwrap(),
    )
    .unwrap()
}

/// Monte Carlo estimate of ∫ K over R³ × S^{D−1} with positions uniform in a cube of half-width
/// `h` and orientations uniform on the sphere of area `area`; returns (estimate, standard error).
fn integral<O: Orientation>(d: &Density<O>, h: f64, area: f64, n: usize, seed: u64) -> (f64, f64) {
    let mut rng = Rng::stream(seed, 0);
    let dim = 3 + O::DIM;
    let mut rows = Vec::with_capacity(n * dim);
    for _ in 0..n {
        rows.extend([
            h * (2.0 * rng.uniform() - 1.0),
            h * (2.0 * rng.uniform() - 1.0),
            h * (2.0 * rng.uniform() - 1.0),
        ]);
        let mut o = vec![0.0; O::DIM];
        O::write(&O::sample_uniform(&mut rng), &mut o);
        rows.extend(o);
    }
    let v = d.evaluate(&rows, EvalMethod::Linear, true).unwrap();
    let scale = (2.0 * h).powi(3) * area;
    let mean = v.iter().sum::<f64>() / n as f64;
    let var = v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n as f64 - 1.0);
    (scale * mean, scale * (var / n as f64).sqrt())
}

#[test]
fn normalised_kernels_integrate_to_one() {
    let q = rotation::normalize4(&[0.5, 0.1, -0.7, 0.3]);
    for kind in [KernelKind::Gaussian, KernelKind::Nuklei] {
        let d = se3(&[0.0, 0.0, 0.0, q[0], q[1], q[2], q[3]], kind, 0.01, 1.2);
        let (est, se) = integral(&d, 0.05, 2.0 * PI * PI, 400_000, 1);
        assert!(
            (est - 1.0).abs() < 5.0 * se + 2e-3,
            "{kind:?} SE(3): {est} ± {se}"
        );
        let s = R3S2Density::from_rows(
            &[0.0, 0.0, 0.0, 0.0, 0.6, 0.8],
            None,
            Kernel::new(kind, 0.01, 0.6, 4.0).unwrap(),
        )
        .unwrap();
        let (est, se) = integral(&s, 0.05, 4.0 * PI, 400_000, 2);
        assert!(
            (est - 1.0).abs() < 5.0 * se + 2e-3,
            "{kind:?} R3xS2: {est} ± {se}"
        );
    }
}

fn random_se3_rows(n: usize, half: f64, seed: u64) -> Vec<f64> {
    let mut rng = Rng::stream(seed, 0);
    let mut rows = Vec::new();
    for _ in 0..n {
        rows.extend([
            half * (2.0 * rng.uniform() - 1.0),
            half * (2.0 * rng.uniform() - 1.0),
            half * (2.0 * rng.uniform() - 1.0),
        ]);
        rows.extend(Quaternion::sample_uniform(&mut rng));
    }
    rows
}

#[test]
fn kdtree_agrees_with_linear_within_bound() {
    let rows = random_se3_rows(5000, 0.1, 3);
    let d = se3(&rows, KernelKind::Gaussian, 0.005, 0.3);
    let queries = d.sample(2000, 9).unwrap();
    let lin = d.evaluate(&queries, EvalMethod::Linear, false).unwrap();
    let tree = d.evaluate(&queries, EvalMethod::Tree, false).unwrap();
    let bound = d.kernel().truncation_bound();
    for (a, b) in lin.iter().zip(&tree) {
        assert!(
            b <= &(a + 1e-15) && a - b <= bound,
            "linear {a} tree {b} bound {bound}"
        );
    }
    let nk = se3(&rows, KernelKind::Nuklei, 0.005, 0.3);
    let lin = nk.evaluate(&queries, EvalMethod::Linear, false).unwrap();
    let tree = nk.evaluate(&queries, EvalMethod::Tree, false).unwrap();
    for (a, b) in lin.iter().zip(&tree) {
        assert!(
            (a - b).abs() <= 1e-12 * a.abs().max(1e-300),
            "nuklei: {a} vs {b}"
        );
    }
}

#[test]
fn results_do_not_depend_on_thread_count() {
    let rows = random_se3_rows(3000, 0.1, 4);
    let d = se3(&rows, KernelKind::Gaussian, 0.005, 0.3);
    let run = || {
        let s = d.sample(10_000, 42).unwrap();
        let v = d.evaluate(&s, EvalMethod::Auto, true).unwrap();
        let c = correlation::cross_correlation(
            &d,
            &d,
            &[Pose::IDENTITY],
            500,
            7,
            EvalMethod::Auto,
            false,
        )
        .unwrap();
        (s, v, c)
    };
    parallel::set_num_threads(1).unwrap();
    let one = run();
    parallel::set_num_threads(2).unwrap();
    let two = run();
    parallel::set_num_threads(0).unwrap();
    assert_eq!(one, two);
}

#[test]
fn sample_moments_match_the_kernel() {
    let q = rotation::normalize4(&[0.2, 0.9, -0.1, 0.3]);
    let (st, sr) = (0.02, 0.4);
    let d = se3(
        &[0.1, -0.2, 0.3, q[0], q[1], q[2], q[3]],
        KernelKind::Gaussian,
        st,
        sr,
    );
    let n = 200_000;
    let s = d.sample(n, 5).unwrap();
    let nf = n as f64;
    for (k, mu) in [0.1, -0.2, 0.3].iter().enumerate() {
        let m = s.chunks_exact(7).map(|r| r[k]).sum::<f64>() / nf;
        let v = s.chunks_exact(7).map(|r| (r[k] - mu).powi(2)).sum::<f64>() / nf;
        assert!((m - mu).abs() < 5.0 * st / nf.sqrt());
        assert!((v - st * st).abs() < 5.0 * st * st * (2.0 / nf).sqrt());
    }
    // E|μ·q| for the vMF on S³ is A₄(κ) = I₂(κ)/I₁(κ) (the antipodal sign does not change |μ·q|).
    let kappa = d.kernel().kappa;
    let series = |nu: i32, x: f64| {
        (0..80)
            .map(|k| (x / 2.0).powi(2 * k + nu) / (gamma(k + 1) * gamma(k + nu + 1)))
            .sum::<f64>()
    };
    let want = series(2, kappa) / series(1, kappa);
    let dots: Vec<f64> = s
        .chunks_exact(7)
        .map(|r| rotation::dot4(&q, &[r[3], r[4], r[5], r[6]]).abs())
        .collect();
    let mean = dots.iter().sum::<f64>() / nf;
    let sd = (dots.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / nf).sqrt();
    assert!(
        (mean - want).abs() < 5.0 * sd / nf.sqrt(),
        "{mean} vs {want}"
    );
}

fn gamma(n: i32) -> f64 {
    (1..n).map(|k| k as f64).product()
}

#[test]
fn resampling_preserves_the_weighted_mean() {
    let rows = random_se3_rows(1000, 0.1, 8);
    let mut rng = Rng::stream(1, 1);
    let w: Vec<f64> = (0..1000).map(|_| rng.uniform()).collect();
    let d = SE3Density::from_rows(
        &rows,
        Some(&w),
        Kernel::new(KernelKind::Gaussian, 0.01, 0.3, 4.0).unwrap(),
    )
    .unwrap();
    let r = d.resample(20_000, 3).unwrap();
    let mean = |d: &SE3Density| -> f64 {
        d.positions()
            .iter()
            .zip(d.weights())
            .map(|(p, w)| w * p[0])
            .sum()
    };
    // Systematic resampling error on a mean is O(1/n): within 0.2 / n · range.
    assert!(
        (mean(&d) - mean(&r)).abs() < 1e-4,
        "{} vs {}",
        mean(&d),
        mean(&r)
    );
}

#[test]
fn transformed_density_is_the_pushforward() {
    let rows = random_se3_rows(200, 0.1, 10);
    let d = se3(&rows, KernelKind::Gaussian, 0.01, 0.3);
    let x = Pose {
        t: [0.3, -0.1, 0.2],
        q: rotation::normalize4(&[0.7, 0.1, 0.5, -0.2]),
    };
    let moved = d.transformed(&x).unwrap();
    let pts = d.sample(300, 1).unwrap();
    let mut moved_pts = Vec::new();
    for r in pts.chunks_exact(7) {
        moved_pts.extend(x.apply(&[r[0], r[1], r[2]]));
        moved_pts.extend(rotation::qmul(&x.q, &[r[3], r[4], r[5], r[6]]));
    }
    let a = d.evaluate(&pts, EvalMethod::Linear, false).unwrap();
    let b = moved
        .evaluate(&moved_pts, EvalMethod::Linear, false)
        .unwrap();
    for (u, v) in a.iter().zip(&b) {
        assert!((u - v).abs() < 1e-9 * u.abs().max(1e-12));
    }
}

#[test]
fn bad_input_is_an_error_not_a_panic() {
    let k = Kernel::<Quaternion>::new(KernelKind::Gaussian, 0.01, 0.3, 4.0).unwrap();
    assert!(SE3Density::from_rows(&[], None, k).is_err());
    assert!(SE3Density::from_rows(&[0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0], None, k).is_err());
    assert!(SE3Density::from_rows(&[f64::NAN, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], None, k).is_err());
    assert!(SE3Density::from_rows(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], Some(&[-1.0]), k).is_err());
    assert!(SE3Density::from_rows(&[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], Some(&[0.0]), k).is_err());
    assert!(Kernel::<Quaternion>::new(KernelKind::Gaussian, 0.0, 0.3, 4.0).is_err());
    assert!(Kernel::<Quaternion>::new(KernelKind::Gaussian, 0.01, -0.3, 4.0).is_err());
}
