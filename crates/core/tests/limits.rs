//! Counts and bandwidths at and beyond `graspdens_core::limits`: refused before any allocation,
//! and exact at the edges of the accepted ranges.

use graspdens_core::limits::{self, ORIENTATION_BANDWIDTH_RANGE, POSITION_BANDWIDTH_RANGE};
use graspdens_core::pose::{self, PoseSearch};
use graspdens_core::rotation::Pose;
use graspdens_core::*;

fn kernel<O: Orientation>(st: f64, sr: f64) -> Kernel<O> {
    Kernel::new(KernelKind::Gaussian, st, sr, kernel::DEFAULT_CUTOFF).unwrap()
}

fn se3(st: f64, sr: f64) -> SE3Density {
    let q = rotation::normalize4(&[0.5, 0.1, -0.7, 0.3]);
    SE3Density::from_rows(&[0.1, -0.2, 0.3, q[0], q[1], q[2], q[3]], None, kernel(st, sr)).unwrap()
}

/// `n` for which `n × 7 × 8` wraps a u64 to a small number (found by the fuzzing pass).
const WRAPPING: usize = 2_635_249_153_387_078_803;

#[test]
fn huge_counts_are_errors_that_name_the_count() {
    let d = se3(0.01, 0.3);
    for n in [WRAPPING, 1 << 61, 1_000_000_000_000, limits::MAX_ROWS + 1] {
        let e = d.sample(n, 1).unwrap_err();
        assert!(e.0.contains(&format!("n = {n}")), "{}", e.0);
        assert!(d.sample_indexed(n, 1).is_err());
        assert!(d.resample(n, 1).is_err());
        let id = [Pose::IDENTITY];
        let e = correlation::cross_correlation(&d, &d, &id, n, 1, EvalMethod::Auto, false)
            .unwrap_err();
        assert!(e.0.contains("n_samples"), "{}", e.0);
        assert!(correlation::integrate_product(&d, &d, n, 1, EvalMethod::Auto).is_err());
        assert!(correlation::sample_cross_correlation(&d, &d, n, 1).is_err());
    }
    // Just inside the byte budget is accepted by the check (not run: 8 GiB).
    assert!(limits::check_rows(limits::MAX_BYTES / 56, 56, "n").is_ok());
}

#[test]
fn bandwidths_outside_the_exact_range_are_refused_with_the_range() {
    let (lo_r, _) = ORIENTATION_BANDWIDTH_RANGE;
    let (lo_t, hi_t) = POSITION_BANDWIDTH_RANGE;
    for (st, sr) in [
        (0.01, 1.9e-8),
        (0.01, lo_r * 0.999),
        (1e-160, 0.3),
        (lo_t * 0.999, 0.3),
        (hi_t * 1.001, 0.3),
        (1e300, 0.3),
    ] {
        let e = Kernel::<Quaternion>::new(KernelKind::Gaussian, st, sr, 4.0).unwrap_err();
        assert!(e.0.contains("must lie in ["), "{}", e.0);
        assert!(Kernel::<Direction>::new(KernelKind::Nuklei, st, sr, 4.0).is_err());
    }
}

#[test]
fn smallest_bandwidths_still_peak_at_one_and_sample_near_the_particle() {
    let (st, sr) = (POSITION_BANDWIDTH_RANGE.0, ORIENTATION_BANDWIDTH_RANGE.0);
    let d = se3(st, sr);
    let row = d.rows();
    for m in [EvalMethod::Linear, EvalMethod::Tree] {
        let v = d.evaluate(&row, m, false).unwrap()[0];
        // Peak 1 + e^{−2κ}; the rounding of |μ·μ| costs at most κ·4ε ≈ 4e-7.
        assert!((v - 1.0).abs() < 1e-6, "{m:?}: {v}");
    }
    assert!(d.evaluate(&row, EvalMethod::Linear, true).unwrap()[0].is_finite());
    // The vMF sampler (chi-square proposal at this κ) terminates at κ = 8e8; draws lie within
    // a few σ of the particle.
    let s = d.sample(2000, 3).unwrap();
    let q = &row[3..];
    for r in s.chunks_exact(7) {
        let dot: f64 = (0..4).map(|k| r[3 + k] * q[k]).sum::<f64>().abs().min(1.0);
        let angle = 2.0 * dot.acos();
        assert!(angle < 10.0 * sr, "angle {angle}");
        let dist = ((r[0] - row[0]).powi(2) + (r[1] - row[1]).powi(2) + (r[2] - row[2]).powi(2)).sqrt();
        assert!(dist < 10.0 * st, "dist {dist}");
    }
    let s2 = R3S2Density::from_rows(&[0.0, 0.0, 0.0, 0.0, 0.6, 0.8], None, kernel(st, sr)).unwrap();
    let v = s2.evaluate(&s2.rows(), EvalMethod::Linear, false).unwrap()[0];
    assert!((v - 1.0).abs() < 1e-6, "S²: {v}");
    assert_eq!(s2.sample(100, 4).unwrap().len(), 600);
}

#[test]
fn a_transform_that_overflows_positions_is_refused() {
    let far = SE3Density::from_rows(&[1.5e308, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0], None, kernel(0.01, 0.3))
        .unwrap();
    let shift = Pose {
        t: [1e308, 0.0, 0.0],
        q: [1.0, 0.0, 0.0, 0.0],
    };
    let e = far.transformed(&shift).unwrap_err();
    assert!(e.0.contains("not finite"), "{}", e.0);
    assert!(far.transformed(&Pose::IDENTITY).is_ok());
}

#[test]
fn pose_search_names_a_too_small_model_not_a_derived_setting() {
    let k = kernel::<Direction>(0.01, 0.3);
    let one = R3S2Density::from_rows(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0], None, k).unwrap();
    let rows: Vec<f64> = (0..20).flat_map(|i| [0.01 * i as f64, 0.0, 0.0, 0.0, 0.0, 1.0]).collect();
    let scene = R3S2Density::from_rows(&rows, None, k).unwrap();
    let p = PoseSearch::fast(1, pose::diameter(&one), 0.01, 1);
    let e = pose::estimate_pose(&one, &scene, &p).unwrap_err();
    assert!(e.0.contains("the model has 1 particle"), "{}", e.0);
    assert!(!e.0.contains("local_position"), "{}", e.0);
    let stacked = R3S2Density::from_rows(&[0.0, 0.0, 0.0, 0.0, 0.0, 1.0].repeat(3), None, k).unwrap();
    let e = pose::estimate_pose(&stacked, &scene, &p).unwrap_err();
    assert!(e.0.contains("all lie at one point"), "{}", e.0);
    assert!(pose::vote_hypotheses(&one, &scene, &[0], 1).is_err());
}

#[test]
fn pose_search_counts_outside_their_range_are_refused() {
    let k = kernel::<Direction>(0.01, 0.3);
    let rows: Vec<f64> = (0..20).flat_map(|i| [0.01 * i as f64, 0.0, 0.0, 0.0, 0.0, 1.0]).collect();
    let m = R3S2Density::from_rows(&rows, None, k).unwrap();
    let base = PoseSearch::fast(m.len(), pose::diameter(&m), 0.01, 1);
    for p in [
        PoseSearch { chains: 0, ..base.clone() },
        PoseSearch { chains: 1 << 40, ..base.clone() },
        PoseSearch { steps: usize::MAX, ..base.clone() },
        PoseSearch { icp_iterations: 10_001, ..base.clone() },
    ] {
        let e = pose::estimate_pose(&m, &m, &p).unwrap_err();
        assert!(e.0.contains("must be an integer in ["), "{}", e.0);
    }
}
