//! The default cutoff's accuracy promise (issue 10): on the benchmark configuration the
//! truncated tree evaluation is within 1 % of the exact linear sum wherever the density is at
//! least 1 % of its maximum.

use graspdens_core::rng::Rng;
use graspdens_core::*;

/// `n` SE(3) particles uniform in a 0.2 m cube with uniform orientations.
fn cube_rows(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng::stream(seed, 0);
    let mut rows = Vec::with_capacity(7 * n);
    for _ in 0..n {
        rows.extend([0.0; 3].map(|_| 0.2 * rng.uniform() - 0.1));
        rows.extend(Quaternion::sample_uniform(&mut rng));
    }
    rows
}

#[test]
fn default_cutoff_keeps_relative_error_below_one_percent_above_one_percent_of_the_max() {
    let (st, sr) = (0.005, 0.3);
    let kernel = Kernel::new(KernelKind::Gaussian, st, sr, kernel::DEFAULT_CUTOFF).unwrap();
    let d = SE3Density::from_rows(&cube_rows(10_000, 0), None, kernel).unwrap();
    // Points near particles (the density's own draws) and in the kernels' tails (draws from the
    // same particles with 1.5× and 2× wider kernels), where many dropped tails add up.
    let mut points = d.sample(1000, 1).unwrap();
    for (k, f) in [1.5, 2.0].into_iter().enumerate() {
        let wide =
            Kernel::new(KernelKind::Gaussian, f * st, f * sr, kernel::DEFAULT_CUTOFF).unwrap();
        points.extend(d.with_kernel(wide).sample(2000, 2 + k as u64).unwrap());
    }
    let exact = d.evaluate(&points, EvalMethod::Linear, false).unwrap();
    let tree = d.evaluate(&points, EvalMethod::Tree, false).unwrap();
    let max = exact.iter().cloned().fold(0.0, f64::max);
    let mut checked = 0;
    for (e, t) in exact.iter().zip(&tree) {
        // Truncation only drops non-negative terms: the tree never over-estimates (to rounding).
        assert!(*t <= e * (1.0 + 1e-12), "tree {t} above exact {e}");
        if *e >= 0.01 * max {
            checked += 1;
            assert!(
                (e - t) / e <= 0.01,
                "relative error {} at density {e} (max {max})",
                (e - t) / e
            );
        }
    }
    // The test means something only if the tails are well represented.
    assert!(
        checked > 2000,
        "only {checked} points above 1 % of the maximum"
    );
}
