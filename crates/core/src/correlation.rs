//! Monte Carlo integration and SE(3) cross-correlation of densities (Section 2.3).
//!
//! * `∫ f g ≈ (1/n) Σᵢ f(xᵢ)`, `xᵢ ~ g` (Eq. 2.22);
//! * `c(x) = ∫ f(y) g(t_x(y)) dy ≈ (1/n) Σ_ℓ g(t_x(y_ℓ))`, `y_ℓ ~ f` (Eq. 2.24–2.25), with
//!   `t_x(y) = x ∘ y` the rigid motion `x` applied to `y`;
//! * sampling from `c`: the motion mapping `y_f ~ f` onto `y_g ~ g` — unique on SE(3), with a
//!   uniformly random spin about the aligned axis on R³×S².
//!
//! The same draws `y_ℓ` serve every pose of one call (common random numbers), so differences of
//! `c` between poses are not blurred by independent sampling noise.

use crate::density::{Density, EvalMethod};
use crate::manifold::{Direction, Orientation, Quaternion};
use crate::parallel;
use crate::rng::Rng;
use crate::rotation::{self, Pose};
use rayon::prelude::*;

/// How a pair of particles of one orientation space determines the motion between them.
pub trait Alignment: Orientation {
    /// A rigid motion `x` with `x ∘ a = b`; random where not unique.
    fn align(
        a: &(rotation::Vec3, Self::Value),
        b: &(rotation::Vec3, Self::Value),
        rng: &mut Rng,
    ) -> Pose;
}

impl Alignment for Quaternion {
    fn align(
        a: &(rotation::Vec3, Self::Value),
        b: &(rotation::Vec3, Self::Value),
        _rng: &mut Rng,
    ) -> Pose {
        // x = b ∘ a⁻¹: with a = (tₐ, qₐ), b = (t_b, q_b), q = q_b qₐ*, t = t_b − R(q) tₐ.
        let q = rotation::qmul(&b.1, &rotation::qconj(&a.1));
        let t = rotation::sub3(&b.0, &rotation::rotate(&q, &a.0));
        Pose { t, q }
    }
}

impl Alignment for Direction {
    fn align(
        a: &(rotation::Vec3, Self::Value),
        b: &(rotation::Vec3, Self::Value),
        rng: &mut Rng,
    ) -> Pose {
        // Shortest rotation nₐ → n_b, then a uniform spin about n_b.
        let align = rotation::rotation_between(&a.1, &b.1);
        let spin = rotation::from_axis_angle(&b.1, 2.0 * std::f64::consts::PI * rng.uniform());
        let q = rotation::qmul(&spin, &align);
        let t = rotation::sub3(&b.0, &rotation::rotate(&q, &a.0));
        Pose { t, q }
    }
}

/// `∫ f g` by Monte Carlo with `n` draws from `g`; densities normalised (Eq. 2.22).
pub fn integrate_product<O: Orientation>(
    f: &Density<O>,
    g: &Density<O>,
    n: usize,
    seed: u64,
    method: EvalMethod,
) -> crate::Result<f64> {
    if n == 0 {
        return Err(crate::invalid!("n_samples must be >= 1"));
    }
    let d = 3 + O::DIM;
    crate::limits::check_rows(n, 8 * d, "n_samples")?;
    let draws = g.sample(n, seed)?;
    let scale = f.kernel().ln_normalizer().exp();
    let sum: f64 = parallel::install(|| {
        draws
            .par_chunks(d * 256)
            .map(|chunk| {
                chunk
                    .chunks_exact(d)
                    .map(|r| f.value_at(&[r[0], r[1], r[2]], &O::from_slice(&r[3..]), method))
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    });
    Ok(scale * sum / n as f64)
}

/// Cross-correlation `c(x)` (Eq. 2.25) at each pose, from `n` draws of `f` shared by all poses.
/// `normalized` selects normalised values of `g` (then `c` integrates to one over SE(3)).
/// When both densities carry appearance, each draw's term has the colour factor of
/// [`crate::appearance`] between its particle's colours and `g`'s.
pub fn cross_correlation<O: Orientation>(
    f: &Density<O>,
    g: &Density<O>,
    poses: &[Pose],
    n: usize,
    seed: u64,
    method: EvalMethod,
    normalized: bool,
) -> crate::Result<Vec<f64>> {
    if n == 0 {
        return Err(crate::invalid!("n_samples must be >= 1"));
    }
    let d = 3 + O::DIM;
    // The sampled rows, then each draw as (position, orientation, colour pair, particle index).
    let per_draw = 8 * d
        + std::mem::size_of::<(rotation::Vec3, O::Value, crate::appearance::ColourPair)>()
        + 4;
    crate::limits::check_rows(n, per_draw, "n_samples")?;
    let scale = if normalized {
        g.kernel().ln_normalizer().exp()
    } else {
        1.0
    };
    // With colours on both sides each draw keeps its particle's colour pair and meets `g`'s
    // colours through the appearance factor (same draws as without colours, for the same seed).
    if let (Some(fa), Some(_)) = (f.appearance(), g.appearance()) {
        let (rows, idx) = f.sample_indexed(n, seed)?;
        let draws: Vec<_> = rows
            .chunks_exact(d)
            .zip(&idx)
            .map(|(r, &i)| {
                (
                    [r[0], r[1], r[2]],
                    O::from_slice(&r[3..]),
                    *fa.colour(i as usize),
                )
            })
            .collect();
        return Ok(parallel::install(|| {
            poses
                .par_iter()
                .map(|x| {
                    let s: f64 = draws
                        .iter()
                        .map(|(p, o, c)| {
                            g.value_at_appearance(&x.apply(p), &O::transform(x, o), c, method)
                        })
                        .sum();
                    scale * s / n as f64
                })
                .collect()
        }));
    }
    let draws: Vec<_> = f
        .sample(n, seed)?
        .chunks_exact(d)
        .map(|r| ([r[0], r[1], r[2]], O::from_slice(&r[3..])))
        .collect();
    Ok(parallel::install(|| {
        poses
            .par_iter()
            .map(|x| {
                let s: f64 = draws
                    .iter()
                    .map(|(p, o)| g.value_at(&x.apply(p), &O::transform(x, o), method))
                    .sum();
                scale * s / n as f64
            })
            .collect()
    }))
}

/// `n` poses drawn from the cross-correlation of `f` and `g` (Section 2.3.2).
pub fn sample_cross_correlation<O: Alignment>(
    f: &Density<O>,
    g: &Density<O>,
    n: usize,
    seed: u64,
) -> crate::Result<Vec<Pose>> {
    let d = 3 + O::DIM;
    // Draws of f and of g, the poses, and the bindings' flat copy of them (7 numbers each).
    let per_pose = 2 * 8 * d + std::mem::size_of::<Pose>() + 8 * 7;
    crate::limits::check_rows(n, per_pose, "n")?;
    // Independent streams for f, g and the spins: seeds derived from `seed`, fixed per role.
    let yf = f.sample(n, seed)?;
    let yg = g.sample(n, seed ^ 0x5851_F42D_4C95_7F2D)?;
    let chunk = crate::density::SAMPLE_CHUNK;
    Ok(parallel::install(|| {
        (0..n.div_ceil(chunk))
            .into_par_iter()
            .flat_map_iter(|c| {
                let mut rng = Rng::stream(seed ^ 0x1405_7B7E_F767_814F, c as u64);
                let (yf, yg) = (&yf, &yg);
                (c * chunk..((c + 1) * chunk).min(n))
                    .map(move |i| {
                        let a = (row3(&yf[i * d..]), O::from_slice(&yf[i * d + 3..]));
                        let b = (row3(&yg[i * d..]), O::from_slice(&yg[i * d + 3..]));
                        O::align(&a, &b, &mut rng)
                    })
                    .collect::<Vec<_>>()
            })
            .collect()
    }))
}

#[inline]
fn row3(r: &[f64]) -> rotation::Vec3 {
    [r[0], r[1], r[2]]
}
