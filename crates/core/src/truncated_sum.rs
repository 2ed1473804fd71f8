//! The hot loop of tree evaluation: the truncated Gaussian sum `Σᵢ wᵢ K̃(x; x̂ᵢ)` over the
//! particles of the grid ranges near the query (Eq. 2.21 with the cutoff of [`crate::kernel`]).
//!
//! A range is walked in blocks, two passes per block:
//!
//! 1. the exact exponent `−d²/(2σ_t²) − κ(1 − |μ·θ|)` of every particle of the block — squared
//!    distance, quaternion (or direction) dot product, `|·|` and `min(1)` — with no branch and
//!    no call, over contiguous structure-of-arrays columns, so the compiler vectorises it
//!    (2 lanes on baseline x86-64, 4 in the AVX2 build chosen at run time);
//! 2. the truncation test on each exponent (taken by a handful of particles per query: cheap,
//!    well-predicted) and, for those kept, the exponential (the antipodal lobe's only when it
//!    is above the cutoff itself: [`Kernel::truncated_gaussian_from_exponent`]).
//!
//! Measured alternatives that lost: rejecting by the position exponent first and computing the
//! orientation factor only for the particles inside the ball (a branch-free index compaction,
//! then gathers) cost more instructions per scanned particle than computing the dot product for
//! all of them in the vector pass.
//!
//! Terms are added in the grid's fixed order, so a value depends only on the density
//! and the query — never on the thread that computes it, nor on the vector width.

use crate::cell_grid::CellGrid;
use crate::kernel::Kernel;
use crate::manifold::Orientation;
use crate::rotation::Vec3;

/// Points per pass: the block's squared distances stay in registers / L1.
const BLOCK: usize = 64;

/// Particle columns in grid order: x, y, z and four orientation components (the fourth zero on
/// S²), plus the weights.
pub(crate) struct Columns<'a> {
    pub xyz: [&'a [f64]; 3],
    pub orientation: [&'a [f64]; 4],
    pub weights: &'a [f64],
}

/// Truncated unnormalised Gaussian density at position `p`, orientation `ob` (4 components, the
/// fourth zero on S²): the sum over particles whose exponent is at least `−c²/2`.
///
/// On x86-64 processors with AVX2 the same code is compiled a second time for 4-wide vectors and
/// chosen at run time. Both builds perform the same IEEE operations in the same order (no fused
/// multiply-add: Rust never contracts), so the result is bit-identical on every machine.
#[inline]
pub(crate) fn gaussian<O: Orientation>(
    grid: &CellGrid,
    cols: &Columns,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
) -> f64 {
    #[cfg(target_arch = "x86_64")]
    {
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the processor has AVX2 (just detected).
            return unsafe { gaussian_avx2(grid, cols, k, p, ob) };
        }
    }
    gaussian_portable(grid, cols, k, p, ob)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
fn gaussian_avx2<O: Orientation>(
    grid: &CellGrid,
    cols: &Columns,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
) -> f64 {
    gaussian_portable(grid, cols, k, p, ob)
}

#[inline(always)]
fn gaussian_portable<O: Orientation>(
    grid: &CellGrid,
    cols: &Columns,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
) -> f64 {
    let r = k.support_radius();
    // Slightly wider than the ball so that rounding in pass 2 never drops a term the exact
    // exponent test of pass 3 would keep; pass 3 alone decides.
    let min_e = k.min_exponent();
    let [xs, ys, zs] = cols.xyz;
    let [o0, o1, o2, o3] = cols.orientation;
    let w = cols.weights;
    let mut e = [0.0f64; BLOCK];
    let mut near = [0.0f64; BLOCK];
    let mut sum = 0.0;
    for (range_start, range_end) in grid.ranges_near(p, r * (1.0 + 1e-9)) {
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
                    sum += w[start + j] * k.truncated_gaussian_from_exponent(e[j], near[j]);
                }
            }
        }
    }
    sum
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::KernelKind;
    use crate::manifold::Quaternion;
    use crate::rng::Rng;

    /// The AVX2 build and the portable build give the same bits (no contraction, same order),
    /// and both equal the plain sum of the kept kernels.
    #[test]
    fn vector_builds_agree_bit_for_bit_with_the_plain_sum() {
        let mut rng = Rng::stream(8, 0);
        let n = 3000;
        let pos: Vec<Vec3> = (0..n)
            .map(|_| [0.0; 3].map(|_| 0.1 * rng.uniform()))
            .collect();
        let ori: Vec<[f64; 4]> = (0..n)
            .map(|_| Quaternion::sample_uniform(&mut rng))
            .collect();
        let w: Vec<f64> = (0..n).map(|_| rng.uniform()).collect();
        let k = Kernel::<Quaternion>::new(KernelKind::Gaussian, 0.005, 0.3, 5.0).unwrap();
        let grid = CellGrid::build(&pos, k.support_radius());
        let o = grid.order();
        let col =
            |f: &dyn Fn(usize) -> f64| -> Vec<f64> { o.iter().map(|&i| f(i as usize)).collect() };
        let (x, y, z) = (
            col(&|i| pos[i][0]),
            col(&|i| pos[i][1]),
            col(&|i| pos[i][2]),
        );
        let q: Vec<Vec<f64>> = (0..4).map(|c| col(&|i| ori[i][c])).collect();
        let wt = col(&|i| w[i]);
        let cols = Columns {
            xyz: [&x, &y, &z],
            orientation: [&q[0], &q[1], &q[2], &q[3]],
            weights: &wt,
        };
        for _ in 0..200 {
            let j = rng.below(n);
            let p = [0.0; 3].map(|_| 0.01 * (rng.uniform() - 0.5));
            let p = [pos[j][0] + p[0], pos[j][1] + p[1], pos[j][2] + p[2]];
            let ob = Quaternion::sample_vmf(&ori[j], k.kappa, &mut rng);
            let fast = gaussian(&grid, &cols, &k, &p, &ob);
            let portable = gaussian_portable(&grid, &cols, &k, &p, &ob);
            assert_eq!(fast.to_bits(), portable.to_bits());
            // The plain sum over every particle with the same truncation, in storage order.
            let mut plain = 0.0;
            for s in 0..n {
                let d2 = (x[s] - p[0]).powi(2) + (y[s] - p[1]).powi(2) + (z[s] - p[2]).powi(2);
                let dot = q[0][s] * ob[0] + q[1][s] * ob[1] + q[2][s] * ob[2] + q[3][s] * ob[3];
                let a = dot.abs().min(1.0);
                let e = k.gaussian_exponent(d2, a);
                if e >= k.min_exponent() {
                    plain += wt[s] * k.truncated_gaussian_from_exponent(e, a);
                }
            }
            assert!(
                (fast - plain).abs() <= 1e-14 * plain.abs(),
                "{fast} vs {plain}"
            );
        }
    }
}
