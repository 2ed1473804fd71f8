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

use crate::correlation::Alignment;
use crate::density::{EvalMethod, R3S2Density};
use crate::kdtree::KdTree;
use crate::manifold::{Direction, Orientation};
use crate::parallel;
use crate::ppf::{PpfModel, PpfParams};
use crate::rng::Rng;
use crate::rotation::{self, Pose, Vec3};
use crate::verify::{SceneSegments, VerifyParams, VerifyScratch};
use crate::visibility::{FreeSpace, Seen};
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
pub const COUNT_LIMITS: [(&str, usize, usize); 8] = [
    ("chains", 1, 1024),
    ("steps", 1, 10_000_000),
    ("model_points", 1, crate::limits::MAX_ROWS),
    ("screen_points", 0, crate::limits::MAX_ROWS),
    ("refine_steps", 0, 10_000_000),
    ("anchors", 0, crate::limits::MAX_ROWS),
    ("pool_size", 0, crate::limits::MAX_ROWS),
    ("icp_iterations", 0, 10_000),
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
            seed,
        }
    }

    /// The project's defaults: a pool of point-pair-vote hypotheses from 600 scene points (of
    /// object-sized segments) ranked by segment coverage, robust (saturated) scores, a
    /// 48-particle delayed-acceptance screen, 150 particles per score, 600 steps per chain, a
    /// greedy refinement of the two best chains, and the verification of the chains' bests and
    /// the best hypotheses after an ICP polish.
    pub fn fast(model_len: usize, diameter: f64, scene_bandwidth: f64, seed: u64) -> PoseSearch {
        PoseSearch {
            chains: 8,
            steps: 600,
            model_points: model_len.min(150),
            screen_points: 48,
            independent_fraction: 0.3,
            proposals: Proposals::PointPairs,
            refine_steps: 300,
            saturation: 0.5,
            anchors: 600,
            pool_size: 64,
            free_space_weight: 1.0,
            icp_iterations: 10,
            verify: true,
            ..PoseSearch::reference(model_len, diameter, scene_bandwidth, seed)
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
}

impl PoseEstimate {
    pub fn best(&self) -> &ChainResult {
        &self.chains[0]
    }
}

/// How a model particle's scene density becomes its contribution to a pose score.
#[derive(Debug, Clone)]
pub struct Scoring {
    /// `0`: the plain density (Eq. 2.25); else contributions `min(s/s_sat, 1)`.
    pub s_sat: f64,
    /// Free-space evidence of the view and the penalty per violating particle.
    pub free_space: Option<std::sync::Arc<FreeSpace>>,
    pub free_space_weight: f64,
}

impl Scoring {
    /// Plain cross-correlation.
    pub const PLAIN: Scoring = Scoring {
        s_sat: 0.0,
        free_space: None,
        free_space_weight: 0.0,
    };

    /// Robust scoring with `s_sat = fraction × median` of the scene density at (up to 512 of)
    /// its own particles: the level a model particle lying on a seen surface reaches. Saturation
    /// turns the score into the fraction of model particles the scene supports, so dense clutter
    /// (a table near the camera) cannot outweigh a partly visible object. `fraction = 0`: plain.
    pub fn robust(scene: &R3S2Density, fraction: f64) -> Scoring {
        if fraction <= 0.0 {
            return Scoring::PLAIN;
        }
        let (sp, so) = (scene.positions(), scene.orientations());
        let stride = (sp.len() / 512).max(1);
        let mut v: Vec<f64> = (0..sp.len())
            .step_by(stride)
            .map(|i| scene.value_at(&sp[i], &so[i], EvalMethod::Tree))
            .collect();
        v.sort_by(f64::total_cmp);
        let median = v[v.len() / 2];
        Scoring {
            s_sat: if median > 0.0 { fraction * median } else { 0.0 },
            ..Scoring::PLAIN
        }
    }

    /// The same scoring, each particle in space the sensor saw empty costing `weight`.
    pub fn with_free_space(self, free_space: Option<FreeSpace>, weight: f64) -> Scoring {
        Scoring {
            free_space: free_space.map(std::sync::Arc::new),
            free_space_weight: weight,
            ..self
        }
    }

    /// Contribution of one moved model particle at `x` with scene density `v`: its (saturated)
    /// density, minus the penalty where a view says the space is empty.
    #[inline]
    fn contribution(&self, v: f64, x: &Vec3) -> f64 {
        let c = if self.s_sat > 0.0 {
            (v / self.s_sat).min(1.0)
        } else {
            v
        };
        match &self.free_space {
            Some(fs) if fs.classify(x) == Seen::Free => c - self.free_space_weight,
            _ => c,
        }
    }
}

/// Score of pose `x` over the model particles `idx`: their mean contribution — with
/// [`Scoring::PLAIN`], the Monte Carlo cross-correlation of Eq. 2.25 with the model particles
/// as draws (unnormalised scene density).
pub fn score(
    model: &R3S2Density,
    scene: &R3S2Density,
    x: &Pose,
    idx: &[u32],
    scoring: &Scoring,
) -> f64 {
    mean(partial_sum(model, scene, x, idx, scoring), idx.len())
}

/// Summed contributions of the model particles `idx` moved by `x`.
#[inline]
fn partial_sum(
    model: &R3S2Density,
    scene: &R3S2Density,
    x: &Pose,
    idx: &[u32],
    scoring: &Scoring,
) -> f64 {
    let (mp, mo) = (model.positions(), model.orientations());
    // Colours count only when both sides have them (a model particle's pair against the scene's).
    let colours = model.appearance().filter(|_| scene.appearance().is_some());
    idx.iter()
        .map(|&i| {
            let i = i as usize;
            let p = x.apply(&mp[i]);
            let o = Direction::transform(x, &mo[i]);
            let v = match colours {
                Some(a) => scene.value_at_appearance(&p, &o, a.colour(i), EvalMethod::Tree),
                None => scene.value_at(&p, &o, EvalMethod::Tree),
            };
            scoring.contribution(v, &p)
        })
        .sum()
}

#[inline]
fn mean(sum: f64, n: usize) -> f64 {
    sum / n.max(1) as f64
}

/// Chains refined after the search (the best ones after re-scoring).
const REFINED_CHAINS: usize = 2;

/// Hypotheses kept from each reference point's vote: clutter partners add spurious votes, so the
/// right cell is often second or third.
const VOTES_PER_ANCHOR: usize = 3;
/// Partners of a reference point in its vote (more partners: the right cell stands out more).
const MAX_PARTNERS: usize = 200;

/// Model particles ranking the point-pair hypotheses before the pool is chosen (fewer rank
/// the true pose below clutter-fitting ones too often).
const POOL_SCREEN_POINTS: usize = 120;
/// The same with verification: the coverage estimate of a segment needs a few particles on it.
const VERIFY_SCREEN_POINTS: usize = 300;
/// Model particles of the second, finer verification ranking of the pool.
const VERIFY_FINE_POINTS: usize = 600;
/// Fewest scene particles in object-sized segments for anchors to be restricted to them.
const MIN_ELIGIBLE_ANCHORS: usize = 200;
/// Best pool hypotheses verified (after ICP) beside the chains' results.
const VERIFIED_HYPOTHESES: usize = 8;

/// Per-chain scratch buffers of the point-pair proposals.
#[derive(Default)]
struct Scratch {
    near: Vec<u32>,
    picked: Vec<u32>,
    partners: Vec<(Vec3, Vec3)>,
    votes: Vec<u16>,
    touched: Vec<u32>,
}

/// Everything the chains share, built once per search.
struct Context<'a> {
    model: &'a R3S2Density,
    scene: &'a R3S2Density,
    params: &'a PoseSearch,
    /// How poses are scored against the scene.
    scoring: Scoring,
    centroid: Vec3,
    scene_tree: KdTree,
    ppf: Option<PpfModel>,
    /// Verified point-pair hypotheses, best first (empty: none made).
    pool: Vec<Pose>,
    /// Smooth scene segments of the verification (`None`: the search does not verify).
    segments: Option<SceneSegments>,
}

impl<'a> Context<'a> {
    fn new(
        model: &'a R3S2Density,
        scene: &'a R3S2Density,
        params: &'a PoseSearch,
        diameter: f64,
    ) -> crate::Result<Self> {
        let mp = model.positions();
        let mut centroid = [0.0; 3];
        for p in mp {
            centroid = rotation::add3(&centroid, p);
        }
        let centroid = rotation::scale3(&centroid, 1.0 / mp.len() as f64);
        let scoring = Scoring::robust(scene, params.saturation)
            .with_free_space(free_space(scene, params), params.free_space_weight);

        let ppf = (params.proposals == Proposals::PointPairs).then(|| {
            // Deterministic subsets keep the table small: ≤ 1500 references, ≤ 200 partners.
            let refs: Vec<usize> = (0..mp.len()).step_by((mp.len() / 1500).max(1)).collect();
            let partners: Vec<usize> = (0..mp.len()).step_by((mp.len() / 200).max(1)).collect();
            PpfModel::build(
                mp,
                model.orientations(),
                &refs,
                &partners,
                PpfParams::for_diameter(diameter),
            )
        });
        let scene_tree = KdTree::build(scene.positions());
        let segments = if params.verify {
            let k = scene.kernel();
            Some(SceneSegments::with_tree(
                scene,
                scene_tree.clone(),
                VerifyParams::for_bandwidths(k.sigma_t, k.sigma_r),
            )?)
        } else {
            None
        };
        Ok(Context {
            model,
            scene,
            params,
            scoring,
            centroid,
            scene_tree,
            ppf,
            pool: Vec::new(),
            segments,
        })
    }

    /// How hypotheses are ranked: verification `V` when the search verifies, else the pose score.
    fn rank(&self, pose: &Pose, idx: &[u32], counts: &mut VerifyScratch) -> f64 {
        match &self.segments {
            Some(segs) => segs.score(self.model, pose, idx, counts),
            None => score(self.model, self.scene, pose, idx, &self.scoring),
        }
    }

    /// Reference proposal: random model particle onto random scene particle, random spin.
    fn single_point(&self, rng: &mut Rng) -> Pose {
        let (mp, mo) = (self.model.positions(), self.model.orientations());
        let (sp, so) = (self.scene.positions(), self.scene.orientations());
        let i = rng.below(mp.len());
        let j = rng.below(sp.len());
        // Axial normals: either sign of the scene normal, at random.
        let n = if rng.sign() < 0.0 {
            Direction::negate(&so[j])
        } else {
            so[j]
        };
        Direction::align(&(mp[i], mo[i]), &(sp[j], n), rng)
    }

    /// The `top` point-pair votes of scene reference point `a` (partners drawn with `rng`),
    /// those with at least 3 votes.
    fn vote_at(
        &self,
        a: usize,
        top: usize,
        rng: &mut Rng,
        scratch: &mut Scratch,
    ) -> Vec<(Pose, u16)> {
        let Some(ppf) = self.ppf.as_ref() else {
            return Vec::new();
        };
        let (sp, so) = (self.scene.positions(), self.scene.orientations());
        let pp = ppf.params();
        let (lo2, hi2) = (pp.min_distance.powi(2), pp.max_distance.powi(2));
        let order = self.scene_tree.order();
        scratch.near.clear();
        self.scene_tree.for_each_leaf_near(&sp[a], hi2, |s, e| {
            for &i in &order[s..e] {
                let q = &sp[i as usize];
                let d2 = (q[0] - sp[a][0]).powi(2)
                    + (q[1] - sp[a][1]).powi(2)
                    + (q[2] - sp[a][2]).powi(2);
                if d2 >= lo2 && d2 <= hi2 {
                    scratch.near.push(i);
                }
            }
        });
        crate::ppf::pick_partners(&scratch.near, MAX_PARTNERS, rng, &mut scratch.picked);
        scratch.partners.clear();
        scratch.partners.extend(
            scratch
                .picked
                .iter()
                .map(|&i| (sp[i as usize], so[i as usize])),
        );
        let mut v = ppf.vote(
            &sp[a],
            &so[a],
            &scratch.partners,
            top,
            &mut scratch.votes,
            &mut scratch.touched,
        );
        v.retain(|&(_, c)| c >= 3);
        v
    }

    /// Point-pair proposal: a hypothesis of the pool, or a fresh vote from a random scene point;
    /// a single-point proposal when neither exists.
    fn point_pair(&self, rng: &mut Rng, scratch: &mut Scratch) -> Pose {
        if !self.pool.is_empty() {
            return self.pool[rng.below(self.pool.len())];
        }
        let a = rng.below(self.scene.len());
        match self.vote_at(a, 1, rng, scratch).first() {
            Some((pose, _)) => *pose,
            None => self.single_point(rng),
        }
    }

    /// Vote from `anchors` evenly spread scene points (in parallel, one random stream each),
    /// score every hypothesis on a fixed screen of model particles, re-rank the best fourfold of
    /// the pool size on `model_points` particles, keep the `pool_size` best.
    fn build_pool(&mut self) {
        let p = self.params;
        if self.ppf.is_none() || p.anchors == 0 || p.pool_size == 0 {
            return;
        }
        // Reference points on the object make the right votes. With verification, a segment
        // larger than the model cannot be (all) the object — the table, a wall — so anchors are
        // spread over the particles of object-sized segments when there are enough of them.
        let eligible: Vec<usize> = match &self.segments {
            Some(segs) => {
                let limit = self.model.len() as u32;
                let sizes = segs.particle_segment_sizes();
                let small: Vec<usize> = (0..sizes.len()).filter(|&i| sizes[i] <= limit).collect();
                if small.len() >= MIN_ELIGIBLE_ANCHORS.min(sizes.len()) {
                    small
                } else {
                    (0..self.scene.len()).collect()
                }
            }
            None => (0..self.scene.len()).collect(),
        };
        let stride = (eligible.len() / p.anchors).max(1);
        let anchors: Vec<usize> = eligible.iter().step_by(stride).copied().collect();
        let m = self.model.len() as u32;
        let (n_screen, n_fine) = if self.segments.is_some() {
            (VERIFY_SCREEN_POINTS, VERIFY_FINE_POINTS)
        } else {
            (POOL_SCREEN_POINTS, p.model_points)
        };
        let screen: Vec<u32> = (0..m)
            .step_by(((m as usize) / n_screen.max(1)).max(1))
            .collect();
        let this = &*self;
        let mut hyps: Vec<(f64, usize, Pose)> = parallel::install(|| {
            anchors
                .par_iter()
                .with_min_len(16)
                .map_init(
                    || (Scratch::default(), VerifyScratch::default()),
                    |(scratch, counts), &a| {
                        let mut rng = Rng::stream(p.seed ^ 0xA11C_E5ED_5EED_0001, a as u64);
                        this.vote_at(a, VOTES_PER_ANCHOR, &mut rng, scratch)
                            .into_iter()
                            .map(|(pose, _)| (this.rank(&pose, &screen, counts), a, pose))
                            .collect::<Vec<_>>()
                    },
                )
                .flatten()
                .collect()
        });
        hyps.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        // The screen is noisy: re-rank its best fourfold on more particles before keeping the pool.
        hyps.truncate(4 * p.pool_size);
        let fine: Vec<u32> = (0..m)
            .step_by(((m as usize) / n_fine.max(1)).max(1))
            .collect();
        let mut ranked: Vec<(f64, usize, Pose)> = parallel::install(|| {
            hyps.par_iter()
                .map_init(VerifyScratch::default, |counts, h| {
                    (this.rank(&h.2, &fine, counts), h.1, h.2)
                })
                .collect()
        });
        ranked.sort_by(|x, y| y.0.total_cmp(&x.0).then(x.1.cmp(&y.1)));
        self.pool = ranked.into_iter().take(p.pool_size).map(|h| h.2).collect();
    }

    /// Local proposal: Gaussian translation and vMF rotation about the model's current centre.
    fn local(&self, x: &Pose, sigma_t: f64, sigma_r: f64, rng: &mut Rng) -> Pose {
        let kappa = crate::manifold::Quaternion::kappa_from_angle(sigma_r);
        let dq = crate::manifold::Quaternion::sample_vmf(&[1.0, 0.0, 0.0, 0.0], kappa, rng);
        let q = rotation::normalize4(&rotation::qmul(&dq, &x.q));
        let c = x.apply(&self.centroid);
        let c2 = [
            c[0] + sigma_t * rng.normal(),
            c[1] + sigma_t * rng.normal(),
            c[2] + sigma_t * rng.normal(),
        ];
        Pose {
            t: rotation::sub3(&c2, &rotation::rotate(&q, &self.centroid)),
            q,
        }
    }

    fn independent(&self, rng: &mut Rng, scratch: &mut Scratch) -> Pose {
        match self.params.proposals {
            Proposals::SinglePoint => self.single_point(rng),
            Proposals::PointPairs => self.point_pair(rng, scratch),
        }
    }

    /// One chain's best pose (its score on the chain's particles is not comparable across chains).
    fn run_chain(&self, chain: usize) -> Pose {
        let p = self.params;
        let mut rng = Rng::stream(p.seed, chain as u64);
        let m = self.model.len();
        // A random order of the model particles: the first n score, the first n₁ screen.
        let mut perm: Vec<u32> = (0..m as u32).collect();
        for i in (1..m).rev() {
            perm.swap(i, rng.below(i + 1));
        }
        let eval = &perm[..p.model_points.min(m)];
        let mut scratch = Scratch::default();
        let x0 = if self.pool.is_empty() {
            self.independent(&mut rng, &mut scratch)
        } else {
            self.pool[chain % self.pool.len()]
        };
        self.anneal(x0, eval, &mut rng, &mut scratch).pose
    }

    /// Greedy refinement of a chain's result: local moves with shrinking bandwidths, kept only
    /// when they raise the score on (up to `model_points`, evenly spread) model particles.
    fn refine(&self, start: &Pose, chain: usize) -> Pose {
        let p = self.params;
        let mut rng = Rng::stream(p.seed ^ 0x0DDB_A11_5EED_0002, chain as u64);
        let m = self.model.len();
        let eval: Vec<u32> = (0..m as u32)
            .step_by((m / p.model_points.max(1)).max(1))
            .collect();
        let (scene, scoring) = (self.scene, &self.scoring);
        let (pt1, pr1) = (p.local_position.1, p.local_orientation.1);
        let mut best = (*start, score(self.model, scene, start, &eval, scoring));
        for step in 0..p.refine_steps {
            let f = step as f64 / p.refine_steps as f64;
            let y = self.local(
                &best.0,
                pt1 * (0.2f64).powf(f),
                pr1 * (0.2f64).powf(f),
                &mut rng,
            );
            let sy = score(self.model, scene, &y, &eval, scoring);
            if sy > best.1 {
                best = (y, sy);
            }
        }
        best.0
    }

    /// Metropolis–Hastings with delayed acceptance from `x0` over the chain's steps (which set
    /// temperature and bandwidths); returns the best state.
    fn anneal(&self, x0: Pose, eval: &[u32], rng: &mut Rng, scratch: &mut Scratch) -> ChainResult {
        let p = self.params;
        let (scene, scoring) = (self.scene, &self.scoring);
        let n = eval.len();
        let n1 = p.screen_points.min(n);
        let mut x = x0;
        let mut head = partial_sum(self.model, scene, &x, &eval[..n1], scoring);
        let mut s = mean(
            head + partial_sum(self.model, scene, &x, &eval[n1..], scoring),
            n,
        );
        let mut head_score = mean(head, n1);
        let mut best = ChainResult {
            pose: x,
            score: s,
            verification: None,
        };
        let (t0, t1) = p.temperature;
        let ((pt0, pt1), (pr0, pr1)) = (p.local_position, p.local_orientation);
        for step in 0..p.steps {
            let f = step as f64 / p.steps as f64;
            let temp = if f < p.anneal_fraction && p.anneal_fraction > 0.0 {
                t0 * (t1 / t0).powf(f / p.anneal_fraction)
            } else {
                t1
            };
            let y = if rng.uniform() < p.independent_fraction {
                self.independent(rng, scratch)
            } else {
                self.local(
                    &x,
                    pt0 * (pt1 / pt0).powf(f),
                    pr0 * (pr1 / pr0).powf(f),
                    rng,
                )
            };
            // Stage 1 (screen): the first n₁ particles' mean, Metropolis on it.
            let (head_y, log_screen) = if n1 > 0 {
                let h = partial_sum(self.model, scene, &y, &eval[..n1], scoring);
                let hs = mean(h, n1);
                let lr = (hs.ln() - head_score.ln()) / temp;
                if hs <= 0.0 || (head_score > 0.0 && rng.uniform_open0().ln() > lr.min(0.0)) {
                    continue;
                }
                (h, if head_score > 0.0 { lr } else { 0.0 })
            } else {
                (0.0, 0.0)
            };
            // Stage 2: the full score, with the screen's ratio divided out (delayed acceptance).
            let sy = mean(
                head_y + partial_sum(self.model, scene, &y, &eval[n1..], scoring),
                n,
            );
            let lr = (sy.ln() - s.ln()) / temp - log_screen.min(0.0);
            if sy > 0.0 && (s <= 0.0 || rng.uniform_open0().ln() <= lr.min(0.0)) {
                x = y;
                s = sy;
                head = head_y;
                head_score = mean(head, n1);
                if s > best.score {
                    best = ChainResult {
                        pose: x,
                        score: s,
                        verification: None,
                    };
                }
            }
        }
        best
    }
}

/// Point-pair-vote hypotheses of `model` in `scene` from the given scene reference points (one
/// random stream each, from `seed`): `(reference index, pose, votes)` for those that voted.
pub fn vote_hypotheses(
    model: &R3S2Density,
    scene: &R3S2Density,
    anchors: &[usize],
    seed: u64,
) -> crate::Result<Vec<(usize, Pose, u16)>> {
    if let Some(&a) = anchors.iter().find(|&&a| a >= scene.len()) {
        return Err(crate::invalid!(
            "anchor {a} is not a scene particle index (scene has {})",
            scene.len()
        ));
    }
    check_models(model, scene)?;
    let params = PoseSearch {
        verify: false,
        ..PoseSearch::fast(model.len(), diameter(model), scene.kernel().sigma_t, seed)
    };
    let ctx = Context::new(model, scene, &params, diameter(model))?;
    Ok(parallel::install(|| {
        anchors
            .par_iter()
            .map_init(Scratch::default, |scratch, &a| {
                let mut rng = Rng::stream(seed ^ 0xA11C_E5ED_5EED_0001, a as u64);
                ctx.vote_at(a, VOTES_PER_ANCHOR, &mut rng, scratch)
                    .into_iter()
                    .map(|(pose, c)| (a, pose, c))
                    .collect::<Vec<_>>()
            })
            .flatten()
            .collect()
    }))
}

/// The free-space grid of a search with a viewpoint: cells of 2.5 position bandwidths at the
/// scene's median range, depth tolerance 3 bandwidths.
fn free_space(scene: &R3S2Density, params: &PoseSearch) -> Option<FreeSpace> {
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
    let diam = diameter(model);
    let mut ctx = Context::new(model, scene, params, diam)?;
    ctx.build_pool();
    let all: Vec<u32> = (0..model.len() as u32).collect();
    let scoring = &ctx.scoring;
    let rescore = |pose: Pose| ChainResult {
        pose,
        score: score(model, scene, &pose, &all, scoring),
        verification: None,
    };
    let mut chains: Vec<(usize, ChainResult)> = parallel::install(|| {
        (0..params.chains)
            .into_par_iter()
            .map(|c| (c, rescore(ctx.run_chain(c))))
            .collect()
    });
    chains.sort_by(|a, b| b.1.score.total_cmp(&a.1.score).then(a.0.cmp(&b.0)));
    // Chains mostly agree: refining the best few is as good as refining all, and cheaper.
    if params.refine_steps > 0 {
        let top = chains.len().min(REFINED_CHAINS);
        let refined: Vec<ChainResult> = parallel::install(|| {
            chains[..top]
                .par_iter()
                .map(|(c, r)| rescore(ctx.refine(&r.pose, *c)))
                .collect()
        });
        for (slot, r) in chains.iter_mut().zip(refined) {
            if r.score > slot.1.score {
                slot.1 = r;
            }
        }
        chains.sort_by(|a, b| b.1.score.total_cmp(&a.1.score).then(a.0.cmp(&b.0)));
    }
    let mp = model.positions();
    let icp_points: Vec<Vec3> = mp
        .iter()
        .step_by((mp.len() / 500).max(1))
        .copied()
        .collect();
    // Point-to-plane ICP of `pose`, pairs within `radius` metres.
    let polish = |pose: Pose, radius: f64, iterations: usize| {
        crate::icp::point_to_plane(
            &icp_points,
            scene.positions(),
            scene.orientations(),
            &ctx.scene_tree,
            pose,
            radius,
            iterations,
        )
    };
    if let Some(segs) = &ctx.segments {
        // Verification: the chains' bests and the best hypotheses (a chain's objective may lead
        // it off the true pose onto clutter), each ICP-polished, ranked by V.
        let mut candidates: Vec<Pose> = chains.iter().map(|(_, r)| r.pose).collect();
        candidates.extend(ctx.pool.iter().take(VERIFIED_HYPOTHESES).copied());
        let st = scene.kernel().sigma_t;
        let mut verified: Vec<(usize, ChainResult)> = parallel::install(|| {
            candidates
                .par_iter()
                .enumerate()
                .map_init(VerifyScratch::default, |counts, (k, &pose)| {
                    let mut v = segs.score(model, &pose, &all, counts);
                    let mut best = pose;
                    if params.icp_iterations > 0 {
                        // Pairs within 2.5 σ_t converge from afar (kept if V rises) ...
                        let coarse = polish(pose, 2.5 * st, params.icp_iterations);
                        let vc = segs.score(model, &coarse, &all, counts);
                        if vc >= v {
                            (best, v) = (coarse, vc);
                        }
                        // ... but let clutter and the occluder pull the pose by millimetres:
                        // pairs within 1.5 then 1 σ_t remove that bias (median ADD on the
                        // benchmark 2.3 → 1.5 mm), kept unless V drops by more than 2 %.
                        let fine = polish(
                            polish(best, 1.5 * st, params.icp_iterations / 2),
                            st,
                            2 * params.icp_iterations,
                        );
                        let vf = segs.score(model, &fine, &all, counts);
                        if vf >= 0.98 * v {
                            (best, v) = (fine, vf);
                        }
                    }
                    let r = ChainResult {
                        verification: Some(v),
                        ..rescore(best)
                    };
                    (k, r)
                })
                .collect()
        });
        verified.sort_by(|a, b| {
            let (va, vb) = (
                a.1.verification.unwrap_or(0.0),
                b.1.verification.unwrap_or(0.0),
            );
            vb.total_cmp(&va).then(a.0.cmp(&b.0))
        });
        return Ok(PoseEstimate {
            chains: verified.into_iter().map(|(_, r)| r).collect(),
        });
    }
    // ICP polish of the best pose, kept unless it lowers the score by more than 2 % (the
    // saturated score hardly sees sub-bandwidth gains; geometry does).
    if params.icp_iterations > 0 {
        let best = chains[0].1;
        let r = rescore(polish(
            best.pose,
            2.5 * scene.kernel().sigma_t,
            params.icp_iterations,
        ));
        if r.score >= 0.98 * best.score {
            chains[0].1 = r;
        }
    }
    Ok(PoseEstimate {
        chains: chains.into_iter().map(|(_, r)| r).collect(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{Kernel, KernelKind};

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
