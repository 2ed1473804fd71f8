//! Special functions for the normalising constants of the kernels.

/// Exponentially scaled modified Bessel function of the first kind, order one:
/// `I₁(x) e^{−x}` for `x ≥ 0`.
///
/// Power series `I₁(x) = Σₖ (x/2)^{2k+1} / (k! (k+1)!)` below `x = 20` (terms are positive, so
/// the sum is accurate to rounding), Hankel's asymptotic expansion
/// `I₁(x) e^{−x} ≈ (2πx)^{−1/2} Σₖ (−1)ᵏ aₖ(1) / xᵏ` above it, whose smallest term there is
/// below 1e-16 relative.
pub fn bessel_i1e(x: f64) -> f64 {
    assert!(x >= 0.0, "bessel_i1e needs x >= 0");
    if x < 20.0 {
        let h = 0.5 * x;
        let h2 = h * h;
        let mut term = h; // k = 0
        let mut sum = term;
        let mut k = 0.0;
        while term > sum * 1e-17 {
            k += 1.0;
            term *= h2 / (k * (k + 1.0));
            sum += term;
        }
        sum * (-x).exp()
    } else {
        // aₖ(ν) = Π_{j=1..k} (4ν² − (2j−1)²) / (k! 8ᵏ), ν = 1, alternating sign.
        let mu = 4.0;
        let mut term = 1.0;
        let mut sum = 1.0;
        for k in 1..30 {
            let j = (2 * k - 1) as f64;
            let next = -term * (mu - j * j) / (k as f64 * 8.0 * x);
            if next.abs() > term.abs() {
                break;
            }
            term = next;
            sum += term;
            if term.abs() < 1e-17 * sum.abs() {
                break;
            }
        }
        sum / (2.0 * std::f64::consts::PI * x).sqrt()
    }
}

/// `ln(1 − e^{−x})` for `x > 0`, accurate for small and large `x`.
#[inline]
pub fn ln_one_minus_exp_neg(x: f64) -> f64 {
    if x < std::f64::consts::LN_2 {
        (-(-x).exp_m1()).ln()
    } else {
        (-(-x).exp()).ln_1p()
    }
}

/// Nuklei's fast approximation of `e^{−x}` for `x ≥ 0`: `1 / p(x)⁴` with a degree-6 polynomial
/// `p` (coefficients from Nuklei's documentation). Used only by the compatibility kernel.
#[inline]
pub fn nuklei_fast_exp_neg(x: f64) -> f64 {
    let p = 1.0
        + x * (0.249_998_684_2
            + x * (0.031_257_583_2
                + x * (0.002_591_371_2
                    + x * (0.000_171_562_0 + x * (0.000_005_430_2 + x * 0.000_000_690_6)))));
    let p2 = p * p;
    1.0 / (p2 * p2)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn i1e_reference_values() {
        // Reference values of I₁(x)e^{−x} from scipy.special.ive(1, x) (an independent library).
        let cases = [
            (0.0, 0.0),
            (1e-3, 4.995_003_123_542_212e-4),
            (1.0, 0.207_910_415_349_708_42),
            (10.0, 0.121_262_681_384_455_52),
            (19.99, 0.087_527_241_948_286_23),
            (20.0, 0.087_506_222_183_288_64),
            (100.0, 0.039_744_153_025_130_256),
        ];
        for (x, want) in cases {
            let got = bessel_i1e(x);
            let tol = 1e-12 * want + 1e-300;
            assert!((got - want).abs() < tol, "I1e({x}) = {got}, want {want}");
        }
    }

    #[test]
    fn i1e_continuous_at_switch() {
        let a = bessel_i1e(20.0 - 1e-9);
        let b = bessel_i1e(20.0 + 1e-9);
        // The slope there is ≈ −2.1e-3, so a 2e-9 step changes the value by ≈ 4e-12.
        assert!((a - b).abs() < 1e-11, "{a} vs {b}");
    }

    #[test]
    fn fast_exp_close_to_exp_on_its_range() {
        for i in 0..80 {
            let x = i as f64 * 0.1;
            let rel = (nuklei_fast_exp_neg(x) - (-x).exp()).abs() / (-x).exp();
            assert!(rel < 1e-3, "x = {x}: rel err {rel}");
        }
    }
}
