//! `e^x` for the kept terms of truncated kernel sums: branch-free, so that a loop over a batch
//! of exponents compiles to vector instructions (4 lanes of f64 with AVX2), and with a proven
//! relative error bound [`EXP_REL_ERROR`] that [`super::Kernel::truncation_bound`] includes.
//!
//! **Method** (Cody & Waite 1980). For `x ∈ [EXP_MIN, 0]`: `k = round(x/ln 2)` by adding and
//! subtracting `1.5·2⁵²` (exact for `|x/ln 2| < 2⁵¹`), `r = (x − k·L_hi) − k·L_lo` with
//! `L_hi + L_lo = ln 2` and `L_hi` carrying 32 significant bits, so `k·L_hi` is exact for
//! `|k| < 2²⁰`; then `e^x = 2^k · e^r` with `e^r` by its Taylor polynomial of degree 12 in
//! Horner form and `2^k` built in the exponent bits (`k ≥ −1022`: a normal number). Values of
//! `x` below [`EXP_MIN`] give 0, as the truncation would drop them anyway.
//!
//! **Error bound.** `|r| ≤ ln 2/2 + 2⁻⁴⁰ < 0.3466`.
//! * Reduction: `k·L_hi` and `x − k·L_hi` are exact (Sterbenz); `k·L_lo` and the last
//!   subtraction round once each, `|L_lo| < 2⁻³²`, so `r` is within `u|r| + 2u·2⁻³²·1022`
//!   of `x − k ln 2 + k(ln 2 − L_hi − L_lo)`, and `|ln 2 − L_hi − L_lo| < 2⁻⁸⁵` (half an ulp of
//!   `L_lo`), times `|k| ≤ 1022` below `2⁻⁷⁵`: the absolute error of `r` is below `1.2u`
//!   (`u = 2⁻⁵³`), a relative error of `e^r` below `1.2u`.
//! * Truncation of the series: `|r|¹³/13! · e^{|r|} < 2.4·10⁻¹⁶ ≈ 2.2u`.
//! * Horner in floating point: step `j` computes `p_j = 1/j! + r·p_{j+1}` with two roundings,
//!   at most `2u|p_j|`, and that error reaches the result multiplied by `r^j`. With
//!   `|p_j| ≤ Σ_{i≥j} |r|^{i−j}/i!`: `|p₀| ≤ e^{|r|}` (one rounding, the last addition),
//!   `|p₁||r| ≤ e^{|r|} − 1 < 0.42`, `|p₂|r²| < 0.064`, … — in all under
//!   `u e^{|r|} + 2u(0.42 + 0.064 + 0.008 + …) < 2.5u`, i.e. below `3.6u` relative to
//!   `e^r ≥ e^{−|r|} > 0.707`.
//! * Scaling by `2^k` and the final product are exact.
//!
//! Together (1.2u + 2.2u + 3.6u, and products of `1 + δ` factors) `|exp_kept(x) − e^x| ≤ 8u·e^x
//! < EXP_REL_ERROR = 1e-15 · e^x`; measured worst over 1.1·10⁶ points against the system `exp`:
//! 4.7·10⁻¹⁶ ≈ 4.2u (the test).

/// Below this exponent `exp_kept` returns 0 (`e^{−708} ≈ 3.3·10⁻³⁰⁸`, the smallest power of
/// two built directly in the exponent bits is `2⁻¹⁰²²`).
pub const EXP_MIN: f64 = -708.0;

/// Relative error bound of [`exp_kept`] on `[EXP_MIN, 0]`.
pub const EXP_REL_ERROR: f64 = 1e-15;

const LOG2_E: f64 = std::f64::consts::LOG2_E;
/// `ln 2` split: `LN2_HI` has 32 significant bits (its low 21 mantissa bits are zero).
const LN2_HI: f64 = f64::from_bits(0x3FE6_2E42_FEE0_0000);
/// `ln 2 − LN2_HI` rounded to double.
const LN2_LO: f64 = 1.908_214_929_270_587_7e-10;
/// `1.5·2⁵²`: adding it rounds a number below 2⁵¹ in magnitude to an integer.
const ROUNDER: f64 = 6_755_399_441_055_744.0;

/// `1/j!` for `j = 0..=12`.
const INV_FACTORIAL: [f64; 13] = [
    1.0,
    1.0,
    0.5,
    1.0 / 6.0,
    1.0 / 24.0,
    1.0 / 120.0,
    1.0 / 720.0,
    1.0 / 5040.0,
    1.0 / 40320.0,
    1.0 / 362_880.0,
    1.0 / 3_628_800.0,
    1.0 / 39_916_800.0,
    1.0 / 479_001_600.0,
];

/// `e^x` within relative error [`EXP_REL_ERROR`] for `x ∈ [EXP_MIN, 0]`; 0 below `EXP_MIN`
/// (and for `−∞`). Branch-free. Not for positive `x`.
#[inline(always)]
pub fn exp_kept(x: f64) -> f64 {
    // Clamped first, so that the unused lanes of a select never compute with −∞ or NaN.
    let xc = x.max(EXP_MIN);
    let t = xc * LOG2_E + ROUNDER;
    let k = t - ROUNDER;
    let r = (xc - k * LN2_HI) - k * LN2_LO;
    let mut p = INV_FACTORIAL[12];
    for j in (0..12).rev() {
        p = INV_FACTORIAL[j] + r * p;
    }
    // The low bits of t hold k (two's complement within the 2⁵² range): 2^k from them.
    let ki = t.to_bits().wrapping_sub(ROUNDER.to_bits()) as i64;
    let scale = f64::from_bits(((ki + 1023) as u64) << 52);
    if x >= EXP_MIN {
        p * scale
    } else {
        0.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ln2_split_is_exact_enough() {
        // L_hi has 32 significant bits, and L_hi + L_lo rounds to ln 2.
        assert_eq!(LN2_HI.to_bits() & ((1 << 21) - 1), 0);
        assert_eq!(LN2_HI + LN2_LO, std::f64::consts::LN_2);
        assert!((LN2_HI - std::f64::consts::LN_2).abs() < 1e-9);
    }

    /// Worst relative difference to the system `exp` (itself within one ulp) over a dense grid
    /// of the kept range and the whole domain, including the points where `k` changes.
    #[test]
    fn relative_error_is_within_the_bound() {
        let mut worst: f64 = 0.0;
        let mut check = |x: f64| {
            let want = x.exp();
            let got = exp_kept(x);
            worst = worst.max(((got - want) / want).abs());
        };
        for i in 0..=1_000_000 {
            check(-40.0 * i as f64 / 1e6); // the exponents kernels keep (cutoffs up to 8.9)
        }
        for i in 0..=100_000 {
            check(EXP_MIN * i as f64 / 1e5);
        }
        for k in 0..1021 {
            let x = -(k as f64 + 0.5) * std::f64::consts::LN_2;
            check(x);
            check(x * (1.0 + 1e-16));
            check(x * (1.0 - 1e-16));
        }
        check(0.0);
        check(-1e-300);
        // The system exp contributes up to one ulp of the difference.
        assert!(
            worst < EXP_REL_ERROR - 2.3e-16,
            "worst relative error {worst:e}"
        );
        assert!(worst < 6e-16, "{worst:e}");
    }

    #[test]
    fn below_the_domain_is_zero() {
        assert_eq!(exp_kept(-708.5), 0.0);
        assert_eq!(exp_kept(-1e6), 0.0);
        assert_eq!(exp_kept(f64::NEG_INFINITY), 0.0);
        assert!(exp_kept(EXP_MIN) > 0.0);
        assert_eq!(exp_kept(0.0), 1.0);
    }
}
