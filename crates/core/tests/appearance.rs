//! The colour appearance factor (`appearance.rs`) and its use in densities, cross-correlation
//! and pose scores.

use graspdens_core::appearance::{distance2, Appearance, ColourPair};
use graspdens_core::correlation;
use graspdens_core::pose::{self, Scoring};
use graspdens_core::rng::Rng;
use graspdens_core::rotation::{self, Pose};
use graspdens_core::*;

/// `n` random R³×S² rows in a cube of half-width `half` metres and random colour pairs.
fn random_rows(n: usize, half: f64, seed: u64) -> (Vec<f64>, Vec<ColourPair>) {
    let mut rng = Rng::stream(seed, 0);
    let mut rows = Vec::with_capacity(6 * n);
    let mut colours = Vec::with_capacity(n);
    for _ in 0..n {
        for _ in 0..3 {
            rows.push(half * (2.0 * rng.uniform() - 1.0));
        }
        let mut o = [0.0; 3];
        Direction::write(&Direction::sample_uniform(&mut rng), &mut o);
        rows.extend(o);
        let mut c = [0.0; 6];
        for v in c.iter_mut() {
            *v = rng.uniform();
        }
        colours.push(c);
    }
    (rows, colours)
}

fn coloured(rows: &[f64], colours: &[ColourPair], kind: KernelKind, sigma_c: f64) -> R3S2Density {
    let k = Kernel::new(kind, 0.01, 0.4, kernel::DEFAULT_CUTOFF).unwrap();
    R3S2Density::from_rows(rows, None, k)
        .unwrap()
        .with_appearance(Some(Appearance::new(colours.to_vec(), sigma_c).unwrap()))
        .unwrap()
}

#[test]
fn distance_ignores_the_order_of_an_edges_sides() {
    let a = [1.0, 0.0, 0.0, 0.0, 0.0, 1.0];
    let swapped = [0.0, 0.0, 1.0, 1.0, 0.0, 0.0];
    assert_eq!(distance2(&a, &swapped), 0.0);
    // Against one colour on both sides: the best pairing still sums both sides' misfits.
    let red = [1.0, 0.0, 0.0, 1.0, 0.0, 0.0];
    assert!((distance2(&a, &red) - 2.0).abs() < 1e-15);
    // Surface points (c₁ = c₂): A = exp(−|Δc|²/σ_c²).
    let app = Appearance::new(vec![red], 0.1).unwrap();
    let pink = [1.0, 0.1, 0.1, 1.0, 0.1, 0.1];
    let want = (-(0.02f64) / 0.01).exp();
    assert!((app.factor(&red, &pink) - want).abs() < 1e-15);
    assert_eq!(app.factor(&red, &red), 1.0);
}

#[test]
fn factor_multiplies_each_kernel_linear_and_tree_agree() {
    let (rows, colours) = random_rows(3000, 0.05, 7);
    let (queries, qcol) = random_rows(200, 0.05, 8);
    let qflat: Vec<f64> = qcol.iter().flatten().copied().collect();
    for kind in [KernelKind::Gaussian, KernelKind::Nuklei] {
        let d = coloured(&rows, &colours, kind, 0.3);
        let blind = d.clone().with_appearance(None).unwrap();
        let lin = d
            .evaluate_appearance(&queries, &qflat, 6, EvalMethod::Linear, false)
            .unwrap();
        let tree = d
            .evaluate_appearance(&queries, &qflat, 6, EvalMethod::Tree, false)
            .unwrap();
        let app = d.appearance().unwrap();
        for (j, q) in queries.chunks_exact(6).enumerate() {
            // The definition, term by term.
            let mut want = 0.0;
            for (i, r) in rows.chunks_exact(6).enumerate() {
                let single = R3S2Density::from_rows(r, None, *d.kernel()).unwrap();
                let g =
                    single.value_at(&[q[0], q[1], q[2]], &[q[3], q[4], q[5]], EvalMethod::Linear);
                want += g * app.factor(&colours[i], &qcol[j]) / 3000.0;
            }
            assert!((lin[j] - want).abs() <= 1e-12 * want.max(1e-300) + 1e-15);
            assert!(
                (lin[j] - tree[j]).abs() <= d.kernel().truncation_bound() + 1e-12,
                "{kind:?}"
            );
            assert!(tree[j] <= lin[j] + 1e-12);
            // A ≤ 1: colour only removes support.
            let g = blind.value_at(&[q[0], q[1], q[2]], &[q[3], q[4], q[5]], EvalMethod::Linear);
            assert!(lin[j] <= g + 1e-15);
        }
    }
}

#[test]
fn matching_colours_give_the_colour_blind_density() {
    let (rows, _) = random_rows(500, 0.03, 3);
    let one = [0.2, 0.4, 0.6, 0.8, 0.1, 0.3];
    let colours = vec![one; 500];
    let d = coloured(&rows, &colours, KernelKind::Gaussian, 0.1);
    let blind = d.clone().with_appearance(None).unwrap();
    let (queries, _) = random_rows(100, 0.03, 4);
    // The sides listed the other way round match too.
    let q = [0.8, 0.1, 0.3, 0.2, 0.4, 0.6];
    let qflat: Vec<f64> = (0..100).flat_map(|_| q).collect();
    for m in [EvalMethod::Linear, EvalMethod::Tree] {
        let a = d.evaluate_appearance(&queries, &qflat, 6, m, true).unwrap();
        let b = blind.evaluate(&queries, m, true).unwrap();
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() <= 1e-12 * y.abs() + 1e-300);
        }
    }
    // Without appearance there is no colour evidence: the plain value.
    let p = [0.0, 0.0, 0.0];
    let o = [0.0, 0.0, 1.0];
    assert_eq!(
        blind.value_at_appearance(&p, &o, &[0.0; 6], EvalMethod::Tree),
        blind.value_at(&p, &o, EvalMethod::Tree)
    );
    assert!(blind
        .evaluate_appearance(&queries, &qflat, 6, EvalMethod::Linear, false)
        .is_err());
}

#[test]
fn colours_travel_with_particles() {
    let (rows, colours) = random_rows(300, 0.05, 11);
    let d = coloured(&rows, &colours, KernelKind::Gaussian, 0.1);
    let pose = Pose {
        t: [0.1, -0.2, 0.3],
        q: rotation::normalize4(&[0.3, -0.5, 0.2, 0.7]),
    };
    let moved = d.transformed(&pose).unwrap();
    assert_eq!(moved.appearance(), d.appearance());
    let wider = d.with_kernel(Kernel::new(KernelKind::Nuklei, 0.02, 0.5, 4.0).unwrap());
    assert_eq!(wider.appearance(), d.appearance());
    let r = d.resample(200, 5).unwrap();
    let a = r.appearance().unwrap();
    assert_eq!(a.sigma_c(), 0.1);
    for (i, p) in r.positions().iter().enumerate() {
        let j = d.positions().iter().position(|q| q == p).unwrap();
        assert_eq!(a.colour(i), &colours[j]);
    }
    // Indexed sampling draws the same rows, and the index names the kernel's particle.
    let (s, idx) = d.sample_indexed(3000, 9).unwrap();
    assert_eq!(s, d.sample(3000, 9).unwrap());
    assert_eq!(idx.len(), 3000);
    assert!(idx.iter().all(|&i| (i as usize) < d.len()));
}

#[test]
fn bad_colours_are_errors_not_panics() {
    let ok = [0.5; 6];
    let mut nan = ok;
    nan[4] = f64::NAN;
    let mut high = ok;
    high[1] = 1.5;
    let mut low = ok;
    low[0] = -0.1;
    for bad in [nan, high, low] {
        let e = Appearance::new(vec![ok, bad], 0.1).unwrap_err();
        assert!(e.0.contains("appearance[1]"), "{}", e.0);
    }
    for s in [0.0, -1.0, f64::NAN, f64::INFINITY] {
        assert!(Appearance::new(vec![ok], s)
            .unwrap_err()
            .0
            .contains("appearance_bandwidth"));
    }
    assert!(Appearance::from_rows(&[0.1; 8], 4, 0.1).is_err());
    assert!(Appearance::from_rows(&[0.1; 8], 3, 0.1).is_err());
    let three = Appearance::from_rows(&[0.1, 0.2, 0.3], 3, 0.1).unwrap();
    assert_eq!(three.colour(0), &[0.1, 0.2, 0.3, 0.1, 0.2, 0.3]);
    let (rows, _) = random_rows(4, 0.05, 1);
    let k = Kernel::new(KernelKind::Gaussian, 0.01, 0.4, 4.0).unwrap();
    let d = R3S2Density::from_rows(&rows, None, k).unwrap();
    let e = d
        .with_appearance(Some(Appearance::new(vec![ok; 3], 0.1).unwrap()))
        .unwrap_err();
    assert!(e.0.contains("3 rows but there are 4 particles"), "{}", e.0);
}

#[test]
fn correlation_and_pose_scores_see_colour_only_when_both_have_it() {
    let (rows, colours) = random_rows(400, 0.04, 21);
    let d = coloured(&rows, &colours, KernelKind::Gaussian, 0.1);
    let blind = d.clone().with_appearance(None).unwrap();
    // The scene: the same particles with their colours permuted (same geometry, wrong colours).
    let mut shuffled = colours.clone();
    shuffled.rotate_left(1);
    let wrong = blind
        .clone()
        .with_appearance(Some(Appearance::new(shuffled, 0.1).unwrap()))
        .unwrap();
    let id = [Pose::IDENTITY];
    let cc = |f: &R3S2Density, g: &R3S2Density| {
        correlation::cross_correlation(f, g, &id, 2000, 3, EvalMethod::Linear, false).unwrap()[0]
    };
    let geometric = cc(&blind, &blind);
    assert_eq!(cc(&d, &blind), geometric);
    assert_eq!(cc(&blind, &d), geometric);
    // Each draw keeps its own particle's kernel (A = 1) but loses most neighbours (random
    // colours); permuted colours leave only chance matches.
    let (right, wrong_cc) = (cc(&d, &d), cc(&d, &wrong));
    assert!(right <= geometric);
    assert!(wrong_cc < 0.2 * right);

    let all: Vec<u32> = (0..400).collect();
    let x = Pose::IDENTITY;
    let s = |m: &R3S2Density, sc: &R3S2Density| pose::score(m, sc, &x, &all, &Scoring::PLAIN);
    assert_eq!(s(&d, &blind), s(&blind, &blind));
    assert_eq!(s(&blind, &wrong), s(&blind, &blind));
    assert!(s(&d, &wrong) < 0.2 * s(&d, &d));
}
