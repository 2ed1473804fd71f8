//! 6-DoF pose estimation: simulated annealing over the model/scene cross-correlation
//! (thesis Chapter 3; Detry et al., ACCV 2010; SPEC §4).
//!
//! The pose likelihood of a visual model `o` (an R³×S² density in its own frame) in a scene
//! density `s` is their cross-correlation `c(x) ≈ (1/n) Σ_ℓ s(x ∘ y_ℓ)` (Eq. 2.25), `y_ℓ` model
//! particles. A Markov chain whose invariant law is `c(x)^{1/T}`, `T` decreasing, climbs to its
//! largest mode; several chains run in parallel and the best, re-scored on every model particle,
//! is the estimate.
//!
//! Proposals: *independent* (a random model particle aligned onto a random scene particle, a
//! uniformly random spin about the normal — the reference algorithm), or *point-pair votes*
//! (a random scene point's partners vote for a model point and spin through a table of
//! point-pair features, [`crate::ppf`]), and *local* ones (an SE(3) kernel about the current pose,
//! rotating about the model's centre, bandwidth shrinking along the chain).
//!
//! Speed-up over the reference (where this module departs from it, and why): *delayed
//! acceptance* (Christen & Fox 2005) screens each proposal on a few model particles and pays for
//! the full score only when the screen passes; with the screen's ratio divided out in the second
//! stage the chain keeps the same invariant law. Point-pair votes land near the true pose whenever the
//! random scene point lies on the object; single-point proposals also need the right model point
//! and a lucky spin.

mod candidates;
mod chains;
mod context;
mod hypotheses;
mod scoring;
mod table_cache;

pub use hypotheses::vote_hypotheses;
pub use scoring::{score, Scoring};

use crate::density::R3S2Density;
use crate::parallel;
use crate::rotation::{self, Pose, Vec3};
use crate::visibility::FreeSpace;
use context::Context;
use rayon::prelude::*;

/// How independent proposals are made.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Proposals {
    /// One model particle onto one scene particle, random spin (Nuklei's reference algorithm).
    SinglePoint,
    /// A model particle pair onto a scene pair with the same point-pair feature.
    PointPairs,
}

/// Parameters of the search; [`PoseSearch::reference`] gives Nuklei's defaults (SPEC §4).
#[derive(Debug, Clone)]
pub struct PoseSearch {
    /// Parallel chains.
    pub chains: usize,
    /// Steps per chain.
    pub steps: usize,
    /// Model particles per full score evaluation (`n`).
    pub model_points: usize,
    /// Model particles of the delayed-acceptance screen (0: no screen).
    pub screen_points: usize,
    /// Probability of an independent proposal (else a local one).
    pub independent_fraction: f64,
    /// Temperature at the start and end of the annealing, and the fraction of the chain it takes.
    pub temperature: (f64, f64),
    pub anneal_fraction: f64,
    /// Local proposal bandwidths at the start and end of the chain: position (m), angle (rad).
    pub local_position: (f64, f64),
    pub local_orientation: (f64, f64),
    pub proposals: Proposals,
    /// Greedy refinement steps after the chain (0: none).
    pub refine_steps: usize,
    /// Robust scoring: each model particle contributes `min(s(x)/s_sat, 1)` with `s_sat` this
    /// fraction of the scene's median self-density (0: the plain cross-correlation).
    pub saturation: f64,
    /// Point-pair voting from `anchors` scene reference points (spread evenly over the scene)
    /// makes hypotheses; the `pool_size` best-scoring ones start the chains and are the
    /// independent proposals (0: votes from a random reference point at each proposal).
    pub anchors: usize,
    pub pool_size: usize,
    /// Point-pair table: every `⌊|model| / model_references⌋`-th model particle is a reference
    /// point (between `model_references` and twice as many; all when the model is smaller).
    pub model_references: usize,
    /// Scene partners of a reference point in its vote, drawn at random among those at a
    /// feature distance (more partners: the right cell stands out more, at a cost in proportion).
    pub partners: usize,
    /// With verification, the model particles (evenly spread) of the hypotheses' two rankings:
    /// a coarse one of every hypothesis, a fine one of the best `4 × pool_size`.
    pub rank_points: usize,
    pub fine_rank_points: usize,
    /// With verification, the best pool hypotheses polished and verified beside the chains'.
    pub verified_hypotheses: usize,
    /// The point-pair table's partner normals with one canonical sign
    /// ([`PpfParams::canonical_partner_sign`](crate::ppf::PpfParams)) rather than both.
    pub canonical_partner_sign: bool,
    /// Where the scene was seen from (scene frame), to penalise model particles in space the
    /// sensor saw empty (`free_space_weight` each); `None`: no free-space reasoning.
    pub viewpoint: Option<Vec3>,
    pub free_space_weight: f64,
    /// Point-to-plane ICP iterations polishing the best pose (0: none), pairs within
    /// 2.5 scene position bandwidths.
    pub icp_iterations: usize,
    /// Hypothesis verification by segment coverage ([`crate::verify`]): point-pair hypotheses are
    /// ranked by it, and the chains' bests with the best hypotheses, each ICP-polished, are
    /// ordered by it (`false`: by the pose score, the reference behaviour).
    pub verify: bool,
    pub seed: u64,
}

/// Inclusive ranges `(name, min, max)` of the search's integer settings. The maxima bound the
/// work (chains × steps × points) and memory of one call far above any useful setting (the
/// presets use 8 chains of 600–10 000 steps), so a mistyped count is refused at once instead of
/// running for days; point counts are clamped to the model's size, so they only need to fit.
pub const COUNT_LIMITS: [(&str, usize, usize); 13] = [
    ("chains", 1, 1024),
    ("steps", 1, 10_000_000),
    ("model_points", 1, crate::limits::MAX_ROWS),
    ("screen_points", 0, crate::limits::MAX_ROWS),
    ("refine_steps", 0, 10_000_000),
    ("anchors", 0, crate::limits::MAX_ROWS),
    ("pool_size", 0, crate::limits::MAX_ROWS),
    ("icp_iterations", 0, 10_000),
    ("model_references", 1, crate::limits::MAX_ROWS),
    // A vote's table of cells grows with partners × references: 10⁴ partners is far above use.
    ("partners", 1, 10_000),
    ("rank_points", 1, crate::limits::MAX_ROWS),
    ("fine_rank_points", 1, crate::limits::MAX_ROWS),
    ("verified_hypotheses", 0, crate::limits::MAX_ROWS),
];

/// Fewest model particles a pose search accepts: two oriented points at distinct positions fix
/// a rigid motion (one point leaves the spin about its normal and any pose's translation free).
pub const MIN_MODEL_PARTICLES: usize = 2;

impl PoseSearch {
    /// Nuklei's defaults for a model of `model_len` particles and diameter `diameter` (m):
    /// 8 chains, n = min(|model|, 1000), 10·n steps, 75 % independent proposals, T from 0.5 to
    /// 0.05 over the first 20 % of the chain, no screen, single-point proposals, no refinement.
    pub fn reference(
        model_len: usize,
        diameter: f64,
        scene_bandwidth: f64,
        seed: u64,
    ) -> PoseSearch {
        let n = model_len.min(1000);
        PoseSearch {
            chains: 8,
            steps: 10 * n,
            model_points: n,
            screen_points: 0,
            independent_fraction: 0.75,
            temperature: (0.5, 0.05),
            anneal_fraction: 0.2,
            local_position: (0.1 * diameter, scene_bandwidth),
            local_orientation: (0.5, 0.05),
            proposals: Proposals::SinglePoint,
            refine_steps: 0,
            saturation: 0.0,
            anchors: 0,
            pool_size: 0,
            viewpoint: None,
            free_space_weight: 0.0,
            icp_iterations: 0,
            verify: false,
            model_references: 1500,
            partners: 200,
            rank_points: 300,
            fine_rank_points: 600,
            verified_hypotheses: 8,
            canonical_partner_sign: false,
            seed,
        }
    }

    /// The project's defaults: a pool of point-pair-vote hypotheses from 600 scene points (of
    /// object-sized segments) ranked by segment coverage, robust (saturated) scores, a
    /// 48-particle delayed-acceptance screen, 150 particles per score, 400 steps per chain (the
    /// chains start from verified hypotheses: 600 solved no more benchmark scenes), and the
    /// verification of the chains' bests and the best hypotheses after an ICP polish; the
    /// point-pair table holds one canonical sign per partner normal. No greedy refinement of
    /// the chains: the ICP polish that follows supersedes it (without it the benchmark solved
    /// the same moderate and hard scenes and one more extreme one, for a tenth less time).
    pub fn fast(model_len: usize, diameter: f64, scene_bandwidth: f64, seed: u64) -> PoseSearch {
        PoseSearch {
            chains: 8,
            steps: 400,
            model_points: model_len.min(150),
            screen_points: 48,
            independent_fraction: 0.3,
            proposals: Proposals::PointPairs,
            refine_steps: 0,
            saturation: 0.5,
            anchors: 600,
            pool_size: 64,
            free_space_weight: 1.0,
            icp_iterations: 10,
            verify: true,
            canonical_partner_sign: true,
            ..PoseSearch::reference(model_len, diameter, scene_bandwidth, seed)
        }
    }

    /// The `fast` preset as it was before the speed-up of issue 10 (kept to compare with, and
    /// for whoever wants the larger search): 600 steps per chain, a greedy refinement of the two
    /// best chains (300 steps), and the point-pair table holds both signs of every partner
    /// normal.
    pub fn thorough(
        model_len: usize,
        diameter: f64,
        scene_bandwidth: f64,
        seed: u64,
    ) -> PoseSearch {
        PoseSearch {
            steps: 600,
            refine_steps: 300,
            canonical_partner_sign: false,
            ..PoseSearch::fast(model_len, diameter, scene_bandwidth, seed)
        }
    }

    fn validate(&self) -> crate::Result<()> {
        let counts = [
            self.chains,
            self.steps,
            self.model_points,
            self.screen_points,
            self.refine_steps,
            self.anchors,
            self.pool_size,
            self.icp_iterations,
            self.model_references,
            self.partners,
            self.rank_points,
            self.fine_rank_points,
            self.verified_hypotheses,
        ];
        for ((name, lo, hi), v) in COUNT_LIMITS.iter().zip(counts) {
            if !(*lo..=*hi).contains(&v) {
                return Err(crate::invalid!(
                    "{name} must be an integer in [{lo}, {hi}], got {v}"
                ));
            }
        }
        let (t0, t1) = self.temperature;
        if !(t0 > 0.0 && t1 > 0.0 && t0.is_finite() && t1.is_finite()) {
            return Err(crate::invalid!(
                "temperatures must be positive, got {t0} and {t1}"
            ));
        }
        if !(0.0..=1.0).contains(&self.independent_fraction)
            || !(0.0..=1.0).contains(&self.anneal_fraction)
        {
            return Err(crate::invalid!(
                "independent_fraction and anneal_fraction must lie in [0, 1]"
            ));
        }
        for (name, (a, b)) in [
            ("local_position", self.local_position),
            ("local_orientation", self.local_orientation),
        ] {
            if !(a > 0.0 && b > 0.0 && a.is_finite() && b.is_finite()) {
                return Err(crate::invalid!(
                    "{name} bandwidths must be positive, got ({a}, {b})"
                ));
            }
        }
        if let Some(v) = self.viewpoint {
            if v.iter().any(|c| !c.is_finite()) {
                return Err(crate::invalid!("viewpoint must be finite, got {v:?}"));
            }
        }
        if !(self.free_space_weight.is_finite() && self.free_space_weight >= 0.0) {
            return Err(crate::invalid!(
                "free_space_weight must be >= 0, got {}",
                self.free_space_weight
            ));
        }
        if !(self.saturation.is_finite() && self.saturation >= 0.0) {
            return Err(crate::invalid!(
                "saturation must be >= 0, got {}",
                self.saturation
            ));
        }
        Ok(())
    }
}

/// The best pose of one chain and its score (mean scene density at the moved model particles),
/// with its verification score `V` when the search verifies.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainResult {
    pub pose: Pose,
    pub score: f64,
    pub verification: Option<f64>,
}

/// Result of a search: every chain's best, re-scored on all model particles — and, when the
/// search verifies, the best point-pair hypotheses too — best first.
#[derive(Debug, Clone)]
pub struct PoseEstimate {
    pub chains: Vec<ChainResult>,
    /// Where the time went (wall clock; for profiling — the only part of the result that is not
    /// determined by the seed).
    pub seconds: StageSeconds,
}

/// Wall-clock seconds of each stage of a search.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageSeconds {
    /// Scoring level, point-pair table, kd-tree, free-space grid and scene segments.
    pub setup: f64,
    /// Point-pair votes of the anchors (hypothesis generation).
    pub voting: f64,
    /// Ranking the hypotheses into the pool (verification or pose score on model subsets).
    pub ranking: f64,
    /// The annealed chains, each best re-scored on every model particle.
    pub annealing: f64,
    /// Greedy refinement of the best chains.
    pub refinement: f64,
    /// ICP polish and verification of the candidates (chains' bests and best hypotheses).
    pub polish: f64,
}

impl StageSeconds {
    /// `(name, seconds)` of every stage, in search order.
    pub fn named(&self) -> [(&'static str, f64); 6] {
        [
            ("setup", self.setup),
            ("voting", self.voting),
            ("ranking", self.ranking),
            ("annealing", self.annealing),
            ("refinement", self.refinement),
            ("polish", self.polish),
        ]
    }
}

impl PoseEstimate {
    pub fn best(&self) -> &ChainResult {
        &self.chains[0]
    }
}

/// Chains refined after the search (the best ones after re-scoring).
const REFINED_CHAINS: usize = 2;

/// The free-space grid of a search with a viewpoint: cells of 2.5 position bandwidths at the
/// scene's median range, depth tolerance 3 bandwidths.
pub(super) fn free_space(scene: &R3S2Density, params: &PoseSearch) -> Option<FreeSpace> {
    let c = params.viewpoint?;
    if params.free_space_weight <= 0.0 {
        return None;
    }
    let mut ranges: Vec<f64> = scene
        .positions()
        .iter()
        .map(|p| rotation::norm3(&rotation::sub3(p, &c)))
        .collect();
    ranges.sort_by(f64::total_cmp);
    let median = ranges[ranges.len() / 2].max(1e-6);
    let st = scene.kernel().sigma_t;
    FreeSpace::new(scene.positions(), &c, 2.5 * st / median, 3.0 * st)
}

/// Refuse a model too small to have a pose (before any setting derived from its size is checked,
/// so the message names the real problem) and a scene of fewer particles than that.
pub fn check_models(model: &R3S2Density, scene: &R3S2Density) -> crate::Result<()> {
    let n = model.len();
    if n < MIN_MODEL_PARTICLES {
        return Err(crate::invalid!(
            "the model has {n} particle{}: pose estimation needs at least {MIN_MODEL_PARTICLES} \
             particles at distinct positions",
            if n == 1 { "" } else { "s" }
        ));
    }
    let d = diameter(model);
    if !(d > 0.0) {
        return Err(crate::invalid!(
            "the model's {n} particles all lie at one point: pose estimation needs at least \
             {MIN_MODEL_PARTICLES} particles at distinct positions"
        ));
    }
    if !d.is_finite() {
        return Err(crate::invalid!(
            "the model's extent overflows the float range (coordinates near ±1.8e308): \
             give positions in metres"
        ));
    }
    if scene.len() < MIN_MODEL_PARTICLES {
        return Err(crate::invalid!(
            "the scene has {} particle: pose estimation needs at least {MIN_MODEL_PARTICLES}",
            scene.len()
        ));
    }
    Ok(())
}

/// Largest distance between two model particles' positions, approximated through the bounding box
/// diagonal (exact for a box-shaped cloud, within √3 otherwise) — used to scale defaults.
pub fn diameter(model: &R3S2Density) -> f64 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for p in model.positions() {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    rotation::norm3(&rotation::sub3(&hi, &lo))
}

/// Run the search: chains in parallel (deterministic for a seed whatever the thread count), each
/// chain's best re-scored on every model particle, best first.
pub fn estimate_pose(
    model: &R3S2Density,
    scene: &R3S2Density,
    params: &PoseSearch,
) -> crate::Result<PoseEstimate> {
    check_models(model, scene)?;
    params.validate()?;
    let mut clock = StageClock::start();
    let mut ctx = Context::new(model, scene, params, diameter(model))?;
    let mut seconds = StageSeconds {
        setup: clock.lap(),
        ..StageSeconds::default()
    };
    (seconds.voting, seconds.ranking) = ctx.build_pool();
    clock.lap();
    let all: Vec<u32> = (0..model.len() as u32).collect();
    let mut chains: Vec<(usize, ChainResult)> = parallel::install(|| {
        (0..params.chains)
            .into_par_iter()
            .map(|c| (c, ctx.rescore(ctx.run_chain(c), &all)))
            .collect()
    });
    chains.sort_by(|a, b| b.1.score.total_cmp(&a.1.score).then(a.0.cmp(&b.0)));
    seconds.annealing = clock.lap();
    // Chains mostly agree: refining the best few is as good as refining all, and cheaper.
    if params.refine_steps > 0 {
        let top = chains.len().min(REFINED_CHAINS);
        let refined: Vec<ChainResult> = parallel::install(|| {
            chains[..top]
                .par_iter()
                .map(|(c, r)| ctx.rescore(ctx.refine(&r.pose, *c), &all))
                .collect()
        });
        for (slot, r) in chains.iter_mut().zip(refined) {
            if r.score > slot.1.score {
                slot.1 = r;
            }
        }
        chains.sort_by(|a, b| b.1.score.total_cmp(&a.1.score).then(a.0.cmp(&b.0)));
    }
    seconds.refinement = clock.lap();
    let chains = ctx.polish_and_order(chains.into_iter().map(|(_, r)| r).collect(), &all);
    seconds.polish = clock.lap();
    Ok(PoseEstimate { chains, seconds })
}

/// Wall-clock laps of a search's stages.
struct StageClock(std::time::Instant);

impl StageClock {
    fn start() -> StageClock {
        StageClock(std::time::Instant::now())
    }

    /// Seconds since the last lap (or the start).
    fn lap(&mut self) -> f64 {
        let now = std::time::Instant::now();
        let dt = now.duration_since(self.0).as_secs_f64();
        self.0 = now;
        dt
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{Kernel, KernelKind};
    use crate::manifold::Direction;
    use crate::rng::Rng;

    /// A sphere-with-a-bump model found in a scene made of the moved model plus clutter.
    #[test]
    fn recovers_a_known_pose() {
        let mut rng = Rng::stream(1, 0);
        let mut rows = Vec::new();
        for _ in 0..600 {
            // An elongated, asymmetric blob: ellipsoid surface with axes 6, 3, 2 cm.
            let v = rotation::normalize3(&[rng.normal(), rng.normal(), rng.normal()]);
            let p = [
                0.06 * v[0],
                0.03 * v[1],
                0.02 * v[2] + if v[0] > 0.5 { 0.02 } else { 0.0 },
            ];
            let n = rotation::normalize3(&[v[0] / 0.06, v[1] / 0.03, v[2] / 0.02]);
            rows.extend(p);
            rows.extend(n);
        }
        let k = Kernel::<Direction>::new(KernelKind::Gaussian, 0.004, 0.3, 4.0).unwrap();
        let model = R3S2Density::from_rows(&rows, None, k).unwrap();
        let truth = Pose {
            t: [0.3, -0.1, 0.05],
            q: rotation::normalize4(&[0.8, 0.2, -0.4, 0.3]),
        };
        let moved = model.transformed(&truth).unwrap();
        let mut srows = moved.rows();
        for _ in 0..600 {
            srows.extend([
                0.3 + 0.3 * (rng.uniform() - 0.5),
                -0.1 + 0.3 * (rng.uniform() - 0.5),
                0.0,
            ]);
            srows.extend([0.0, 0.0, 1.0]);
        }
        let scene = R3S2Density::from_rows(&srows, None, k).unwrap();
        let params = PoseSearch::fast(model.len(), diameter(&model), 0.004, 3);
        let est = estimate_pose(&model, &scene, &params).unwrap();
        let b = est.best();
        let dt = rotation::norm3(&rotation::sub3(&b.pose.t, &truth.t));
        let dr = rotation::rotation_distance(&b.pose.q, &truth.q);
        assert!(dt < 0.01 && dr < 0.15, "dt {dt} dr {dr}");
    }
}
