//! The hot loop of tree evaluation: the truncated Gaussian sum `Σᵢ wᵢ K̃(x; x̂ᵢ)` over the
//! particles of the grid ranges near the query (Eq. 2.21 with the cutoff of [`crate::kernel`]).
//!
//! Where single precision can tell kept from dropped terms (almost always: see
//! [`crate::narrow_filter`]), an `f32` pre-test over eight lanes picks the candidates and the
//! exact double precision test and value below are computed for those alone; the result is the
//! same, bit for bit, as that of the all-double loop, which runs otherwise:
//!
//! A range is walked in blocks, two passes per block:
//!
//! 1. the exact exponent `−d²/(2σ_t²) − κ(1 − |μ·θ|)` of every particle of the block — squared
//!    distance, quaternion (or direction) dot product, `|·|` and `min(1)` — with no branch and
//!    no call, over contiguous structure-of-arrays columns, so the compiler vectorises it
//!    (2 lanes on baseline x86-64, 4 in the AVX2 build chosen at run time);
//! 2. the truncation test on each exponent (taken by a handful of particles per query: cheap,
//!    well-predicted), the kept ones queued in [`KeptTerms`].
//!
//! Both paths queue their kept terms `wᵢ(e^{eᵢ} + e^{fᵢ})` (the antipodal lobe `fᵢ` only when
//! it is above the cutoff itself: [`Kernel::far_exponent`]) and take the exponentials in
//! vectorised batches with [`exp_kept`] (relative error below 10⁻¹⁵, part of
//! [`Kernel::truncation_bound`]).
//!
//! Measured alternatives that lost: rejecting by the position exponent first and computing the
//! orientation factor only for the particles inside the ball (a branch-free index compaction,
//! then gathers) cost more instructions per scanned particle than computing the dot product for
//! all of them in the vector pass.
//!
//! Terms are added in the grid's fixed order, so a value depends only on the density
//! and the query — never on the thread that computes it, nor on the vector width.

use crate::cell_grid::CellGrid;
use crate::kernel::{exp_kept, Kernel};
use crate::manifold::Orientation;
pub(crate) use crate::narrow_filter::{Columns, NarrowColumns, LANES};
use crate::narrow_filter::gaussian_prefiltered;
use crate::rotation::Vec3;

/// Points per pass: the block's squared distances stay in registers / L1.
const BLOCK: usize = 64;

/// Kept terms queued before their exponentials are taken together.
const KEPT_BATCH: usize = 32;

/// The kept terms of one query, `wᵢ (e^{nearᵢ} + e^{farᵢ})`, queued in slot order and added to
/// the sum in that order, their exponentials taken by a loop over the whole queue that the
/// compiler vectorises ([`exp_kept`] is branch-free: 4 lanes with AVX2) — where one call of
/// the system `exp` per term cost a call, a table look-up and a dependent chain each (a tenth
/// of an SE(3) query, more on R³×S², which keeps ≈ 10× more terms).
pub(crate) struct KeptTerms {
    near: [f64; KEPT_BATCH],
    far: [f64; KEPT_BATCH],
    weight: [f64; KEPT_BATCH],
    len: usize,
    sum: f64,
}

impl KeptTerms {
    /// An empty queue. Entries past `len` are computed by the exponential loop and unused, so
    /// any number does: all zero, the initialisation is one memset (a −∞ fill was a loop).
    #[inline(always)]
    pub(crate) fn new() -> KeptTerms {
        KeptTerms {
            near: [0.0; KEPT_BATCH],
            far: [0.0; KEPT_BATCH],
            weight: [0.0; KEPT_BATCH],
            len: 0,
            sum: 0.0,
        }
    }

    /// Queue the term of near-lobe exponent `e` (`a = |μ·θ|`, weight `w`) if truncation keeps
    /// it (`e ≥ −c²/2`). Branch-free but for the rare full queue: the entry is always written
    /// and counted only when kept.
    #[inline(always)]
    pub(crate) fn push_if_kept<O: Orientation>(&mut self, k: &Kernel<O>, e: f64, a: f64, w: f64) {
        let i = self.len;
        self.near[i] = e;
        self.far[i] = k.far_exponent(e, a);
        self.weight[i] = w;
        self.len = i + (e >= k.min_exponent()) as usize;
        if self.len == KEPT_BATCH {
            self.flush();
        }
    }

    /// Add the queued terms to the sum, in order. The exponentials run over the queue rounded
    /// up to whole vectors (the entries past `len` are stale but finite or −∞: computed, unused).
    #[inline(always)]
    fn flush(&mut self) {
        const VECTOR: usize = 4;
        let padded = self.len.div_ceil(VECTOR) * VECTOR;
        let mut t = [0.0; KEPT_BATCH];
        for i in 0..padded.min(KEPT_BATCH) {
            t[i] = self.weight[i] * (exp_kept(self.near[i]) + exp_kept(self.far[i]));
        }
        for &ti in &t[..self.len] {
            self.sum += ti;
        }
        self.len = 0;
    }

    /// The sum of every queued term. By reference: taking the 784-byte queue by value moved it
    /// with a `memcpy` call per query (4 % of an SE(3) query in `perf`).
    #[inline(always)]
    pub(crate) fn finish(&mut self) -> f64 {
        if self.len > 0 {
            self.flush();
        }
        self.sum
    }
}

/// The particles in a grid's slot order, structure of arrays: x, y, z, four orientation
/// components (the fourth zero on S²) and the weights; padding slots have NaN positions, zero
/// orientation and weight, so every loop's tests reject them. Plus the single-precision copies
/// of the pre-test where it applies (Gaussian kernels only).
#[derive(Debug, Clone)]
pub(crate) struct SlotColumns {
    pub columns: Vec<Vec<f64>>,
    pub weights: Vec<f64>,
    pub narrow: Option<NarrowColumns>,
}

impl SlotColumns {
    /// Columns of particle `i` = (position, 4-component orientation, weight) in `grid`'s slots.
    pub(crate) fn new<O: Orientation>(
        grid: &CellGrid,
        particle: impl Fn(usize) -> (Vec3, [f64; 4], f64),
        k: &Kernel<O>,
    ) -> SlotColumns {
        let slots = grid.slots();
        let mut columns = vec![Vec::with_capacity(slots.len()); 7];
        let mut weights = Vec::with_capacity(slots.len());
        for &i in slots {
            let (p, o, w) = if i == crate::cell_grid::EMPTY {
                ([f64::NAN; 3], [0.0; 4], 0.0)
            } else {
                particle(i as usize)
            };
            for (c, col) in columns.iter_mut().enumerate() {
                col.push(if c < 3 { p[c] } else { o[c - 3] });
            }
            weights.push(w);
        }
        let narrow = match k.kind {
            crate::kernel::KernelKind::Gaussian => NarrowColumns::new(k, grid, &columns, &weights),
            crate::kernel::KernelKind::Nuklei => None,
        };
        SlotColumns {
            columns,
            weights,
            narrow,
        }
    }

    /// Borrowed double precision columns for the loops.
    pub(crate) fn view(&self) -> Columns<'_> {
        let c = &self.columns;
        Columns {
            xyz: [&c[0], &c[1], &c[2]],
            orientation: [&c[3], &c[4], &c[5], &c[6]],
            weights: &self.weights,
        }
    }
}

/// Truncated unnormalised Gaussian density at position `p`, orientation `ob` (4 components, the
/// fourth zero on S²): the sum over particles whose exponent is at least `−c²/2`; `narrow`, the
/// single-precision copies for the pre-test, when available.
///
/// On x86-64 processors with AVX2 and FMA the same code is compiled a second time for 4-wide
/// vectors and chosen at run time. Both builds perform the same double precision operations in
/// the same order (no fused multiply-add in double precision: Rust never contracts, and only
/// the single-precision pre-test uses FMA intrinsics, which choose candidates, not values), so
/// the result is bit-identical on every machine.
#[inline]
pub(crate) fn gaussian<O: Orientation>(
    grid: &CellGrid,
    cols: &Columns,
    narrow: Option<&NarrowColumns>,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        // Every AVX2 processor has POPCNT too, and every one sold since 2013 FMA; all three are
        // checked (cached flags, no CPUID).
        if std::arch::is_x86_feature_detected!("avx2")
            && std::arch::is_x86_feature_detected!("fma")
            && std::arch::is_x86_feature_detected!("popcnt")
        {
            // SAFETY: the processor has AVX2, FMA and POPCNT (just detected).
            return unsafe { gaussian_avx2(grid, cols, narrow, k, p, ob) };
        }
    }
    gaussian_portable(grid, cols, narrow, k, p, ob)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,popcnt")]
fn gaussian_avx2<O: Orientation>(
    grid: &CellGrid,
    cols: &Columns,
    narrow: Option<&NarrowColumns>,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
) -> f64 {
    if let Some(narrow) = narrow {
        let radius = search_radius(k);
        // SAFETY: this function runs only where AVX2, FMA and POPCNT were detected.
        return unsafe {
            crate::narrow_filter::gaussian_prefiltered_avx2(grid, narrow, k, p, ob, radius)
        };
    }
    gaussian_portable(grid, cols, narrow, k, p, ob)
}

/// Slightly wider than the ball so that rounding in the grid's arithmetic never drops a term
/// the exact exponent test would keep; that test alone decides.
#[inline(always)]
fn search_radius<O: Orientation>(k: &Kernel<O>) -> f64 {
    k.support_radius() * (1.0 + 1e-9)
}

#[inline(always)]
fn gaussian_portable<O: Orientation>(
    grid: &CellGrid,
    cols: &Columns,
    narrow: Option<&NarrowColumns>,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
) -> f64 {
    let radius = search_radius(k);
    if let Some(narrow) = narrow {
        return gaussian_prefiltered(grid, narrow, k, p, ob, radius);
    }
    let min_e = k.min_exponent();
    let [xs, ys, zs] = cols.xyz;
    let [o0, o1, o2, o3] = cols.orientation;
    let w = cols.weights;
    let mut e = [0.0f64; BLOCK];
    let mut near = [0.0f64; BLOCK];
    let mut kept_terms = KeptTerms::new();
    for (range_start, range_end) in grid.ranges_near(p, radius) {
        for start in (range_start..range_end).step_by(BLOCK) {
            let len = (range_end - start).min(BLOCK);
            let end = start + len;
            let (x, y, z) = (&xs[start..end], &ys[start..end], &zs[start..end]);
            let (q0, q1, q2, q3) = (
                &o0[start..end],
                &o1[start..end],
                &o2[start..end],
                &o3[start..end],
            );
            let (e, near) = (&mut e[..len], &mut near[..len]);
            // Pass 1 also counts the kept exponents (an integer sum: vectorised too), so the
            // many blocks where nothing passes skip pass 2's per-particle branch altogether.
            let mut kept = 0usize;
            for j in 0..len {
                let d2 = (x[j] - p[0]).powi(2) + (y[j] - p[1]).powi(2) + (z[j] - p[2]).powi(2);
                let dot = q0[j] * ob[0] + q1[j] * ob[1] + q2[j] * ob[2] + q3[j] * ob[3];
                let a = dot.abs().min(1.0);
                near[j] = a;
                e[j] = k.gaussian_exponent(d2, a);
                kept += (e[j] >= min_e) as usize;
            }
            if kept == 0 {
                continue;
            }
            for j in 0..len {
                if e[j] >= min_e {
                    kept_terms.push_if_kept(k, e[j], near[j], w[start + j]);
                }
            }
        }
    }
    kept_terms.finish()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::KernelKind;
    use crate::manifold::Quaternion;
    use crate::rng::Rng;

    /// The dispatched sum at `(p, ob)`, after checking that the portable build and the sum
    /// without the single-precision pre-test give the same bits.
    fn agreed_sum(
        grid: &CellGrid,
        cols: &Columns,
        narrow: Option<&NarrowColumns>,
        k: &Kernel<Quaternion>,
        p: &Vec3,
        ob: &[f64; 4],
    ) -> f64 {
        let fast = gaussian(grid, cols, narrow, k, p, ob);
        let portable = gaussian_portable(grid, cols, narrow, k, p, ob);
        let unfiltered = gaussian(grid, cols, None, k, p, ob);
        assert_eq!(fast.to_bits(), portable.to_bits());
        assert_eq!(fast.to_bits(), unfiltered.to_bits());
        fast
    }

    /// The AVX2 build and the portable build give the same bits (no contraction, same order);
    /// with and without the single-precision pre-test too; and all equal the plain sum of the
    /// kept kernels. Also far from the origin and at a sharp orientation kernel, where the
    /// pre-test's margin grows (or the pre-test is switched off).
    #[test]
    fn builds_and_prefilter_agree_bit_for_bit_with_the_plain_sum() {
        // (far particles at ± this many metres, σ_r, whether the pre-test runs)
        for (far, sigma_r, want_narrow) in [
            (0.0, 0.3, true),
            (50.0, 0.3, true),
            (0.0, 0.004, true),
            (0.0, 1e-3, false),
            // Broad orientations: hundreds of kept terms per query fill the candidate and
            // kept-term batches many times over.
            (0.0, 3.0, true),
            (1e5, 0.3, false),
        ] {
            check_against_plain_sum(far, sigma_r, want_narrow);
        }
    }

    fn check_against_plain_sum(far: f64, sigma_r: f64, want_narrow: bool) {
        let mut rng = Rng::stream(8, 0);
        let n = 3000;
        let mut pos: Vec<Vec3> = (0..n)
            .map(|_| [0.0; 3].map(|_| 0.1 * rng.uniform()))
            .collect();
        if far > 0.0 {
            // Two outliers stretch the grid's box (and so the pre-test's rounding bound).
            pos[0] = [far; 3];
            pos[1] = [-far; 3];
        }
        let ori: Vec<[f64; 4]> = (0..n)
            .map(|_| Quaternion::sample_uniform(&mut rng))
            .collect();
        let w: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
        let k = Kernel::<Quaternion>::new(KernelKind::Gaussian, 0.005, sigma_r, 5.0).unwrap();
        let grid = CellGrid::build(&pos, k.support_radius(), LANES);
        let slots = SlotColumns::new(&grid, |i| (pos[i], ori[i], w[i]), &k);
        assert_eq!(slots.narrow.is_some(), want_narrow, "far {far}, σ_r {sigma_r}");
        let cols = slots.view();
        let mut kept_some = 0;
        for t in 0..300 {
            let j = rng.below(n);
            let p = [0.0; 3].map(|_| 0.01 * (rng.uniform() - 0.5));
            let p = [pos[j][0] + p[0], pos[j][1] + p[1], pos[j][2] + p[2]];
            // Half the queries near a particle's orientation, half anywhere.
            let ob = if t % 2 == 0 {
                Quaternion::sample_vmf(&ori[j], k.kappa, &mut rng)
            } else {
                Quaternion::sample_uniform(&mut rng)
            };
            let fast = agreed_sum(&grid, &cols, slots.narrow.as_ref(), &k, &p, &ob);
            // The plain sum over every particle with the same truncation, in input order.
            let mut plain = 0.0;
            for s in 0..n {
                let d2 = (0..3).map(|c| (pos[s][c] - p[c]).powi(2)).sum::<f64>();
                let dot = (0..4).map(|c| ori[s][c] * ob[c]).sum::<f64>();
                let a = dot.abs().min(1.0);
                let e = k.gaussian_exponent(d2, a);
                if e >= k.min_exponent() {
                    plain += w[s] * k.truncated_gaussian_from_exponent(e, a);
                }
            }
            kept_some += (plain > 0.0) as usize;
            assert!(
                (fast - plain).abs() <= 1e-12 * plain.abs(),
                "{fast} vs {plain}"
            );
        }
        assert!(kept_some > 100);
    }

    /// Terms whose exponent is within a relative 10⁻⁷ of the cutoff, on either side, the cutoff
    /// shared between the position and the orientation factor in every proportion: the
    /// single-precision pre-test (fused on AVX2, separate products in the portable loop) must
    /// pass every term the exact test keeps, so the three sums agree bit for bit and hold
    /// exactly the terms inside.
    #[test]
    fn terms_at_the_cutoff_survive_the_prefilter() {
        let mut rng = Rng::stream(9, 0);
        let k = Kernel::<Quaternion>::new(KernelKind::Gaussian, 0.005, 0.3, 5.0).unwrap();
        let t = -k.min_exponent();
        let (p, ob) = ([0.05, 0.05, 0.05], [1.0, 0.0, 0.0, 0.0]);
        let unit = |rng: &mut Rng| -> Vec3 {
            let v = [rng.normal(), rng.normal(), rng.normal()];
            let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
            v.map(|c| c / n)
        };
        // Background particles spread over a 0.1 m box (they set the grid and the margin).
        let mut pos: Vec<Vec3> = (0..2000)
            .map(|_| [0.0; 3].map(|_| 0.1 * rng.uniform()))
            .collect();
        let mut ori: Vec<[f64; 4]> = (0..2000)
            .map(|_| Quaternion::sample_uniform(&mut rng))
            .collect();
        let mut inside = 0;
        for j in 0..400 {
            // Exponent −T(1 ∓ 10⁻⁷): alternately just kept and just dropped.
            let keep = j % 2 == 0;
            let total = t * if keep { 1.0 - 1e-7 } else { 1.0 + 1e-7 };
            let share = rng.uniform();
            let (a_pos, b_ori) = (share * total, (1.0 - share) * total);
            let d = (2.0 * k.sigma_t * k.sigma_t * a_pos).sqrt();
            let u = unit(&mut rng);
            pos.push([0, 1, 2].map(|c| p[c] + d * u[c]));
            let cos = 1.0 - b_ori / k.kappa;
            let sin = (1.0 - cos * cos).max(0.0).sqrt();
            let axis = unit(&mut rng);
            ori.push([cos, sin * axis[0], sin * axis[1], sin * axis[2]]);
            inside += keep as usize;
        }
        let w = vec![1.0 / pos.len() as f64; pos.len()];
        let grid = CellGrid::build(&pos, k.support_radius(), LANES);
        let slots = SlotColumns::new(&grid, |i| (pos[i], ori[i], w[i]), &k);
        assert!(slots.narrow.is_some());
        let cols = slots.view();
        let fast = agreed_sum(&grid, &cols, slots.narrow.as_ref(), &k, &p, &ob);
        // The exact test's own verdicts: every constructed term on its intended side.
        let mut plain = 0.0;
        let mut kept = 0;
        for s in 0..pos.len() {
            let d2 = (0..3).map(|c| (pos[s][c] - p[c]).powi(2)).sum::<f64>();
            let a = (0..4).map(|c| ori[s][c] * ob[c]).sum::<f64>().abs().min(1.0);
            let e = k.gaussian_exponent(d2, a);
            if e >= k.min_exponent() {
                plain += w[s] * k.truncated_gaussian_from_exponent(e, a);
                kept += (s >= 2000) as usize;
            }
        }
        assert_eq!(kept, inside);
        assert!((fast - plain).abs() <= 1e-12 * plain, "{fast} vs {plain}");
    }
}
