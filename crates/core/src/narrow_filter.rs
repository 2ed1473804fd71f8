//! A single-precision pre-test for the truncated Gaussian sum: it rejects, eight particles per
//! vector, those whose exponent is surely below the cutoff, and leaves the exact double
//! precision test and value to the few it keeps. Values are therefore bit for bit those of the
//! all-double loop (same kept terms, same order); the pre-test only saves work.
//!
//! Why: the double precision pass computed `−d²/(2σ_t²) − κ(1 − |μ·θ|)` for every scanned
//! particle (≈ 200 per query at 10⁴ particles, of which 2–3 are kept on SE(3)); in `f32` the
//! same pass runs twice as many lanes per instruction and reads half the bytes.
//!
//! **The tested quantity.** With `A = d²/(2σ_t²)`, `a = |μ·θ|`, a term is kept iff
//! `A + κ(1 − a) ≤ T`, `T = c²/2`, i.e. iff `S = κa − A ≥ κ − T`. The pre-test computes `S` as
//! `|Σⱼ μⱼ(κθ)ⱼ| − d²·(1/(2σ_t²))` (`μ` the particle's orientation, `θ` the query's, scaled by κ
//! once per query), and compares it with one constant `τ ≈ κ − T − m`: per lane three subtractions, one
//! multiplication and two multiply-adds for `d²`, one and three for the dot product, an
//! absolute value, one multiply-add (`|D| − d²·inv`) and the comparison — 12 operations where
//! `−d²·inv − κ(1 − min(|dot|, 1))` took 21 (the `min` only lowers the exponent, so the
//! pre-test may drop it: it keeps more, never fewer). The AVX2 loop uses fused multiply-adds
//! (one rounding each), the portable loop separate products and sums; the bound below covers
//! both.
//!
//! **Why the pre-test never drops a kept term.** With `u = 2⁻²⁴` (f32 unit roundoff): every
//! coordinate difference of a kept term is at most `r = cσ_t`. Positions are stored relative
//! to the grid's centre `o`, so stored and query coordinates are at most `L` = half the largest
//! box side + 2r in magnitude (a query farther out gets no range) and each rounded coordinate
//! difference is within `δ = 4u(L + r)` of the exact one. Then, for a kept term,
//!
//! * the rounded `d²` (three roundings) times the rounded `1/(2σ_t²)`, rounded (the portable
//!   loop; inside the multiply-add on AVX2), is at most `A(1 + 5.02u) + 1.01α`,
//!   `α = (2√3 rδ + 3δ²)/(2σ_t²)` (from `Σ(|dxₖ| + δ)² ≤ d² + 2√3 δd + 3δ²`, `d ≤ r`);
//! * the rounded dot product `D` of the rounded `μ` and `κθ` (at most two roundings of each
//!   factor, four of the products and sums) is within `6.01uκ` of `κ μ·θ` (Cauchy–Schwarz over
//!   unit vectors), so `|D| ≥ κa − 6.01uκ`;
//! * the last subtraction rounds once, by at most `u|S| ≤ u(κ + T)(1 + 6u)`;
//!
//! so (with `A ≤ T`) `S₃₂ ≥ κ − T − (7.1uκ + 6.1uT + 1.01α)`. The threshold `τ` is `κ − T − m` rounded to
//! f32, at most `u(κ + T + m)` above it, so `S₃₂ ≥ τ` holds whenever
//! `m(1 − u) ≥ 8.1uκ + 7.1uT + 1.01α`. The pre-test uses twice that,
//! `m = 2(8.1uκ + 7.1uT + 1.01α)` (the slack covers the double precision test's own
//! rounding). It runs only where `m ≤` [`MAX_MARGIN`]: far from the origin relative to σ_t
//! (`L/σ_t ≳ 10⁶`) or at very sharp orientation kernels (`κ ≳ 10⁶`, σ_r ≲ 2.5 mrad on SE(3))
//! single precision cannot tell kept from dropped terms, and the double loop runs alone.

use crate::cell_grid::CellGrid;
use crate::kernel::Kernel;
use crate::manifold::Orientation;
use crate::rotation::Vec3;
use crate::truncated_sum::KeptTerms;

/// Particles per vector step (8 f32 lanes of AVX2; two SSE vectors on baseline x86-64).
pub(crate) const LANES: usize = 8;

/// Largest margin (in exponent units) at which the pre-test is worth running: it then keeps the
/// terms within `e⁻¹` of the cutoff, still a handful.
pub const MAX_MARGIN: f64 = 1.0;

const U32: f64 = 1.0 / (1u64 << 24) as f64;

/// Single-precision copies of the particle columns (grid slot order, padding NaN) and the
/// pre-test's constants.
#[derive(Debug, Clone)]
pub(crate) struct NarrowColumns {
    origin: Vec3,
    /// Slot `s` is lane `s % LANES` of group `s / LANES`.
    groups: Vec<LaneGroup>,
    /// The exact double precision data of each slot as one cache line, for the candidates.
    rows: Vec<SlotRow>,
    inv_two_sigma2: f32,
    /// κ in double precision: the query orientation is scaled by it before rounding to f32.
    kappa: f64,
    /// `τ = κ − c²/2 − m` rounded to f32: a slot is a candidate iff its `S₃₂ ≥ τ`.
    threshold: f32,
}

/// [`LANES`] consecutive slots in single precision, one vector per quantity: x, y, z relative
/// to the grid's centre, then the four orientation components (224 contiguous bytes, so a
/// range of slots is one memory stream, and one base pointer serves all seven loads).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(32))]
pub(crate) struct LaneGroup([[f32; LANES]; 7]);

/// One slot's exact data `[x, y, z, o₀, o₁, o₂, o₃, w]` (orientation's fourth component zero on
/// S², padding: NaN position, zero weight) in one 64-byte cache line: a candidate's exact term
/// reads one line instead of one per double column (eight, scattered).
#[derive(Debug, Clone, Copy)]
#[repr(C, align(64))]
pub(crate) struct SlotRow([f64; 8]);

/// The pre-test's margin `m` (see the module documentation) for a kernel and a grid.
pub(crate) fn margin<O: Orientation>(k: &Kernel<O>, grid: &CellGrid) -> f64 {
    let (lo, hi) = grid.bounds();
    let r = k.support_radius();
    let half = (0..3).map(|i| 0.5 * (hi[i] - lo[i])).fold(0.0, f64::max);
    let big_l = half + 2.0 * r;
    let delta = 4.0 * U32 * (big_l + r);
    let t = -k.min_exponent();
    let alpha =
        (2.0 * 3f64.sqrt() * r * delta + 3.0 * delta * delta) / (2.0 * k.sigma_t * k.sigma_t);
    2.0 * (8.1 * U32 * k.kappa + 7.1 * U32 * t + 1.01 * alpha)
}

impl NarrowColumns {
    /// Copies of `columns` (x, y, z, four orientation components, in the grid's slot order),
    /// or `None` where single precision cannot pre-test reliably (margin above [`MAX_MARGIN`])
    /// or the grid's columns are not padded to whole vectors.
    pub(crate) fn new<O: Orientation>(
        k: &Kernel<O>,
        grid: &CellGrid,
        columns: &[Vec<f64>],
        weights: &[f64],
    ) -> Option<NarrowColumns> {
        let m = margin(k, grid);
        if !(m <= MAX_MARGIN) || grid.lanes() % LANES != 0 {
            return None;
        }
        let (lo, hi) = grid.bounds();
        let origin = [0, 1, 2].map(|i| 0.5 * (lo[i] + hi[i]));
        let narrow = |c: usize, slot: usize| -> f32 {
            let shift = if c < 3 { origin[c] } else { 0.0 };
            (columns[c][slot] - shift) as f32
        };
        // Whole groups: every column is padded to a multiple of LANES (checked above).
        let groups = (0..weights.len() / LANES)
            .map(|g| {
                LaneGroup(
                    [0, 1, 2, 3, 4, 5, 6]
                        .map(|c| [0, 1, 2, 3, 4, 5, 6, 7].map(|l| narrow(c, g * LANES + l))),
                )
            })
            .collect();
        let rows = (0..weights.len())
            .map(|i| {
                SlotRow([0, 1, 2, 3, 4, 5, 6, 7].map(|c| match c {
                    7 => weights[i],
                    c => columns[c][i],
                }))
            })
            .collect();
        Some(NarrowColumns {
            origin,
            groups,
            rows,
            inv_two_sigma2: (0.5 / (k.sigma_t * k.sigma_t)) as f32,
            kappa: k.kappa,
            // Its rounding to f32 is part of the margin (module documentation).
            threshold: (k.kappa + k.min_exponent() - m) as f32,
        })
    }
}

/// Double precision particle columns in slot order (padding: NaN positions, zero weights).
pub(crate) struct Columns<'a> {
    pub xyz: [&'a [f64]; 3],
    pub orientation: [&'a [f64]; 4],
    pub weights: &'a [f64],
}

/// Queue a slot's exact term `wᵢ K̃` if its exponent is kept by truncation — the same IEEE
/// operations as the all-double loop, so the two agree bit for bit.
#[inline(always)]
fn push_exact<O: Orientation>(
    row: &SlotRow,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
    kept: &mut KeptTerms,
) {
    let [x, y, z, o0, o1, o2, o3, w] = row.0;
    let d2 = (x - p[0]).powi(2) + (y - p[1]).powi(2) + (z - p[2]).powi(2);
    let dot = o0 * ob[0] + o1 * ob[1] + o2 * ob[2] + o3 * ob[3];
    let a = dot.abs().min(1.0);
    kept.push_if_kept(k, k.gaussian_exponent(d2, a), a, w);
}

/// The truncated sum with the single-precision pre-test: every grid range rounded outwards to
/// whole vectors (inside its padded column: the extra slots are padding or particles beyond
/// the ball, which the exact test rejects). Per lane group, the `S₃₂` of its lanes (vectorised
/// by the compiler, no branch); in the few groups with candidates, their exact terms. The
/// portable version of [`gaussian_prefiltered_avx2`], for processors without AVX2.
#[inline(always)]
pub(crate) fn gaussian_prefiltered<O: Orientation>(
    grid: &CellGrid,
    narrow: &NarrowColumns,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
    radius: f64,
) -> f64 {
    let o = &narrow.origin;
    let pn = [0, 1, 2].map(|i| (p[i] - o[i]) as f32);
    let on = ob.map(|v| (narrow.kappa * v) as f32);
    let (inv, threshold) = (narrow.inv_two_sigma2, narrow.threshold);
    let mut kept = KeptTerms::new();
    for (start, end) in grid.ranges_near(p, radius) {
        for group in start / LANES..end.div_ceil(LANES) {
            let [x, y, z, a0, a1, a2, a3] = &narrow.groups[group].0;
            // Per lane, no branch: the compiler vectorises the group (two SSE vectors).
            let mut e = [0.0f32; LANES];
            for j in 0..LANES {
                let (dx, dy, dz) = (x[j] - pn[0], y[j] - pn[1], z[j] - pn[2]);
                let d2 = dx * dx + dy * dy + dz * dz;
                let dot = a0[j] * on[0] + a1[j] * on[1] + a2[j] * on[2] + a3[j] * on[3];
                e[j] = dot.abs() - d2 * inv;
            }
            if !e.iter().any(|&ej| ej >= threshold) {
                continue;
            }
            for (j, &ej) in e.iter().enumerate() {
                if ej >= threshold {
                    push_exact(&narrow.rows[group * LANES + j], k, p, ob, &mut kept);
                }
            }
        }
    }
    kept.finish()
}

/// Candidate slots gathered before their exact terms are computed (plus one vector of room).
#[cfg(target_arch = "x86_64")]
const CANDIDATE_BATCH: usize = 64;

/// `LEFT_PACK[m]`: the lanes set in the 8-bit mask `m`, in increasing order, then zeros — the
/// slot offsets of a vector's selected lanes, moved to its front. 32-bit entries (8 KiB, in L1):
/// one load plus the group's first slot, broadcast from a general register, gives the packed
/// slot numbers, where byte entries needed a widening, a permutation and a vector of slot
/// numbers carried from group to group — which the compiler kept on the stack (16 vector
/// registers do not hold the loop's constants and temporaries), a store and a reload per group.
#[cfg(target_arch = "x86_64")]
static LEFT_PACK: [[u32; LANES]; 256] = {
    let mut table = [[0u32; LANES]; 256];
    let mut m = 0;
    while m < 256 {
        let (mut lane, mut n) = (0, 0);
        while lane < LANES {
            if m & (1 << lane) != 0 {
                table[m][n] = lane as u32;
                n += 1;
            }
            lane += 1;
        }
        m += 1;
    }
    table
};

/// [`gaussian_prefiltered`] written with AVX2 and FMA intrinsics: the same `f32` quantity `S`,
/// its multiply-adds fused (the margin covers both roundings), one vector of [`LANES`] slots at
/// a time. The lanes kept by the pre-test become a bit mask (`vcmpps` + `vmovmskps`), and
/// their slot numbers are packed to the front of a vector ([`LEFT_PACK`] plus the group's
/// first slot) and appended to a candidate list — no branch per vector, where the portable
/// loop's scalar compaction (64 steps per block with a candidate) was a third of a query's
/// time and walking the mask bit by bit mispredicts on R³×S² (a candidate in a third of the
/// vectors). The candidates may differ from the portable loop's (other
/// roundings of `S`), but both keep every term the exact test keeps, whose exact terms follow
/// in slot order: the sum is bit for bit the portable one.
///
/// # Safety
/// The processor must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma,popcnt")]
pub(crate) unsafe fn gaussian_prefiltered_avx2<O: Orientation>(
    grid: &CellGrid,
    narrow: &NarrowColumns,
    k: &Kernel<O>,
    p: &Vec3,
    ob: &[f64; 4],
    radius: f64,
) -> f64 {
    use std::arch::x86_64::*;
    let o = &narrow.origin;
    let splat = |v: f32| _mm256_set1_ps(v);
    let pn = [0, 1, 2].map(|i| splat((p[i] - o[i]) as f32));
    let on = ob.map(|v| splat((narrow.kappa * v) as f32));
    let (inv, threshold) = (splat(narrow.inv_two_sigma2), splat(narrow.threshold));
    let sign_bit = splat(-0.0);
    let groups = &narrow.groups;
    let mut kept = KeptTerms::new();
    let mut candidates = [0u32; CANDIDATE_BATCH + LANES];
    let mut n = 0;
    let drain = |candidates: &[u32], kept: &mut KeptTerms| {
        for &slot in candidates {
            push_exact(&narrow.rows[slot as usize], k, p, ob, kept);
        }
    };
    // One range of look-ahead: the next range's chord (a square root), cell coordinates and
    // cell-start loads are issued before this range's scan, so they run during it instead of
    // after its mispredicted loop exit.
    let mut ranges = grid.ranges_near(p, radius);
    let mut next = ranges.next();
    while let Some((start, end)) = next {
        next = ranges.next();
        let (first, last) = (start / LANES, end.div_ceil(LANES));
        // Columns are padded to whole groups (`CellGrid::build`), so this holds; it makes every
        // load below in bounds.
        assert!(last <= groups.len());
        for group in first..last {
            // SAFETY: group < last <= groups.len(); each quantity is 32-byte aligned.
            let base = unsafe { groups.as_ptr().add(group) }.cast::<f32>();
            let load = |q: usize| unsafe { _mm256_load_ps(base.add(q * LANES)) };
            let dx = _mm256_sub_ps(load(0), pn[0]);
            let dy = _mm256_sub_ps(load(1), pn[1]);
            let dz = _mm256_sub_ps(load(2), pn[2]);
            let d2 = _mm256_fmadd_ps(dz, dz, _mm256_fmadd_ps(dy, dy, _mm256_mul_ps(dx, dx)));
            let dot = _mm256_fmadd_ps(
                load(6),
                on[3],
                _mm256_fmadd_ps(
                    load(5),
                    on[2],
                    _mm256_fmadd_ps(load(4), on[1], _mm256_mul_ps(load(3), on[0])),
                ),
            );
            // S = |D| − d²·inv, one rounding.
            let e = _mm256_fnmadd_ps(d2, inv, _mm256_andnot_ps(sign_bit, dot));
            // Ordered comparison: the NaN positions of padding slots never pass.
            let mask = _mm256_movemask_ps(_mm256_cmp_ps::<_CMP_GE_OQ>(e, threshold)) as usize;
            // Slot numbers are below u32::MAX (`CellGrid`), so 32-bit lanes hold them.
            // SAFETY: an unaligned load of the 8 entries of one table row.
            let offsets = unsafe { _mm256_loadu_si256(LEFT_PACK[mask].as_ptr().cast()) };
            let packed =
                _mm256_add_epi32(offsets, _mm256_set1_epi32((group * LANES) as u32 as i32));
            // SAFETY: n <= CANDIDATE_BATCH, and the array has LANES more entries.
            unsafe { _mm256_storeu_si256(candidates.as_mut_ptr().add(n).cast(), packed) };
            n += mask.count_ones() as usize;
            if n > CANDIDATE_BATCH {
                drain(&candidates[..n], &mut kept);
                n = 0;
            }
        }
    }
    drain(&candidates[..n], &mut kept);
    kept.finish()
}
