//! The two orientation domains of the thesis: unit quaternions (S³, double cover of SO(3)) for
//! SE(3) densities, and axial directions on S² for R³×S² densities (surface normals, edge
//! tangents). Everything that differs between them lives here, behind one trait.

use crate::rng::{Normals, Rng};
use crate::rotation::{self, Pose, Quat, Vec3};
use crate::special;
use std::f64::consts::PI;

/// An orientation space embedded as unit vectors of R^D with antipodal symmetry `o ≡ −o`.
pub trait Orientation: Copy + Send + Sync + 'static {
    /// Embedding dimension: 4 for quaternions, 3 for directions.
    const DIM: usize;
    /// Human-readable name used in error messages.
    const NAME: &'static str;
    type Value: Copy + Send + Sync + std::fmt::Debug + PartialEq;

    fn dot(a: &Self::Value, b: &Self::Value) -> f64;
    fn from_slice(s: &[f64]) -> Self::Value;
    fn write(v: &Self::Value, out: &mut [f64]);
    fn negate(v: &Self::Value) -> Self::Value;
    /// Validate and renormalise an input orientation.
    fn checked(v: &Self::Value, what: &dyn Fn() -> String) -> crate::Result<Self::Value>;
    /// Orientation after the rigid motion `pose`.
    fn transform(pose: &Pose, v: &Self::Value) -> Self::Value;
    /// vMF concentration `κ` whose unnormalised kernel `e^{−κ(1−|μ·θ|)}` falls to `e⁻¹` at the
    /// bandwidth angle `σ` (Nuklei's convention): `1/(1 − cos(σ/2))` on S³ (a rotation of
    /// angle σ moves a quaternion by σ/2 on S³), `1/(1 − cos σ)` on S².
    fn kappa_from_angle(sigma: f64) -> f64;
    /// `ln(C_D(κ) e^κ)`: log of the vMF density at its mode w.r.t. the surface measure of S^{D−1}
    /// (areas 2π² and 4π). The vMF is `F(θ) = C_D(κ) e^{κ μ·θ} = C_D(κ) e^κ e^{−κ(1−μ·θ)}`.
    fn ln_vmf_mode(kappa: f64) -> f64;
    /// `ln ∫ e^{−κ(1−|μ·θ|)} dθ` over S^{D−1}: normaliser of Nuklei's orientation factor.
    fn ln_nuklei_orientation_integral(kappa: f64) -> f64;
    /// A draw from the vMF of mean `mu` and concentration `kappa` (Wood 1994).
    fn sample_vmf(mu: &Self::Value, kappa: f64, rng: &mut Rng) -> Self::Value {
        Self::sample_vmf_with(mu, &VmfSampler::new(Self::DIM, kappa), rng)
    }
    /// [`Orientation::sample_vmf`] with the sampler's constants computed beforehand (the same
    /// draws).
    fn sample_vmf_with(mu: &Self::Value, sampler: &VmfSampler, rng: &mut Rng) -> Self::Value;
    /// A draw from the uniform distribution on S^{D−1}.
    fn sample_uniform(rng: &mut Rng) -> Self::Value;
}

/// Unit quaternions `(w, x, y, z)`.
#[derive(Debug, Clone, Copy)]
pub struct Quaternion;

/// Axial unit directions of S².
#[derive(Debug, Clone, Copy)]
pub struct Direction;

/// How the vMF of one kernel is sampled, with the constants it needs computed once per kernel.
///
/// Two exact methods for the component `W = μ·X` (and, for the first, the tangent direction):
///
/// * **Chi-square proposal** (κ ≥ [`CHI_SQUARE_MIN_KAPPA`]): with `y = 1 − W`, the vMF marginal
///   on S^{p−1} is `∝ e^{−κy} (y(2 − y))^{(p−3)/2}` on `[0, 2]`: on S³ (`p = 4`)
///   `e^{−κy} √y √(2 − y)`, on S² (`p = 3`) `e^{−κy}`. The proposal `y = |Z|²/(2κ)`, `Z ~ N(0, I_{p−1})`, is Gamma((p−1)/2, rate κ), i.e.
///   `∝ e^{−κy} y^{(p−3)/2}`; accepting with probability `√(1 − y/2)` (S³; `u² < 1 − y/2` for
///   `u ~ U[0,1)`) or `[y < 2]` (S²) leaves exactly the marginal. The acceptance depends on
///   `|Z|` only, so `Z/|Z|` — uniform on the sphere S^{p−2} of tangent directions and
///   independent of `|Z|` — is the tangent direction, and the tangent part of the draw is
///   `√(1 − W²)·Z/|Z| = Z·√((2 − y)/(2κ))` (since `1 − W² = y(2 − y)`, `|Z|² = 2κy`). One
///   square root, `p − 1` ziggurat normals and (S³) one uniform per proposal: no exponential,
///   no logarithm, no rejection loop for the direction. Acceptance: S³ 0.89 at κ = 4, 0.996 at
///   κ = 89 (σ_r = 0.3 rad); S² `1 − e^{−2κ}`.
/// * **Wood (1994)** for broad kernels (κ below the threshold, where the chi-square proposal
///   is mostly rejected — its acceptance tends to 0 with κ): `b = (−2κ + √(4κ² + (p−1)²))/(p−1)`,
///   `x₀ = (1−b)/(1+b)`, `c = κx₀ + (p−1) ln(1−x₀²)` (used through `1/(1 − x₀²)`, see
///   [`wood_w`]); the tangent direction then comes separately.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VmfSampler {
    dim: usize,
    kappa: f64,
    /// `1/(2κ)`: the chi-square proposal's scale.
    half_inv_kappa: f64,
    chi_square: bool,
    b: f64,
    x0: f64,
    /// `1/(1 − x₀²)`, from `1 − x₀² = 4b/(1+b)²` (no cancellation when `x₀ → 1`).
    inv_one_minus_x0_sq: f64,
}

/// Concentration from which [`VmfSampler`] uses the chi-square proposal (σ_r ≤ 1.45 rad on S³,
/// ≤ 0.72 rad on S²; acceptance there 0.89 on S³); below it, Wood's sampler, whose acceptance
/// stays high for broad kernels.
pub const CHI_SQUARE_MIN_KAPPA: f64 = 4.0;

impl VmfSampler {
    pub fn new(dim: usize, kappa: f64) -> VmfSampler {
        let m = (dim - 1) as f64;
        let b = m / (2.0 * kappa + (4.0 * kappa * kappa + m * m).sqrt()); // stable form of b
        let x0 = (1.0 - b) / (1.0 + b);
        VmfSampler {
            dim,
            kappa,
            half_inv_kappa: 0.5 / kappa,
            chi_square: kappa >= CHI_SQUARE_MIN_KAPPA,
            b,
            x0,
            inv_one_minus_x0_sq: (1.0 + b) * (1.0 + b) / (4.0 * b),
        }
    }

    /// The concentration these constants are for.
    pub fn kappa(&self) -> f64 {
        self.kappa
    }

    /// Whether draws use the chi-square proposal (else Wood's sampler).
    pub fn uses_chi_square(&self) -> bool {
        self.chi_square
    }
}

/// The chi-square proposal of [`VmfSampler`] on S^{M}: `(W, T)` with `T` the tangent part
/// (`|T|² = 1 − W²`, direction uniform on S^{M−1}). `M = 3` for quaternions, 2 for directions.
#[inline(always)]
fn chi_square_vmf<const M: usize>(half_inv_kappa: f64, rng: &mut Rng) -> (f64, [f64; M]) {
    let normals = Normals::table();
    loop {
        let mut z = [0.0; M];
        for c in z.iter_mut() {
            *c = normals.draw(rng);
        }
        let r2: f64 = z.iter().map(|c| c * c).sum();
        let y = r2 * half_inv_kappa;
        let accept = if M == 3 {
            let u = rng.uniform();
            u * u < 1.0 - 0.5 * y
        } else {
            y < 2.0
        };
        if accept {
            let f = ((2.0 - y) * half_inv_kappa).sqrt();
            return (1.0 - y, z.map(|c| c * f));
        }
    }
}

/// Wood's sampler: draw `Z ~ Beta((p−1)/2, (p−1)/2)`, `W = (1 − (1+b)Z)/(1 − (1−b)Z)`, accept
/// when `κW + (p−1) ln(1 − x₀W) − c ≥ ln U`. With `c` expanded and `t = (1 − x₀W)/(1 − x₀²)`
/// that is `κ(W − x₀) + (p−1) ln t ≥ ln U`, i.e. `t^{p−1} ≥ U e^{−κ(W − x₀)}`: one exponential
/// where the logarithmic form took two logarithms (its squeeze `ln y ≥ 1 − 1/y` around
/// `y = 1 − x₀W ≈ 0.02` never held at σ_r = 0.3 rad; the logarithms were a tenth of a draw).
/// `t ∈ [1/(1+x₀), 1/(1−x₀)]`, so `t^{p−1}` neither overflows nor underflows for the
/// concentrations of [`crate::limits`]; an `e^{−κ(W−x₀)}` overflowing to ∞ rejects, as the
/// exact test does.
#[inline]
fn wood_w(wood: &VmfSampler, rng: &mut Rng) -> f64 {
    let VmfSampler {
        dim,
        kappa,
        b,
        x0,
        inv_one_minus_x0_sq,
        ..
    } = *wood;
    if kappa < 1e-12 {
        // Uniform on the sphere: the marginal of W is Beta((p−1)/2,(p−1)/2) mapped to [−1,1].
        return 2.0 * beta_half_dim(dim, rng) - 1.0;
    }
    loop {
        let z = beta_half_dim(dim, rng);
        let w = (1.0 - (1.0 + b) * z) / (1.0 - (1.0 - b) * z);
        let u = rng.uniform_open0();
        let t = (1.0 - x0 * w) * inv_one_minus_x0_sq;
        let t_power = if dim == 4 { t * t * t } else { t * t };
        if t_power >= u * (-kappa * (w - x0)).exp() {
            return w.clamp(-1.0, 1.0);
        }
    }
}

/// `Z ~ Beta((p−1)/2, (p−1)/2)` for p = 3 (uniform) and p = 4 (Beta(3/2, 3/2)). Beta(3/2, 3/2)
/// is the law of `(1 + X)/2` for `X` the abscissa of a point uniform in the unit disc, whose
/// density is ∝ √(1 − x²); the point comes by rejection from the square (accepted with
/// probability π/4), cheaper than a square root and a cosine.
#[inline]
fn beta_half_dim(dim: usize, rng: &mut Rng) -> f64 {
    match dim {
        3 => rng.uniform(),
        4 => {
            let ((x, _), _) = unit_disc(rng);
            0.5 * (1.0 + x)
        }
        _ => unreachable!("only S² and S³ are supported"),
    }
}

/// A point uniform in the open unit disc, and its squared radius in (0, 1), by rejection from
/// the square `[−1, 1)²`.
#[inline]
fn unit_disc(rng: &mut Rng) -> ((f64, f64), f64) {
    loop {
        let x = 2.0 * rng.uniform() - 1.0;
        let y = 2.0 * rng.uniform() - 1.0;
        let s = x * x + y * y;
        if s < 1.0 && s > 0.0 {
            return ((x, y), s);
        }
    }
}

/// Uniform direction on S² by Marsaglia's (1972) method, without trigonometry: for `(a, b)`
/// uniform in the unit disc, `s = a² + b²`, the point `(2a√(1−s), 2b√(1−s), 1 − 2s)`.
#[inline]
fn uniform_s2_marsaglia(rng: &mut Rng) -> Vec3 {
    let ((a, b), s) = unit_disc(rng);
    let f = 2.0 * (1.0 - s).sqrt();
    [a * f, b * f, 1.0 - 2.0 * s]
}

/// `(cos φ, sin φ)` for `φ` uniform on the circle, without trigonometry: the angle of a point
/// uniform in the disc, doubled, `((a² − b²)/s, 2ab/s)`.
#[inline]
fn uniform_circle(rng: &mut Rng) -> (f64, f64) {
    let ((a, b), s) = unit_disc(rng);
    ((a * a - b * b) / s, 2.0 * a * b / s)
}

/// Uniform direction on S² (Archimedes: z uniform in [−1, 1]).
#[inline]
fn uniform_s2(rng: &mut Rng) -> Vec3 {
    let z = 2.0 * rng.uniform() - 1.0;
    let phi = 2.0 * PI * rng.uniform();
    let r = (1.0 - z * z).max(0.0).sqrt();
    let (s, c) = phi.sin_cos();
    [r * c, r * s, z]
}

impl Orientation for Quaternion {
    const DIM: usize = 4;
    const NAME: &'static str = "quaternion";
    type Value = Quat;

    #[inline]
    fn dot(a: &Quat, b: &Quat) -> f64 {
        rotation::dot4(a, b)
    }
    #[inline]
    fn from_slice(s: &[f64]) -> Quat {
        [s[0], s[1], s[2], s[3]]
    }
    #[inline]
    fn write(v: &Quat, out: &mut [f64]) {
        out[..4].copy_from_slice(v);
    }
    #[inline]
    fn negate(v: &Quat) -> Quat {
        [-v[0], -v[1], -v[2], -v[3]]
    }
    fn checked(v: &Quat, what: &dyn Fn() -> String) -> crate::Result<Quat> {
        rotation::checked_unit_quat(v, what)
    }
    #[inline]
    fn transform(pose: &Pose, v: &Quat) -> Quat {
        rotation::qmul(&pose.q, v)
    }
    fn kappa_from_angle(sigma: f64) -> f64 {
        1.0 / (1.0 - (0.5 * sigma).cos())
    }
    fn ln_vmf_mode(kappa: f64) -> f64 {
        // C₄(κ) = κ / (4π² I₁(κ)), so ln(C₄ e^κ) = ln κ − ln 4π² − ln(I₁(κ) e^{−κ}).
        if kappa < 1e-8 {
            return -(2.0 * PI * PI).ln();
        }
        kappa.ln() - (4.0 * PI * PI).ln() - special::bessel_i1e(kappa).ln()
    }
    fn ln_nuklei_orientation_integral(kappa: f64) -> f64 {
        // ∫_{S³} f(|μ·θ|) dθ = 4π ∫₀^π f(|cos t|) sin²t dt = 8π ∫₀^{π/2} e^{−κ(1−cos t)} sin²t dt.
        // Composite Simpson on [0, t_max], beyond which the integrand is below e^{−700}.
        let t_max = if kappa > 0.0 {
            (PI / 2.0).min((1400.0 / kappa).sqrt() * 1.2)
        } else {
            PI / 2.0
        };
        let n = 20_000;
        let h = t_max / n as f64;
        let f = |t: f64| (-kappa * (1.0 - t.cos())).exp() * t.sin().powi(2);
        let mut s = f(0.0) + f(t_max);
        for i in 1..n {
            s += f(i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 };
        }
        (8.0 * PI * s * h / 3.0).ln()
    }
    fn sample_vmf_with(mu: &Quat, sampler: &VmfSampler, rng: &mut Rng) -> Quat {
        // Draw around the identity (mean e_w), then left-multiply by μ: q ↦ μ ⊗ q is an isometry
        // of S³ taking the identity to μ, so it carries the vMF of mean 1 to that of mean μ.
        if sampler.chi_square {
            let (w, t) = chi_square_vmf::<3>(sampler.half_inv_kappa, rng);
            return rotation::qmul(mu, &[w, t[0], t[1], t[2]]);
        }
        let w = wood_w(sampler, rng);
        let v = uniform_s2_marsaglia(rng);
        let s = (1.0 - w * w).max(0.0).sqrt();
        rotation::qmul(mu, &[w, s * v[0], s * v[1], s * v[2]])
    }
    fn sample_uniform(rng: &mut Rng) -> Quat {
        let q = [rng.normal(), rng.normal(), rng.normal(), rng.normal()];
        rotation::normalize4(&q)
    }
}

impl Orientation for Direction {
    const DIM: usize = 3;
    const NAME: &'static str = "direction";
    type Value = Vec3;

    #[inline]
    fn dot(a: &Vec3, b: &Vec3) -> f64 {
        rotation::dot3(a, b)
    }
    #[inline]
    fn from_slice(s: &[f64]) -> Vec3 {
        [s[0], s[1], s[2]]
    }
    #[inline]
    fn write(v: &Vec3, out: &mut [f64]) {
        out[..3].copy_from_slice(v);
    }
    #[inline]
    fn negate(v: &Vec3) -> Vec3 {
        [-v[0], -v[1], -v[2]]
    }
    fn checked(v: &Vec3, what: &dyn Fn() -> String) -> crate::Result<Vec3> {
        rotation::checked_unit_vec(v, what)
    }
    #[inline]
    fn transform(pose: &Pose, v: &Vec3) -> Vec3 {
        rotation::rotate(&pose.q, v)
    }
    fn kappa_from_angle(sigma: f64) -> f64 {
        1.0 / (1.0 - sigma.cos())
    }
    fn ln_vmf_mode(kappa: f64) -> f64 {
        // C₃(κ) e^κ = κ / (2π (1 − e^{−2κ})) (Eq. 2.20).
        if kappa < 1e-8 {
            return -(4.0 * PI).ln();
        }
        kappa.ln() - (2.0 * PI).ln() - special::ln_one_minus_exp_neg(2.0 * kappa)
    }
    fn ln_nuklei_orientation_integral(kappa: f64) -> f64 {
        // ∫_{S²} e^{−κ(1−|μ·θ|)} dθ = 2 · 2π ∫₀¹ e^{−κ(1−u)} du = 4π (1 − e^{−κ}) / κ.
        if kappa < 1e-8 {
            return (4.0 * PI).ln();
        }
        (4.0 * PI).ln() + special::ln_one_minus_exp_neg(kappa) - kappa.ln()
    }
    fn sample_vmf_with(mu: &Vec3, sampler: &VmfSampler, rng: &mut Rng) -> Vec3 {
        // (W, T): T = (t₁, t₂) the tangent part in the frame (e1, e2) of μ's tangent plane.
        let (w, t) = if sampler.chi_square {
            chi_square_vmf::<2>(sampler.half_inv_kappa, rng)
        } else {
            let w = wood_w(sampler, rng);
            let (cp, sp) = uniform_circle(rng);
            let s = (1.0 - w * w).max(0.0).sqrt();
            (w, [s * cp, s * sp])
        };
        // Orthonormal frame (e1, e2, μ).
        let e1 = rotation::normalize3(&rotation::any_perpendicular(mu));
        let e2 = rotation::cross(mu, &e1);
        let mut out = [0.0; 3];
        for k in 0..3 {
            out[k] = t[0] * e1[k] + t[1] * e2[k] + w * mu[k];
        }
        out
    }
    fn sample_uniform(rng: &mut Rng) -> Vec3 {
        uniform_s2(rng)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Mean resultant length `E[μ·X]` of the vMF on S^{p−1}: `A_p(κ) = I_{p/2}(κ)/I_{p/2−1}(κ)`;
    /// S²: `coth κ − 1/κ`; S³: `I₂(κ)/I₁(κ) = I₀/I₁ − 2/κ`.
    fn mean_resultant_s2(k: f64) -> f64 {
        1.0 / k.tanh() - 1.0 / k
    }

    #[test]
    fn wood_s2_mean_resultant() {
        let mut rng = Rng::stream(11, 0);
        for kappa in [0.5, 5.0, 80.0] {
            let n = 100_000;
            let mu = rotation::normalize3(&[0.3, -0.4, 0.8]);
            let mut s = 0.0;
            let mut s2 = 0.0;
            for _ in 0..n {
                let x = Direction::sample_vmf(&mu, kappa, &mut rng);
                assert!((rotation::norm3(&x) - 1.0).abs() < 1e-12);
                let d = rotation::dot3(&x, &mu);
                s += d;
                s2 += d * d;
            }
            let mean = s / n as f64;
            let sd = (s2 / n as f64 - mean * mean).sqrt();
            let want = mean_resultant_s2(kappa);
            assert!(
                (mean - want).abs() < 5.0 * sd / (n as f64).sqrt(),
                "κ={kappa}: {mean} vs {want}"
            );
        }
    }

    /// `n` draws `X` of the vMF around the pole (identity quaternion, `+z` direction) with
    /// `sampler`'s method forced to `chi_square`: `(W = pole·X, tangent part of X)`.
    fn pole_draws(
        dim: usize,
        kappa: f64,
        chi_square: bool,
        n: usize,
        seed: u64,
    ) -> Vec<(f64, Vec<f64>)> {
        let sampler = VmfSampler {
            chi_square,
            ..VmfSampler::new(dim, kappa)
        };
        let mut rng = Rng::stream(seed, dim as u64 + 10 * chi_square as u64);
        (0..n)
            .map(|_| match dim {
                4 => {
                    let q = Quaternion::sample_vmf_with(&[1.0, 0.0, 0.0, 0.0], &sampler, &mut rng);
                    (q[0], q[1..].to_vec())
                }
                _ => {
                    let v = Direction::sample_vmf_with(&[0.0, 0.0, 1.0], &sampler, &mut rng);
                    (v[2], v[..2].to_vec())
                }
            })
            .collect()
    }

    /// Both vMF methods (Wood's and the chi-square proposal) on S³ and S² draw `W = μ·X` with
    /// the vMF marginal density `∝ e^{κw}(1 − w²)^{(p−3)/2}` on [−1, 1]: binned frequencies
    /// within 5 binomial standard errors of that law (integrated by Simpson's rule), at the
    /// concentration of σ_r = 0.3 rad on S³ (κ ≈ 89), broad ones (the chi-square proposal is
    /// exact at any κ, only slower where it is not used) and a sharp one. Every draw is a unit
    /// vector.
    #[test]
    fn vmf_marginal_follows_the_vmf_law_with_both_methods() {
        for (dim, kappa) in [
            (4, Quaternion::kappa_from_angle(0.3)),
            (4, 2.0),
            (4, CHI_SQUARE_MIN_KAPPA),
            (4, 3000.0),
            (3, 22.6),
            (3, 1.0),
        ] {
            for chi_square in [false, true] {
                let n = 200_000;
                let draws = pole_draws(dim, kappa, chi_square, n, 21);
                // Bins in s = 1 − w, geometric from the mode outwards, so every bin holds draws.
                let edges: Vec<f64> = (0..=12)
                    .map(|k| (2.0f64).min(0.3 / kappa * 1.8f64.powi(k) - 0.3 / kappa))
                    .collect();
                // Bin b (1 ≤ b ≤ edges.len()) holds s in [bounds[b − 1], bounds[b]).
                let bounds: Vec<f64> = edges.iter().copied().chain([2.0]).collect();
                let mut counts = vec![0usize; bounds.len()];
                for (w, t) in &draws {
                    let norm2 = w * w + t.iter().map(|c| c * c).sum::<f64>();
                    assert!((norm2 - 1.0).abs() < 1e-12, "|X|² = {norm2}");
                    counts[edges.partition_point(|&e| e <= 1.0 - w)] += 1;
                }
                // Unnormalised density of s on [0, 2]: e^{−κs}(s(2 − s))^{(p−3)/2}.
                let f = |s: f64| {
                    (-kappa * s).exp() * (s * (2.0 - s)).max(0.0).powf((dim as f64 - 3.0) / 2.0)
                };
                let integral = |a: f64, b: f64| {
                    let m = 2000;
                    let h = (b - a) / m as f64;
                    let inner: f64 = (1..m)
                        .map(|i| f(a + i as f64 * h) * if i % 2 == 1 { 4.0 } else { 2.0 })
                        .sum();
                    (f(a) + f(b) + inner) * h / 3.0
                };
                // Bin by bin: each bin is resolved by the rule, however sharp the law.
                let mass: Vec<f64> = bounds.windows(2).map(|w| integral(w[0], w[1])).collect();
                let total: f64 = mass.iter().sum();
                for b in 1..bounds.len() {
                    let p = mass[b - 1] / total;
                    let c = counts[b] as f64;
                    let se = (n as f64 * p * (1.0 - p)).sqrt();
                    assert!(
                        (c - n as f64 * p).abs() < 5.0 * se + 1.0,
                        "p = {dim}, κ = {kappa}, chi-square {chi_square}, bin {b}: {c} vs {}",
                        n as f64 * p
                    );
                }
            }
        }
    }

    /// The tangent direction `T/|T|` of both methods is uniform on S^{p−2} and independent of
    /// `W`: in each half of the draws split at the median of `W`, every squared component of
    /// `T/|T|` has mean `1/(p−1)` (variance of one: S²'s `1/5 − 1/9`, S¹'s `3/8 − 1/4`) and
    /// every product of two components mean 0 (variance `1/15` on S², `1/8` on S¹), within 5
    /// standard errors.
    #[test]
    fn vmf_tangent_direction_is_uniform_and_independent_of_w() {
        for (dim, kappa) in [(4, 89.0), (4, 2.0), (3, 22.6), (3, 1.0)] {
            for chi_square in [false, true] {
                let n = 100_000;
                let mut draws = pole_draws(dim, kappa, chi_square, n, 5);
                draws.sort_by(|a, b| a.0.total_cmp(&b.0));
                let m = dim - 1;
                let (var_sq, var_prod) = if m == 3 {
                    (1.0 / 5.0 - 1.0 / 9.0, 1.0 / 15.0)
                } else {
                    (3.0 / 8.0 - 1.0 / 4.0, 1.0 / 8.0)
                };
                for half in draws.chunks(n / 2) {
                    let k = half.len() as f64;
                    for i in 0..m {
                        for j in i..m {
                            let mean = half
                                .iter()
                                .map(|(_, t)| {
                                    let r2: f64 = t.iter().map(|c| c * c).sum();
                                    t[i] * t[j] / r2
                                })
                                .sum::<f64>()
                                / k;
                            let (want, var) = if i == j {
                                (1.0 / m as f64, var_sq)
                            } else {
                                (0.0, var_prod)
                            };
                            assert!(
                                (mean - want).abs() < 5.0 * (var / k).sqrt(),
                                "p = {dim}, κ = {kappa}, chi-square {chi_square}, E[t{i}t{j}] = {mean}"
                            );
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn quaternion_kappa_hits_e_inverse_at_bandwidth() {
        let sigma = 0.3;
        let kappa = Quaternion::kappa_from_angle(sigma);
        let q = rotation::from_axis_angle(&[0.0, 0.0, 1.0], sigma);
        let val = (-kappa * (1.0 - q[0].abs())).exp();
        assert!((val - (-1.0f64).exp()).abs() < 1e-12);
    }
}
