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
    pub seed: u64,
}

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
            seed,
        }
    }

    /// The project's defaults: point-pair proposals, robust (saturated) scores, a 48-particle
    /// delayed-acceptance screen, 300 particles per score, 2 000 steps, and a greedy refinement.
    pub fn fast(model_len: usize, diameter: f64, scene_bandwidth: f64, seed: u64) -> PoseSearch {
        PoseSearch {
            chains: 8,
            steps: 2000,
            model_points: model_len.min(300),
            screen_points: 48,
            independent_fraction: 0.6,
            proposals: Proposals::PointPairs,
            refine_steps: 300,
            saturation: 0.5,
            ..PoseSearch::reference(model_len, diameter, scene_bandwidth, seed)
        }
    }

    fn validate(&self) -> crate::Result<()> {
        if self.chains == 0 || self.steps == 0 || self.model_points == 0 {
            return Err(crate::invalid!(
                "chains, steps and model_points must be >= 1"
            ));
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
        if !(self.saturation.is_finite() && self.saturation >= 0.0) {
            return Err(crate::invalid!(
                "saturation must be >= 0, got {}",
                self.saturation
            ));
        }
        Ok(())
    }
}

/// The best pose of one chain and its score (mean scene density at the moved model particles).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChainResult {
    pub pose: Pose,
    pub score: f64,
}

/// Result of a search: every chain's best, re-scored on all model particles, best first.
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
#[derive(Debug, Clone, Copy)]
pub struct Scoring {
    /// `0`: the plain density (Eq. 2.25); else contributions `min(s/s_sat, 1)`.
    pub s_sat: f64,
}

impl Scoring {
    /// Plain cross-correlation.
    pub const PLAIN: Scoring = Scoring { s_sat: 0.0 };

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
        }
    }

    #[inline]
    fn contribution(&self, v: f64) -> f64 {
        if self.s_sat > 0.0 {
            (v / self.s_sat).min(1.0)
        } else {
            v
        }
    }
}

/// Score of pose `x`: the mean contribution of the model particles `idx` moved by `x` — with
/// [`Scoring::PLAIN`], the Monte Carlo cross-correlation of Eq. 2.25 with the model particles
/// as draws (unnormalised scene density).
pub fn score(
    model: &R3S2Density,
    scene: &R3S2Density,
    x: &Pose,
    idx: &[u32],
    scoring: Scoring,
) -> f64 {
    partial_sum(model, scene, x, idx, scoring) / idx.len().max(1) as f64
}

#[inline]
fn partial_sum(
    model: &R3S2Density,
    scene: &R3S2Density,
    x: &Pose,
    idx: &[u32],
    scoring: Scoring,
) -> f64 {
    let (mp, mo) = (model.positions(), model.orientations());
    idx.iter()
        .map(|&i| {
            let i = i as usize;
            scoring.contribution(scene.value_at(
                &x.apply(&mp[i]),
                &Direction::transform(x, &mo[i]),
                EvalMethod::Tree,
            ))
        })
        .sum()
}

/// Per-chain scratch buffers of the point-pair proposals.
#[derive(Default)]
struct Scratch {
    near: Vec<u32>,
    picked: Vec<u32>,
    partners: Vec<(Vec3, Vec3)>,
    votes: Vec<u16>,
}

/// Everything the chains share, built once per search.
struct Context<'a> {
    model: &'a R3S2Density,
    scene: &'a R3S2Density,
    params: &'a PoseSearch,
    scoring: Scoring,
    centroid: Vec3,
    scene_tree: KdTree,
    ppf: Option<PpfModel>,
}

impl<'a> Context<'a> {
    fn new(
        model: &'a R3S2Density,
        scene: &'a R3S2Density,
        params: &'a PoseSearch,
        diameter: f64,
    ) -> Self {
        let mp = model.positions();
        let mut centroid = [0.0; 3];
        for p in mp {
            centroid = rotation::add3(&centroid, p);
        }
        let centroid = rotation::scale3(&centroid, 1.0 / mp.len() as f64);
        let ppf = (params.proposals == Proposals::PointPairs).then(|| {
            // Deterministic subsets keep the table small: ≤ 150 references, ≤ 400 partners.
            let refs: Vec<usize> = (0..mp.len()).step_by((mp.len() / 150).max(1)).collect();
            let partners: Vec<usize> = (0..mp.len()).step_by((mp.len() / 400).max(1)).collect();
            PpfModel::build(
                mp,
                model.orientations(),
                &refs,
                &partners,
                PpfParams::for_diameter(diameter),
            )
        });
        Context {
            model,
            scene,
            params,
            scoring: Scoring::robust(scene, params.saturation),
            centroid,
            scene_tree: KdTree::build(scene.positions()),
            ppf,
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

    /// Point-pair voting proposal from a random scene reference point; falls back to a single
    /// point when nothing matches.
    fn point_pair(&self, rng: &mut Rng, scratch: &mut Scratch) -> Pose {
        let Some(ppf) = &self.ppf else {
            return self.single_point(rng);
        };
        let (sp, so) = (self.scene.positions(), self.scene.orientations());
        let a = rng.below(sp.len());
        let pp = ppf.params();
        let (lo2, hi2) = (pp.min_distance.powi(2), pp.max_distance.powi(2));
        let order = self.scene_tree.order();
        scratch.near.clear();
        self.scene_tree.for_each_leaf_near(&sp[a], hi2, |s, e| {
            for &i in &order[s..e] {
                let d2 = (0..3)
                    .map(|k| (sp[i as usize][k] - sp[a][k]).powi(2))
                    .sum::<f64>();
                if d2 >= lo2 && d2 <= hi2 {
                    scratch.near.push(i);
                }
            }
        });
        crate::ppf::pick_partners(&scratch.near, 48, rng, &mut scratch.picked);
        scratch.partners.clear();
        scratch.partners.extend(
            scratch
                .picked
                .iter()
                .map(|&i| (sp[i as usize], so[i as usize])),
        );
        match ppf.vote(&sp[a], &so[a], &scratch.partners, &mut scratch.votes) {
            Some((pose, count)) if count >= 3 => pose,
            _ => self.single_point(rng),
        }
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

    fn run_chain(&self, chain: usize) -> ChainResult {
        let p = self.params;
        let mut rng = Rng::stream(p.seed, chain as u64);
        let m = self.model.len();
        // A random order of the model particles: the first n score, the first n₁ screen.
        let mut perm: Vec<u32> = (0..m as u32).collect();
        for i in (1..m).rev() {
            perm.swap(i, rng.below(i + 1));
        }
        let n = p.model_points.min(m);
        let n1 = p.screen_points.min(n);
        let eval = &perm[..n];
        let mut nbrs = Scratch::default();

        let mut x = self.independent(&mut rng, &mut nbrs);
        let mut head = partial_sum(self.model, self.scene, &x, &eval[..n1], self.scoring);
        let mut s =
            (head + partial_sum(self.model, self.scene, &x, &eval[n1..], self.scoring)) / n as f64;
        let mut best = ChainResult { pose: x, score: s };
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
                self.independent(&mut rng, &mut nbrs)
            } else {
                self.local(
                    &x,
                    pt0 * (pt1 / pt0).powf(f),
                    pr0 * (pr1 / pr0).powf(f),
                    &mut rng,
                )
            };
            // Stage 1 (screen): the first n₁ particles' mean, Metropolis on it.
            let (head_y, log_screen) = if n1 > 0 {
                let h = partial_sum(self.model, self.scene, &y, &eval[..n1], self.scoring);
                let lr = (h.ln() - head.ln()) / temp;
                if h <= 0.0 || rng.uniform_open0().ln() > lr.min(0.0) {
                    continue;
                }
                (h, lr)
            } else {
                (0.0, 0.0)
            };
            // Stage 2: the full score, with the screen's ratio divided out (delayed acceptance).
            let sy = (head_y + partial_sum(self.model, self.scene, &y, &eval[n1..], self.scoring))
                / n as f64;
            let lr = (sy.ln() - s.ln()) / temp - log_screen.min(0.0);
            if sy > 0.0 && (s <= 0.0 || rng.uniform_open0().ln() <= lr.min(0.0)) {
                x = y;
                s = sy;
                head = head_y;
                if s > best.score {
                    best = ChainResult { pose: x, score: s };
                }
            }
        }
        // Greedy refinement: local moves with shrinking bandwidths, kept only when better.
        for step in 0..p.refine_steps {
            let f = step as f64 / p.refine_steps as f64;
            let y = self.local(
                &best.pose,
                pt1 * (0.2f64).powf(f),
                pr1 * (0.2f64).powf(f),
                &mut rng,
            );
            let sy = score(self.model, self.scene, &y, eval, self.scoring);
            if sy > best.score {
                best = ChainResult { pose: y, score: sy };
            }
        }
        best
    }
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
    params.validate()?;
    let diam = diameter(model);
    if !(diam > 0.0) {
        return Err(crate::invalid!(
            "the model's particles all lie at one point: its pose is undefined"
        ));
    }
    let ctx = Context::new(model, scene, params, diam);
    let all: Vec<u32> = (0..model.len() as u32).collect();
    let mut chains: Vec<ChainResult> = parallel::install(|| {
        (0..params.chains)
            .into_par_iter()
            .map(|c| {
                let r = ctx.run_chain(c);
                ChainResult {
                    pose: r.pose,
                    score: score(model, scene, &r.pose, &all, ctx.scoring),
                }
            })
            .collect()
    });
    chains.sort_by(|a, b| b.score.total_cmp(&a.score));
    Ok(PoseEstimate { chains })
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
        let moved = model.transformed(&truth);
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
