//! Position × orientation kernels (Eq. 2.7, 2.16) and their normalising constants.
//!
//! With `d` the Euclidean distance between positions (metres) and `a = |μ_r·θ|` the absolute
//! cosine between orientations (quaternions or axial directions):
//!
//! * **Gaussian × antipodal vMF** (the thesis' kernel, default):
//!   unnormalised `K̃ = e^{−d²/(2σ_t²)} (e^{−κ(1−a)} + e^{−κ(1+a)})`, the sum of the two antipodal
//!   lobes of Eq. 2.10/2.17 written as in Eq. 2.12 (peak value `1 + e^{−2κ}`);
//!   normalised `K = (2πσ_t²)^{−3/2} · C_D(κ) e^κ / 2 · K̃`, integrating to one over R³ × S^{D−1}
//!   (uniform measure: area 2π² of S³, 4π of S²).
//! * **Nuklei compatibility** (`kernel="nuklei"`): triangular position factor
//!   `max(0, 1 − d/(2σ_t))`, orientation factor `e^{−κ(1−a)}` with Nuklei's fast exponential;
//!   normalised by `π(2σ_t)³/3` and by `∫ e^{−κ(1−a)}` over the sphere (computed with the exact
//!   exponential, so the normalised compatibility kernel integrates to one within ≈1e-3).
//!
//! `κ` comes from the bandwidth angle `σ_r` (radians) as in [`Orientation::kappa_from_angle`].
//!
//! **Truncation (Eq. 2.21) — the accuracy knob.** For tree evaluation, the Gaussian kernel is
//! set to zero where its exponent `−d²/(2σ_t²) − κ(1−a)` is below `−c²/2`, `c` the cutoff in
//! bandwidths; that zeroes every particle farther than `cσ_t` and those whose orientation is too
//! far. Each dropped kernel is below `2e^{−c²/2}` and weights sum to one, so the unnormalised
//! density is under-estimated by at most `2e^{−c²/2}` of a kernel's peak value. The kept terms'
//! exponentials come from [`exp_kept`] (vectorisable, relative error below
//! [`EXP_REL_ERROR`] = 1e-15), which adds at most `2·10⁻¹⁵` (the unnormalised density is below
//! the peak `1 + e^{−2κ}`) in either direction. Times the normalising constant for normalised
//! values: [`Kernel::truncation_bound`].
//!
//! The absolute bound says little where the density is small, since there many dropped tails add
//! up against a small value. Measured relative error `(exact − tree)/exact`, worst over 80 000
//! points where the density is ≥ 1 % of its maximum (10 000 SE(3) particles uniform in a 0.2 m
//! cube, σ_t = 5 mm, σ_r = 0.3 rad; points drawn from the density and from its 1.5×, 2×, 3×
//! wider versions):
//!
//! | cutoff c | absolute bound `2e^{−c²/2}` | worst relative error |
//! |---|---|---|
//! | 4   | 6.7e-4 | 5.7 % |
//! | 4.5 | 8.0e-5 | 0.76 % |
//! | 5 (default) | 7.5e-6 | 0.10 % |
//! | 5.5 | 5.4e-7 | 0.01 % |
//!
//! The cost of a query grows with the ball of radius `cσ_t` it scans (≈ c³). The Nuklei kernel
//! has compact positional support `2σ_t` and is evaluated exactly.

mod exp;

pub use exp::{exp_kept, EXP_MIN, EXP_REL_ERROR};
use crate::manifold::{Orientation, VmfSampler};
use crate::special::nuklei_fast_exp_neg;
use std::f64::consts::PI;
use std::marker::PhantomData;

/// Default truncation cutoff of the Gaussian kernel, in bandwidths (see the module's accuracy
/// table): the smallest of 4, 4.5, 5 that keeps the relative error ≤ 1 % wherever the density is
/// ≥ 1 % of its maximum, with a tenfold margin.
pub const DEFAULT_CUTOFF: f64 = 5.0;

/// Which kernel family a density uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum KernelKind {
    Gaussian,
    Nuklei,
}

impl KernelKind {
    pub fn parse(name: &str) -> crate::Result<KernelKind> {
        match name {
            "gaussian" => Ok(KernelKind::Gaussian),
            "nuklei" => Ok(KernelKind::Nuklei),
            other => Err(crate::invalid!(
                "kernel must be \"gaussian\" or \"nuklei\", got {other:?}"
            )),
        }
    }
    pub fn name(&self) -> &'static str {
        match self {
            KernelKind::Gaussian => "gaussian",
            KernelKind::Nuklei => "nuklei",
        }
    }
}

/// A kernel with its bandwidths and every derived constant precomputed.
#[derive(Debug, Clone, Copy)]
pub struct Kernel<O: Orientation> {
    pub kind: KernelKind,
    /// Position bandwidth σ_t, metres.
    pub sigma_t: f64,
    /// Orientation bandwidth σ_r, radians.
    pub sigma_r: f64,
    /// vMF concentration κ derived from σ_r.
    pub kappa: f64,
    /// Truncation cutoff c, in position bandwidths (Gaussian only).
    pub cutoff: f64,
    inv_two_sigma2: f64,
    inv_two_sigma: f64,
    min_exponent: f64,
    ln_normalizer: f64,
    /// Constants of the orientation sampler for κ.
    vmf: VmfSampler,
    _o: PhantomData<O>,
}

impl<O: Orientation> Kernel<O> {
    /// Validate bandwidths (σ_t and σ_r within [`crate::limits`]' ranges, where the kernel's
    /// arithmetic is exact to float precision; cutoff ≥ 1) and precompute.
    pub fn new(kind: KernelKind, sigma_t: f64, sigma_r: f64, cutoff: f64) -> crate::Result<Self> {
        use crate::limits::{check_bandwidth, ORIENTATION_BANDWIDTH_RANGE, POSITION_BANDWIDTH_RANGE};
        check_bandwidth(sigma_t, POSITION_BANDWIDTH_RANGE, "position_bandwidth", "metres")?;
        check_bandwidth(sigma_r, ORIENTATION_BANDWIDTH_RANGE, "orientation_bandwidth", "radians")?;
        if !(cutoff.is_finite() && cutoff >= 1.0) {
            return Err(crate::invalid!(
                "cutoff must be a finite number of bandwidths >= 1, got {cutoff}"
            ));
        }
        let kappa = O::kappa_from_angle(sigma_r);
        let ln_normalizer = match kind {
            KernelKind::Gaussian => {
                -1.5 * (2.0 * PI * sigma_t * sigma_t).ln() + O::ln_vmf_mode(kappa) - 2f64.ln()
            }
            KernelKind::Nuklei => {
                let h = 2.0 * sigma_t;
                -(PI * h * h * h / 3.0).ln() - O::ln_nuklei_orientation_integral(kappa)
            }
        };
        Ok(Kernel {
            kind,
            sigma_t,
            sigma_r,
            kappa,
            cutoff,
            inv_two_sigma2: 0.5 / (sigma_t * sigma_t),
            inv_two_sigma: 0.5 / sigma_t,
            min_exponent: -0.5 * cutoff * cutoff,
            ln_normalizer,
            vmf: VmfSampler::new(O::DIM, kappa),
            _o: PhantomData,
        })
    }

    /// The orientation sampler (method and constants) for this kernel's κ.
    #[inline]
    pub fn vmf_sampler(&self) -> &VmfSampler {
        &self.vmf
    }

    /// Log of the factor turning unnormalised values into normalised ones.
    #[inline]
    pub fn ln_normalizer(&self) -> f64 {
        self.ln_normalizer
    }

    /// Radius (metres) beyond which the truncated kernel is zero: `cσ_t` (Gaussian), `2σ_t` (Nuklei).
    #[inline]
    pub fn support_radius(&self) -> f64 {
        match self.kind {
            KernelKind::Gaussian => self.cutoff * self.sigma_t,
            KernelKind::Nuklei => 2.0 * self.sigma_t,
        }
    }

    /// Upper bound on `|truncated − exact|` of an unnormalised density (weights summing to 1);
    /// multiply by `exp(ln_normalizer)` for normalised values.
    pub fn truncation_bound(&self) -> f64 {
        match self.kind {
            // Dropped terms, plus the kept terms' exponential: relative error EXP_REL_ERROR on
            // an unnormalised value at most the peak 1 + e^{−2κ} ≤ 2.
            KernelKind::Gaussian => 2.0 * self.min_exponent.exp() + 2.0 * EXP_REL_ERROR,
            KernelKind::Nuklei => 0.0,
        }
    }

    /// Exact unnormalised kernel value from the squared position distance `d2` (m²) and the
    /// orientation dot product `dot` (sign ignored).
    #[inline(always)]
    pub fn value(&self, d2: f64, dot: f64) -> f64 {
        let a = dot.abs().min(1.0);
        match self.kind {
            KernelKind::Gaussian => {
                let e = -d2 * self.inv_two_sigma2 - self.kappa * (1.0 - a);
                e.exp() * (1.0 + self.far_lobe(a))
            }
            KernelKind::Nuklei => self.nuklei(d2, a),
        }
    }

    /// Gaussian only: the exponent `−d²/(2σ_t²) − κ(1−a)` of the near lobe, and whether it is
    /// kept by truncation. Cheap and branch-free, so a tree query can test every candidate of a
    /// leaf with it before computing any exponential.
    #[inline(always)]
    pub fn gaussian_exponent(&self, d2: f64, a: f64) -> f64 {
        -d2 * self.inv_two_sigma2 - self.kappa * (1.0 - a)
    }

    /// Gaussian only: unnormalised value from a kept exponent `e` and `a = |μ·θ|`.
    #[inline(always)]
    pub fn gaussian_from_exponent(&self, e: f64, a: f64) -> f64 {
        e.exp() * (1.0 + self.far_lobe(a))
    }

    /// Gaussian only, truncated: the near lobe `e^e` plus the antipodal lobe `e^{e − 2κa}` only
    /// when its own exponent is kept too (`≥ −c²/2`), both by [`exp_kept`] (relative error
    /// below [`EXP_REL_ERROR`]). A dropped lobe is below `e^{−c²/2}`, so
    /// [`Kernel::truncation_bound`] holds.
    #[inline(always)]
    pub fn truncated_gaussian_from_exponent(&self, e: f64, a: f64) -> f64 {
        exp_kept(e) + exp_kept(self.far_exponent(e, a))
    }

    /// Gaussian only, truncated: the antipodal lobe's exponent `e − 2κa` for a kept near-lobe
    /// exponent `e`, or `−∞` when truncation drops it (almost always at the bandwidths of grasp
    /// densities; [`exp_kept`] then gives 0). Branch-free.
    #[inline(always)]
    pub fn far_exponent(&self, e: f64, a: f64) -> f64 {
        let far = e - 2.0 * self.kappa * a;
        if far >= self.min_exponent {
            far
        } else {
            f64::NEG_INFINITY
        }
    }

    /// Smallest exponent the truncated Gaussian kernel keeps, `−c²/2`.
    #[inline(always)]
    pub fn min_exponent(&self) -> f64 {
        self.min_exponent
    }

    /// Ratio of the antipodal lobe to the near one, `e^{−2κa}`; skipped when below 1e-17.
    #[inline(always)]
    fn far_lobe(&self, a: f64) -> f64 {
        let x = 2.0 * self.kappa * a;
        if x > 40.0 {
            0.0
        } else {
            (-x).exp()
        }
    }

    #[inline(always)]
    fn nuklei(&self, d2: f64, a: f64) -> f64 {
        let t = 1.0 - d2.sqrt() * self.inv_two_sigma;
        if t <= 0.0 {
            0.0
        } else {
            t * nuklei_fast_exp_neg(self.kappa * (1.0 - a))
        }
    }
}
