//! Weighted particle densities on R³ × S^{D−1}: SE(3) (quaternions) and R³×S² (axial
//! directions), Eq. 2.2–2.3: `d(x) ≈ Σᵢ wᵢ K(x; x̂ᵢ, σ)` with `Σᵢ wᵢ = 1`.
//!
//! Particle rows are `[x y z | orientation]`: 7 numbers for SE(3) `[x y z qw qx qy qz]`, 6 for
//! R³×S² `[x y z nx ny nz]`; positions in metres.
//!
//! A density may also carry an *appearance column* ([`Appearance`]): a colour pair per particle
//! and a bandwidth `σ_c`, so that [`Density::value_at_appearance`] multiplies each kernel by the
//! colour factor `A ≤ 1` of [`crate::appearance`]. Without it every operation is colour-blind and
//! exactly as before.

use crate::alias::AliasTable;
use crate::appearance::{self, Appearance, ColourPair};
use crate::cell_grid::CellGrid;
use crate::kernel::{Kernel, KernelKind};
use crate::manifold::{Direction, Orientation, Quaternion};
use crate::parallel;
use crate::rng::{Normals, Rng};
use crate::rotation::{Pose, Vec3};
use crate::truncated_sum::{self, SlotColumns};
use rayon::prelude::*;
use std::sync::OnceLock;

/// A density on SE(3).
pub type SE3Density = Density<Quaternion>;
/// A density on R³×S² with axial orientations.
pub type R3S2Density = Density<Direction>;

/// Draws per random stream: chunk `k` of a sample uses stream `(seed, k)`.
pub const SAMPLE_CHUNK: usize = 1024;
/// From this many particles on, [`EvalMethod::Auto`] uses the kd-tree.
pub const AUTO_TREE_MIN_PARTICLES: usize = 64;

/// How to evaluate a density.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EvalMethod {
    /// Kd-tree with truncated kernels from [`AUTO_TREE_MIN_PARTICLES`] particles on, else linear.
    Auto,
    /// Exact sum over every particle.
    Linear,
    /// Kd-tree over positions, truncated kernels (Eq. 2.21); error ≤ `Kernel::truncation_bound`.
    Tree,
}

impl EvalMethod {
    pub fn parse(name: &str) -> crate::Result<EvalMethod> {
        match name {
            "auto" => Ok(EvalMethod::Auto),
            "linear" => Ok(EvalMethod::Linear),
            "kdtree" | "tree" => Ok(EvalMethod::Tree),
            other => Err(crate::invalid!(
                "method must be \"auto\", \"linear\" or \"kdtree\", got {other:?}"
            )),
        }
    }
}

/// Particles in grid slot order, structure-of-arrays, for cache-friendly radius queries whose
/// inner loop the compiler vectorises (see [`crate::truncated_sum`]).
#[derive(Debug, Clone)]
struct TreeView {
    grid: CellGrid,
    /// x, y, z, four orientation components (the fourth zero on S²), weights; padding slots
    /// have NaN positions and zero weight.
    slots: SlotColumns,
    /// The six colour columns `r₁ g₁ b₁ r₂ g₂ b₂` in slot order (empty without appearance).
    colours: Vec<Vec<f64>>,
}

/// A weighted particle set with its kernel.
#[derive(Debug, Clone)]
pub struct Density<O: Orientation> {
    positions: Vec<Vec3>,
    orientations: Vec<O::Value>,
    weights: Vec<f64>,
    cumulative: Vec<f64>,
    kernel: Kernel<O>,
    /// Optional colour pairs, in particle order, and their bandwidth.
    appearance: Option<Appearance>,
    tree: OnceLock<TreeView>,
    /// Built at the first draw: constructing a density (often only to evaluate it) stays O(n)
    /// additions.
    alias: OnceLock<AliasTable>,
}

/// Numbers per row for this orientation space: 3 + D.
pub const fn row_len<O: Orientation>() -> usize {
    3 + O::DIM
}

impl<O: Orientation> Density<O> {
    /// Build from row-major particle rows (`n × (3 + D)` numbers) and optional non-negative
    /// weights (normalised to sum 1; uniform when `None`). Validates everything.
    pub fn from_rows(
        rows: &[f64],
        weights: Option<&[f64]>,
        kernel: Kernel<O>,
    ) -> crate::Result<Self> {
        let d = row_len::<O>();
        if rows.len() % d != 0 {
            return Err(crate::invalid!("particles must have {d} columns per row"));
        }
        let n = rows.len() / d;
        if n == 0 {
            return Err(crate::invalid!(
                "a density needs at least one particle, got an empty set"
            ));
        }
        let mut positions = Vec::with_capacity(n);
        let mut orientations = Vec::with_capacity(n);
        for (i, row) in rows.chunks_exact(d).enumerate() {
            let p = [row[0], row[1], row[2]];
            if p.iter().any(|c| !c.is_finite()) {
                return Err(crate::invalid!(
                    "particles[{i}] has a non-finite position {p:?}"
                ));
            }
            positions.push(p);
            orientations.push(O::checked(&O::from_slice(&row[3..]), &|| {
                format!("particles[{i}]")
            })?);
        }
        let weights = normalized_weights(weights, n)?;
        Ok(Self::from_parts(positions, orientations, weights, kernel))
    }

    /// Build from validated parts; `weights` must be non-negative and sum to 1.
    pub(crate) fn from_parts(
        positions: Vec<Vec3>,
        orientations: Vec<O::Value>,
        weights: Vec<f64>,
        kernel: Kernel<O>,
    ) -> Self {
        let mut cumulative = Vec::with_capacity(weights.len());
        let mut acc = 0.0;
        for w in &weights {
            acc += w;
            cumulative.push(acc);
        }
        Density {
            positions,
            orientations,
            weights,
            cumulative,
            kernel,
            appearance: None,
            tree: OnceLock::new(),
            alias: OnceLock::new(),
        }
    }

    /// The same density with colour pairs attached (one per particle) or removed (`None`).
    pub fn with_appearance(mut self, appearance: Option<Appearance>) -> crate::Result<Self> {
        if let Some(a) = &appearance {
            if a.len() != self.len() {
                return Err(crate::invalid!(
                    "appearance has {} rows but there are {} particles",
                    a.len(),
                    self.len()
                ));
            }
        }
        self.appearance = appearance;
        // The tree view holds colour columns: rebuild it lazily.
        self.tree = OnceLock::new();
        Ok(self)
    }

    /// The colour column, if any.
    pub fn appearance(&self) -> Option<&Appearance> {
        self.appearance.as_ref()
    }

    pub fn len(&self) -> usize {
        self.weights.len()
    }
    pub fn is_empty(&self) -> bool {
        self.weights.is_empty()
    }
    pub fn kernel(&self) -> &Kernel<O> {
        &self.kernel
    }
    pub fn positions(&self) -> &[Vec3] {
        &self.positions
    }
    pub fn orientations(&self) -> &[O::Value] {
        &self.orientations
    }
    /// Weights, summing to one.
    pub fn weights(&self) -> &[f64] {
        &self.weights
    }

    /// Particle rows, row-major `n × (3 + D)`.
    pub fn rows(&self) -> Vec<f64> {
        let d = row_len::<O>();
        let mut out = vec![0.0; self.len() * d];
        for (i, row) in out.chunks_exact_mut(d).enumerate() {
            row[..3].copy_from_slice(&self.positions[i]);
            O::write(&self.orientations[i], &mut row[3..]);
        }
        out
    }

    /// The same density with another kernel (bandwidths), sharing nothing mutable.
    pub fn with_kernel(&self, kernel: Kernel<O>) -> Self {
        let mut d = Self::from_parts(
            self.positions.clone(),
            self.orientations.clone(),
            self.weights.clone(),
            kernel,
        );
        d.appearance = self.appearance.clone();
        d
    }

    fn tree_view(&self) -> &TreeView {
        self.tree.get_or_init(|| {
            // Cells sized for the kernel's support: the view belongs to this kernel (a density
            // with other bandwidths is a new density with its own view).
            let grid = CellGrid::build(
                &self.positions,
                self.kernel.support_radius(),
                truncated_sum::LANES,
            );
            let slots = SlotColumns::new(
                &grid,
                |i| {
                    let mut o = [0.0; 4];
                    O::write(&self.orientations[i], &mut o);
                    (self.positions[i], o, self.weights[i])
                },
                &self.kernel,
            );
            let colours = match &self.appearance {
                Some(a) => (0..6)
                    .map(|k| {
                        grid.slots()
                            .iter()
                            .map(|&i| match i {
                                crate::cell_grid::EMPTY => 0.0,
                                i => a.colour(i as usize)[k],
                            })
                            .collect()
                    })
                    .collect(),
                None => Vec::new(),
            };
            TreeView {
                slots,
                colours,
                grid,
            }
        })
    }

    fn resolve(&self, method: EvalMethod) -> EvalMethod {
        match method {
            EvalMethod::Auto if self.len() >= AUTO_TREE_MIN_PARTICLES => EvalMethod::Tree,
            EvalMethod::Auto => EvalMethod::Linear,
            m => m,
        }
    }

    /// Unnormalised value `Σᵢ wᵢ K̃(x; x̂ᵢ)` at one validated point (no parallelism).
    #[inline]
    pub fn value_at(&self, p: &Vec3, o: &O::Value, method: EvalMethod) -> f64 {
        match self.resolve(method) {
            EvalMethod::Tree => self.value_tree(p, o),
            _ => self.value_linear(p, o),
        }
    }

    fn value_linear(&self, p: &Vec3, o: &O::Value) -> f64 {
        let k = &self.kernel;
        let mut sum = 0.0;
        for i in 0..self.len() {
            let q = &self.positions[i];
            let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
            sum += self.weights[i] * k.value(d2, O::dot(&self.orientations[i], o));
        }
        sum
    }

    fn value_tree(&self, p: &Vec3, o: &O::Value) -> f64 {
        let view = self.tree_view();
        let k = &self.kernel;
        let r = k.support_radius();
        let r2 = r * r;
        let mut sum = 0.0;
        match k.kind {
            KernelKind::Gaussian => {
                let mut ob = [0.0; 4];
                O::write(o, &mut ob);
                let cols = view.slots.view();
                sum = truncated_sum::gaussian(
                    &view.grid,
                    &cols,
                    view.slots.narrow.as_ref(),
                    k,
                    p,
                    &ob,
                );
            }
            KernelKind::Nuklei => {
                let mut ob = [0.0; 4];
                O::write(o, &mut ob);
                let (c, weights) = (&view.slots.columns, &view.slots.weights);
                view.grid.for_each_range_near(p, r, |start, end| {
                    for i in start..end {
                        let d2 = (c[0][i] - p[0]).powi(2)
                            + (c[1][i] - p[1]).powi(2)
                            + (c[2][i] - p[2]).powi(2);
                        if d2 < r2 {
                            let dot = c[3][i] * ob[0]
                                + c[4][i] * ob[1]
                                + c[5][i] * ob[2]
                                + c[6][i] * ob[3];
                            sum += weights[i] * k.value(d2, dot);
                        }
                    }
                })
            }
        }
        sum
    }

    /// Unnormalised value with appearance, `Σᵢ wᵢ K̃(x; x̂ᵢ) A(c, ĉᵢ)` (see [`crate::appearance`]),
    /// at one validated point with query colour pair `c`. A density without appearance has no
    /// colour evidence: its value is then [`Density::value_at`]'s (factor 1).
    #[inline]
    pub fn value_at_appearance(
        &self,
        p: &Vec3,
        o: &O::Value,
        colour: &ColourPair,
        method: EvalMethod,
    ) -> f64 {
        let Some(app) = &self.appearance else {
            return self.value_at(p, o, method);
        };
        match self.resolve(method) {
            EvalMethod::Tree => self.value_tree_appearance(p, o, colour, app),
            _ => self.value_linear_appearance(p, o, colour, app),
        }
    }

    fn value_linear_appearance(
        &self,
        p: &Vec3,
        o: &O::Value,
        colour: &ColourPair,
        app: &Appearance,
    ) -> f64 {
        let k = &self.kernel;
        let mut sum = 0.0;
        for i in 0..self.len() {
            let q = &self.positions[i];
            let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
            sum += self.weights[i]
                * k.value(d2, O::dot(&self.orientations[i], o))
                * app.factor(app.colour(i), colour);
        }
        sum
    }

    /// The tree query of [`Self::value_tree`] with the colour factor. A separate loop so that the
    /// colour-blind path stays exactly as fast. For the Gaussian kernel the colour exponent joins
    /// the truncation test: every dropped term is still below `2e^{−c²/2}`, so
    /// [`Kernel::truncation_bound`] holds unchanged.
    fn value_tree_appearance(
        &self,
        p: &Vec3,
        o: &O::Value,
        colour: &ColourPair,
        app: &Appearance,
    ) -> f64 {
        let view = self.tree_view();
        let k = &self.kernel;
        let r = k.support_radius();
        let r2 = r * r;
        let mut ob = [0.0; 4];
        O::write(o, &mut ob);
        let (c, weights) = (&view.slots.columns, &view.slots.weights);
        let cc = &view.colours;
        let colour_at = |i: usize| -> ColourPair {
            [cc[0][i], cc[1][i], cc[2][i], cc[3][i], cc[4][i], cc[5][i]]
        };
        let mut sum = 0.0;
        match k.kind {
            KernelKind::Gaussian => {
                let min_e = k.min_exponent();
                view.grid.for_each_range_near(p, r, |start, end| {
                    for i in start..end {
                        let d2 = (c[0][i] - p[0]).powi(2)
                            + (c[1][i] - p[1]).powi(2)
                            + (c[2][i] - p[2]).powi(2);
                        let dot =
                            c[3][i] * ob[0] + c[4][i] * ob[1] + c[5][i] * ob[2] + c[6][i] * ob[3];
                        let a = dot.abs().min(1.0);
                        let e = k.gaussian_exponent(d2, a) + app.exponent(&colour_at(i), colour);
                        if e >= min_e {
                            sum += weights[i] * k.truncated_gaussian_from_exponent(e, a);
                        }
                    }
                });
            }
            KernelKind::Nuklei => {
                view.grid.for_each_range_near(p, r, |start, end| {
                    for i in start..end {
                        let d2 = (c[0][i] - p[0]).powi(2)
                            + (c[1][i] - p[1]).powi(2)
                            + (c[2][i] - p[2]).powi(2);
                        if d2 < r2 {
                            let dot = c[3][i] * ob[0]
                                + c[4][i] * ob[1]
                                + c[5][i] * ob[2]
                                + c[6][i] * ob[3];
                            sum += weights[i]
                                * k.value(d2, dot)
                                * app.factor(&colour_at(i), colour);
                        }
                    }
                });
            }
        }
        sum
    }

    /// [`Self::evaluate`] with query colours: `colours` row-major, 3 (`c₁ = c₂`) or 6 numbers
    /// per query (`cols`), each in `[0, 1]`. Needs a density with appearance.
    pub fn evaluate_appearance(
        &self,
        rows: &[f64],
        colours: &[f64],
        cols: usize,
        method: EvalMethod,
        normalized: bool,
    ) -> crate::Result<Vec<f64>> {
        if self.appearance.is_none() {
            return Err(crate::invalid!(
                "this density carries no appearance: build it with colours, or evaluate without them"
            ));
        }
        let d = row_len::<O>();
        if rows.len() % d != 0 {
            return Err(crate::invalid!("points must have {d} columns per row"));
        }
        let queries = parse_rows::<O>(rows, "points")?;
        let pairs = appearance::pairs_from_rows(colours, cols, "appearance")?;
        if pairs.len() != queries.len() {
            return Err(crate::invalid!(
                "appearance has {} rows but there are {} points",
                pairs.len(),
                queries.len()
            ));
        }
        let scale = if normalized {
            self.kernel.ln_normalizer().exp()
        } else {
            1.0
        };
        if matches!(self.resolve(method), EvalMethod::Tree) {
            self.tree_view();
        }
        Ok(parallel::install(|| {
            queries
                .par_iter()
                .zip(pairs.par_iter())
                .with_min_len(64)
                .map(|((p, o), c)| scale * self.value_at_appearance(p, o, c, method))
                .collect()
        }))
    }

    /// Evaluate at row-major query rows (`m × (3 + D)`), in parallel; normalised values integrate
    /// to one over R³ × S^{D−1}. Each value is summed by one thread in a fixed order, so results
    /// do not depend on the number of threads.
    pub fn evaluate(
        &self,
        rows: &[f64],
        method: EvalMethod,
        normalized: bool,
    ) -> crate::Result<Vec<f64>> {
        let d = row_len::<O>();
        if rows.len() % d != 0 {
            return Err(crate::invalid!("points must have {d} columns per row"));
        }
        let queries = parse_rows::<O>(rows, "points")?;
        let scale = if normalized {
            self.kernel.ln_normalizer().exp()
        } else {
            1.0
        };
        if matches!(self.resolve(method), EvalMethod::Tree) {
            self.tree_view();
        }
        if !matches!(self.resolve(method), EvalMethod::Tree) || queries.len() < 256 {
            return Ok(parallel::install(|| {
                queries
                    .par_iter()
                    .with_min_len(64)
                    .map(|(p, o)| scale * self.value_at(p, o, method))
                    .collect()
            }));
        }
        // Tree queries in spatial (Morton) order: consecutive queries touch the same leaves, which
        // then stay in cache. Values are written back in input order, so nothing else changes.
        let order = morton_order(&queries);
        let mut out = vec![0.0; queries.len()];
        let sorted: Vec<f64> = parallel::install(|| {
            order
                .par_iter()
                .with_min_len(64)
                .map(|&i| {
                    let (p, o) = &queries[i as usize];
                    scale * self.value_tree(p, o)
                })
                .collect()
        });
        for (v, &i) in sorted.iter().zip(&order) {
            out[i as usize] = *v;
        }
        Ok(out)
    }

    /// Pick a particle index ∝ weight from a uniform `u ∈ [0, 1)` (Eq. 2.3).
    #[inline]
    pub fn pick(&self, u: f64) -> usize {
        let target = u * self.cumulative[self.len() - 1];
        self.cumulative
            .partition_point(|&c| c <= target)
            .min(self.len() - 1)
    }

    /// One draw from the kernel density: a particle ∝ weight, then its kernel (Section 2.2.3).
    #[inline]
    pub fn draw(&self, rng: &mut Rng) -> (Vec3, O::Value) {
        let (_, p, o) = self.draw_indexed(rng);
        (p, o)
    }

    /// [`Self::draw`] with the index of the particle whose kernel was sampled (same draws).
    /// The particle comes from an alias table (one uniform, constant time), not from
    /// [`Self::pick`]'s search: the same law, another stream.
    #[inline]
    pub fn draw_indexed(&self, rng: &mut Rng) -> (usize, Vec3, O::Value) {
        let alias = self.alias.get_or_init(|| AliasTable::new(&self.weights));
        // One 64-bit draw: its 53 high bits pick the particle, its lowest bit the antipodal sign.
        let bits = rng.next_u64();
        let i = alias.pick((bits >> 11) as f64 * (1.0 / (1u64 << 53) as f64));
        let c = &self.positions[i];
        let k = &self.kernel;
        let p = match k.kind {
            KernelKind::Gaussian => {
                let (s, normals) = (k.sigma_t, Normals::table());
                [
                    c[0] + s * normals.draw(rng),
                    c[1] + s * normals.draw(rng),
                    c[2] + s * normals.draw(rng),
                ]
            }
            KernelKind::Nuklei => {
                let off = sample_triangular_ball(2.0 * k.sigma_t, rng);
                [c[0] + off[0], c[1] + off[1], c[2] + off[2]]
            }
        };
        let mu = &self.orientations[i];
        let o = match k.kind {
            // The antipodal pair of Eq. 2.10/2.17: a vMF around ±μ, sign at random.
            KernelKind::Gaussian => O::sample_vmf_with(mu, k.vmf_sampler(), rng),
            // e^{−κ(1−|μ·θ|)}: the vMF restricted to the hemisphere of μ (rejection), mirrored.
            KernelKind::Nuklei => loop {
                let o = O::sample_vmf_with(mu, k.vmf_sampler(), rng);
                if O::dot(&o, mu) >= 0.0 {
                    break o;
                }
            },
        };
        let o = if bits & 1 == 1 { O::negate(&o) } else { o };
        (i, p, o)
    }

    /// `n` draws as row-major rows, in parallel; chunk `k` of [`SAMPLE_CHUNK`] draws uses random
    /// stream `(seed, k)`, so the result depends only on the seed. `n` is bounded by
    /// [`crate::limits::check_rows`] (8 bytes per number).
    pub fn sample(&self, n: usize, seed: u64) -> crate::Result<Vec<f64>> {
        crate::limits::check_rows(n, 8 * row_len::<O>(), "n")?;
        Ok(sampled_rows::<O>(n, seed, |rng| self.draw(rng)))
    }

    /// [`Self::sample`] with each draw's particle index (the same rows for the same seed), so
    /// that a draw can carry its particle's colour pair.
    pub fn sample_indexed(&self, n: usize, seed: u64) -> crate::Result<(Vec<f64>, Vec<u32>)> {
        let d = row_len::<O>();
        crate::limits::check_rows(n, 8 * d + 4, "n")?;
        let mut out = vec![0.0; n * d];
        let mut idx = vec![0u32; n];
        parallel::install(|| {
            out.par_chunks_mut(SAMPLE_CHUNK * d)
                .zip(idx.par_chunks_mut(SAMPLE_CHUNK))
                .enumerate()
                .for_each(|(chunk, (rows, ids))| {
                    let mut rng = Rng::stream(seed, chunk as u64);
                    for (row, id) in rows.chunks_exact_mut(d).zip(ids.iter_mut()) {
                        let (i, p, o) = self.draw_indexed(&mut rng);
                        row[..3].copy_from_slice(&p);
                        O::write(&o, &mut row[3..]);
                        *id = i as u32;
                    }
                })
        });
        Ok((out, idx))
    }

    /// Systematic resampling (Douc et al. 2005): `n` particles picked at the strata
    /// `(u + k)/n`, `u ~ U[0,1)`, of the cumulative weights; uniform weights, same kernel.
    pub fn resample(&self, n: usize, seed: u64) -> crate::Result<Self> {
        if n == 0 {
            return Err(crate::invalid!("resample needs n >= 1, got 0"));
        }
        // Position, orientation, weight, cumulative weight and picked index of each particle.
        let per_particle = std::mem::size_of::<Vec3>()
            + std::mem::size_of::<O::Value>()
            + 3 * std::mem::size_of::<f64>();
        crate::limits::check_rows(n, per_particle, "n")?;
        let mut rng = Rng::stream(seed, 0);
        let u = rng.uniform();
        let total = self.cumulative[self.len() - 1];
        let mut positions = Vec::with_capacity(n);
        let mut orientations = Vec::with_capacity(n);
        // Picked indices only when colours must follow them.
        let mut picked = Vec::with_capacity(if self.appearance.is_some() { n } else { 0 });
        let mut i = 0;
        for k in 0..n {
            let target = (u + k as f64) / n as f64 * total;
            while i + 1 < self.len() && self.cumulative[i] <= target {
                i += 1;
            }
            positions.push(self.positions[i]);
            orientations.push(self.orientations[i]);
            if self.appearance.is_some() {
                picked.push(i);
            }
        }
        let mut d = Self::from_parts(
            positions,
            orientations,
            vec![1.0 / n as f64; n],
            self.kernel,
        );
        // Colours travel with their particles.
        d.appearance = self
            .appearance
            .as_ref()
            .map(|a| a.select(picked.into_iter()));
        Ok(d)
    }

    /// The density of `T(x)` for `x` drawn from this one, `T` the rigid motion `pose`:
    /// positions `R p + t`, orientations `q_pose ⊗ q` (SE(3)) or `R n` (R³×S²). Refused when a
    /// moved position overflows to infinity (coordinates near the float range), as the
    /// constructor would refuse it.
    pub fn transformed(&self, pose: &Pose) -> crate::Result<Self> {
        let positions: Vec<Vec3> = self.positions.iter().map(|p| pose.apply(p)).collect();
        if let Some(i) = positions.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
            return Err(crate::invalid!(
                "the transformed position of particles[{i}] is not finite ({:?}): moving {:?} by \
                 the pose overflows the float range",
                positions[i],
                self.positions[i]
            ));
        }
        let orientations = self
            .orientations
            .iter()
            .map(|o| O::transform(pose, o))
            .collect();
        let mut d = Self::from_parts(positions, orientations, self.weights.clone(), self.kernel);
        // A rigid motion moves particles, not their colours.
        d.appearance = self.appearance.clone();
        Ok(d)
    }
}

/// Bits per axis of [`morton_order`]'s cells: 2¹⁰ cells per axis over the queries' bounding
/// box, finer than the kernels' support for any box up to a thousand supports wide (beyond
/// that, queries of one cell keep their input order: the ordering only serves the cache).
const MORTON_BITS: u32 = 10;

/// Indices of `queries` sorted by the Morton (Z-order) code of their positions, quantised to
/// 2^[`MORTON_BITS`] cells per axis over the queries' bounding box; queries of one cell keep
/// their input order.
///
/// Each query is one `u64`, code above index, sorted by a least-significant-digit radix sort
/// over the code's 30 bits, three passes of 10 bits (stable, linear time): a third of the
/// time of a comparison sort of (code, index) pairs, which was ≈ 5 % of a one-thread
/// evaluation.
fn morton_order<T>(queries: &[(Vec3, T)]) -> Vec<u32> {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for (p, _) in queries {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let cells = ((1u32 << MORTON_BITS) - 1) as f64;
    let scale = [0, 1, 2].map(|k| {
        if hi[k] > lo[k] {
            cells / (hi[k] - lo[k])
        } else {
            0.0
        }
    });
    let spread = |v: u64| -> u64 {
        // Interleave the 10 low bits of v with two zero bits between each.
        let mut x = v & 0x3FF;
        x = (x | x << 16) & 0x0300_00FF;
        x = (x | x << 8) & 0x0300_F00F;
        x = (x | x << 4) & 0x030C_30C3;
        (x | x << 2) & 0x0924_9249
    };
    let mut keyed: Vec<u64> = queries
        .iter()
        .enumerate()
        .map(|(i, (p, _))| {
            // In [0, 2¹⁰ − 1]: `as` saturates, and the box holds every query.
            let c = [0, 1, 2].map(|k| ((p[k] - lo[k]) * scale[k]) as u64);
            let code = spread(c[0]) | spread(c[1]) << 1 | spread(c[2]) << 2;
            code << 32 | i as u64
        })
        .collect();
    let mut buffer = vec![0u64; keyed.len()];
    const DIGIT: u32 = MORTON_BITS;
    for pass in 0..3 {
        let shift = 32 + pass * DIGIT;
        let digit = |x: u64| ((x >> shift) & ((1 << DIGIT) - 1)) as usize;
        let mut next = vec![0usize; 1 << DIGIT];
        for &x in &keyed {
            next[digit(x)] += 1;
        }
        let mut total = 0;
        for slot in next.iter_mut() {
            (*slot, total) = (total, total + *slot);
        }
        for &x in &keyed {
            let d = digit(x);
            buffer[next[d]] = x;
            next[d] += 1;
        }
        std::mem::swap(&mut keyed, &mut buffer);
    }
    keyed.into_iter().map(|x| x as u32).collect()
}

/// `n` rows `[position, orientation]` from `draw`, in parallel: chunk `k` of [`SAMPLE_CHUNK`]
/// rows draws from random stream `(seed, k)`, so the rows depend only on the seed. The buffer is
/// not zero-filled first: that pass over memory was 6 % of a draw's time (`perf`), and every
/// element is written here.
fn sampled_rows<O: Orientation>(
    n: usize,
    seed: u64,
    draw: impl Fn(&mut Rng) -> (Vec3, O::Value) + Sync,
) -> Vec<f64> {
    let d = row_len::<O>();
    let mut out: Vec<f64> = Vec::with_capacity(n * d);
    parallel::install(|| {
        out.spare_capacity_mut()[..n * d]
            .par_chunks_mut(SAMPLE_CHUNK * d)
            .enumerate()
            .for_each(|(chunk, rows)| {
                let mut rng = Rng::stream(seed, chunk as u64);
                for row in rows.chunks_exact_mut(d) {
                    let (p, o) = draw(&mut rng);
                    let mut buf = [0.0; 8];
                    buf[..3].copy_from_slice(&p);
                    O::write(&o, &mut buf[3..]);
                    // A trip count from the associated constant, which the compiler sees (7
                    // stores; `d`, captured by the closure, left a memcpy call per row).
                    let row = &mut row[..3 + O::DIM];
                    for k in 0..3 + O::DIM {
                        row[k].write(buf[k]);
                    }
                }
            })
    });
    // SAFETY: the chunks partition the first n·d spare elements into whole rows (every chunk's
    // length is a multiple of d, so `chunks_exact_mut` leaves no remainder) and the loop wrote
    // all d elements of every row.
    unsafe { out.set_len(n * d) };
    out
}

/// `x ~ (1 − |x|/h)₊` on R³: radius with density ∝ (1 − r/h) r², by rejection from the uniform ball.
fn sample_triangular_ball(h: f64, rng: &mut Rng) -> Vec3 {
    loop {
        let v = [
            2.0 * rng.uniform() - 1.0,
            2.0 * rng.uniform() - 1.0,
            2.0 * rng.uniform() - 1.0,
        ];
        let r = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if r <= 1.0 && rng.uniform() < 1.0 - r {
            return [h * v[0], h * v[1], h * v[2]];
        }
    }
}

/// Validate weights (finite, ≥ 0, positive sum) and normalise them to sum 1.
pub fn normalized_weights(weights: Option<&[f64]>, n: usize) -> crate::Result<Vec<f64>> {
    let Some(w) = weights else {
        return Ok(vec![1.0 / n as f64; n]);
    };
    if w.len() != n {
        return Err(crate::invalid!(
            "weights has {} entries but there are {n} particles",
            w.len()
        ));
    }
    let mut sum = 0.0;
    for (i, &x) in w.iter().enumerate() {
        if !x.is_finite() {
            return Err(crate::invalid!("weights[{i}] is not finite ({x})"));
        }
        if x < 0.0 {
            return Err(crate::invalid!(
                "weights[{i}] is negative ({x}); weights must be >= 0"
            ));
        }
        sum += x;
    }
    if !(sum > 0.0 && sum.is_finite()) {
        return Err(crate::invalid!(
            "weights must have a positive finite sum, got {sum}"
        ));
    }
    // Weights that already sum to one (to rounding) are kept bit for bit: save/load round-trips.
    if (sum - 1.0).abs() <= 1e-12 {
        return Ok(w.to_vec());
    }
    Ok(w.iter().map(|x| x / sum).collect())
}

/// Parse and validate row-major rows into (position, orientation) pairs; `what` names them.
pub fn parse_rows<O: Orientation>(
    rows: &[f64],
    what: &str,
) -> crate::Result<Vec<(Vec3, O::Value)>> {
    let d = row_len::<O>();
    // A plain loop into a vector of the final size: collecting the `Result`s of an iterator
    // moved each 56-byte row through the adapter and grew the vector (0.038 µs per SE(3) row,
    // now 0.021: 4 % of a one-thread tree evaluation).
    let mut out = Vec::with_capacity(rows.len() / d);
    for (i, row) in rows.chunks_exact(d).enumerate() {
        let p = [row[0], row[1], row[2]];
        if p.iter().any(|c| !c.is_finite()) {
            return Err(crate::invalid!(
                "{what}[{i}] has a non-finite position {p:?}"
            ));
        }
        out.push((
            p,
            O::checked(&O::from_slice(&row[3..]), &|| format!("{what}[{i}]"))?,
        ));
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The radix sort gives the order of a comparison sort of (Morton code, index) pairs: a
    /// permutation, codes non-decreasing, ties in input order.
    #[test]
    fn morton_order_is_the_stable_sort_by_code() {
        let mut rng = Rng::stream(21, 0);
        // Clustered queries (many equal codes) and a few far ones (a wide box).
        let mut queries: Vec<(Vec3, ())> = (0..5000)
            .map(|i| {
                let spread = if i % 3 == 0 { 1e-4 } else { 0.2 };
                ([0.0; 3].map(|_| spread * rng.uniform()), ())
            })
            .collect();
        queries.push(([50.0, -3.0, 7.0], ()));
        let order = morton_order(&queries);
        let mut seen = vec![false; queries.len()];
        for &i in &order {
            assert!(!std::mem::replace(&mut seen[i as usize], true));
        }
        assert!(seen.iter().all(|&s| s));
        // Independent codes: bit by bit interleaving of the quantised coordinates.
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for (p, _) in &queries {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let code = |p: &Vec3| -> u64 {
            let c = [0, 1, 2].map(|k| ((p[k] - lo[k]) * 1023.0 / (hi[k] - lo[k])) as u64);
            (0..30).map(|b| ((c[b % 3] >> (b / 3)) & 1) << b).sum()
        };
        let mut expected: Vec<u32> = (0..queries.len() as u32).collect();
        expected.sort_by_key(|&i| (code(&queries[i as usize].0), i));
        assert_eq!(order, expected);
    }
}
