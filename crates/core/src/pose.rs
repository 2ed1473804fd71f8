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
//! uniformly random spin about the normal — the reference algorithm), or the same from a
//! *point pair* (a second scene point at a model-like distance and a model pair of matching
//! point-pair feature fixes the spin), and *local* ones (an SE(3) kernel about the current pose,
//! rotating about the model's centre, bandwidth shrinking along the chain).
//!
//! Speed-up over the reference (where this module departs from it, and why): *delayed
//! acceptance* (Christen & Fox 2005) screens each proposal on a few model particles and pays for
//! the full score only when the screen passes; with the screen's ratio divided out in the second
//! stage the chain keeps the same invariant law. Point-pair proposals land near the true pose far
//! more often than single-point ones, whose spin is a guess.

use crate::correlation::Alignment;
use crate::density::{EvalMethod, R3S2Density};
use crate::kdtree::KdTree;
use crate::manifold::{Direction, Orientation};
use crate::parallel;
use crate::rng::Rng;
use crate::rotation::{self, Pose, Quat, Vec3};
use rayon::prelude::*;
use std::collections::HashMap;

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
    pub seed: u64,
}

impl PoseSearch {
    /// Nuklei's defaults for a model of `model_len` particles and diameter `diameter` (m):
    /// 8 chains, n = min(|model|, 1000), 10·n steps, 75 % independent proposals, T from 0.5 to
    /// 0.05 over the first 20 % of the chain, no screen, single-point proposals, no refinement.
    pub fn reference(model_len: usize, diameter: f64, scene_bandwidth: f64, seed: u64) -> PoseSearch {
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
            seed,
        }
    }

    /// The project's defaults: point-pair proposals, a 48-particle delayed-acceptance screen,
    /// 300 particles per score, 2 000 steps, and a greedy refinement on the full model.
    pub fn fast(model_len: usize, diameter: f64, scene_bandwidth: f64, seed: u64) -> PoseSearch {
        PoseSearch {
            chains: 8,
            steps: 2000,
            model_points: model_len.min(300),
            screen_points: 48,
            independent_fraction: 0.6,
            proposals: Proposals::PointPairs,
            refine_steps: 300,
            ..PoseSearch::reference(model_len, diameter, scene_bandwidth, seed)
        }
    }

    fn validate(&self) -> crate::Result<()> {
        if self.chains == 0 || self.steps == 0 || self.model_points == 0 {
            return Err(crate::invalid!("chains, steps and model_points must be >= 1"));
        }
        let (t0, t1) = self.temperature;
        if !(t0 > 0.0 && t1 > 0.0 && t0.is_finite() && t1.is_finite()) {
            return Err(crate::invalid!("temperatures must be positive, got {t0} and {t1}"));
        }
        if !(0.0..=1.0).contains(&self.independent_fraction) || !(0.0..=1.0).contains(&self.anneal_fraction) {
            return Err(crate::invalid!("independent_fraction and anneal_fraction must lie in [0, 1]"));
        }
        for (name, (a, b)) in [("local_position", self.local_position), ("local_orientation", self.local_orientation)] {
            if !(a > 0.0 && b > 0.0 && a.is_finite() && b.is_finite()) {
                return Err(crate::invalid!("{name} bandwidths must be positive, got ({a}, {b})"));
            }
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

/// Mean unnormalised scene density at the model particles `idx` moved by `x`: the Monte Carlo
/// cross-correlation of Eq. 2.25 with the model particles as draws.
pub fn score(model: &R3S2Density, scene: &R3S2Density, x: &Pose, idx: &[u32]) -> f64 {
    partial_sum(model, scene, x, idx) / idx.len().max(1) as f64
}

#[inline]
fn partial_sum(model: &R3S2Density, scene: &R3S2Density, x: &Pose, idx: &[u32]) -> f64 {
    let (mp, mo) = (model.positions(), model.orientations());
    idx.iter()
        .map(|&i| {
            let i = i as usize;
            scene.value_at(&x.apply(&mp[i]), &Direction::transform(x, &mo[i]), EvalMethod::Tree)
        })
        .sum()
}

/// Point-pair feature of two oriented points with axial normals: quantised distance and the
/// absolute cosines `|n₁·d̂|`, `|n₂·d̂|`, `|n₁·n₂|`.
#[derive(Debug, Clone, Copy)]
struct PairFeature {
    d_step: f64,
    c_step: f64,
}

impl PairFeature {
    fn key(&self, p1: &Vec3, n1: &Vec3, p2: &Vec3, n2: &Vec3) -> Option<(u32, u8, u8, u8)> {
        let d = rotation::sub3(p2, p1);
        let len = rotation::norm3(&d);
        if len <= 0.0 {
            return None;
        }
        let u = rotation::scale3(&d, 1.0 / len);
        let q = |c: f64| (c.abs().min(1.0) / self.c_step) as u8;
        Some(((len / self.d_step) as u32, q(rotation::dot3(n1, &u)), q(rotation::dot3(n2, &u)), q(rotation::dot3(n1, n2))))
    }
}

/// Local frame of an oriented point and a direction to a second point: columns `(n', e₂, e₃)`
/// with the axial normal's sign fixed by `n'·d ≥ 0`. `None` when `n ∥ d`.
fn pair_frame(p1: &Vec3, n1: &Vec3, p2: &Vec3) -> Option<[[f64; 3]; 3]> {
    let d = rotation::sub3(p2, p1);
    let n = if rotation::dot3(n1, &d) < 0.0 { rotation::scale3(n1, -1.0) } else { *n1 };
    let tang = rotation::sub3(&d, &rotation::scale3(&n, rotation::dot3(&d, &n)));
    let tl = rotation::norm3(&tang);
    if tl < 1e-9 * rotation::norm3(&d).max(1e-300) {
        return None;
    }
    let e2 = rotation::scale3(&tang, 1.0 / tl);
    let e3 = rotation::cross(&n, &e2);
    Some([[n[0], e2[0], e3[0]], [n[1], e2[1], e3[1]], [n[2], e2[2], e3[2]]])
}

fn quat_from_rotation_matrix(m: &[[f64; 3]; 3]) -> Quat {
    // Shepperd's method: branch on the largest diagonal combination for stability.
    let tr = m[0][0] + m[1][1] + m[2][2];
    let q = if tr > 0.0 {
        let s = (tr + 1.0).sqrt() * 2.0;
        [0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s]
    } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
        let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
        [(m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s]
    } else if m[1][1] > m[2][2] {
        let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
        [(m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s]
    } else {
        let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
        [(m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s]
    };
    rotation::normalize4(&q)
}

/// Everything the chains share, built once per search.
struct Context<'a> {
    model: &'a R3S2Density,
    scene: &'a R3S2Density,
    params: &'a PoseSearch,
    centroid: Vec3,
    scene_tree: KdTree,
    feature: PairFeature,
    pair_range: (f64, f64),
    pair_table: HashMap<(u32, u8, u8, u8), Vec<(u32, u32)>>,
}

impl<'a> Context<'a> {
    fn new(model: &'a R3S2Density, scene: &'a R3S2Density, params: &'a PoseSearch, diameter: f64) -> Self {
        let mp = model.positions();
        let mut centroid = [0.0; 3];
        for p in mp {
            centroid = rotation::add3(&centroid, p);
        }
        let centroid = rotation::scale3(&centroid, 1.0 / mp.len() as f64);
        let feature = PairFeature { d_step: 0.04 * diameter, c_step: 0.125 };
        let pair_range = (0.2 * diameter, 0.6 * diameter);
        let mut pair_table: HashMap<(u32, u8, u8, u8), Vec<(u32, u32)>> = HashMap::new();
        if params.proposals == Proposals::PointPairs {
            // A deterministic subset of at most 400 model particles keeps the table small.
            let stride = (mp.len() / 400).max(1);
            let sub: Vec<usize> = (0..mp.len()).step_by(stride).collect();
            let mo = model.orientations();
            for &i in &sub {
                for &j in &sub {
                    if i == j {
                        continue;
                    }
                    let d = rotation::norm3(&rotation::sub3(&mp[j], &mp[i]));
                    if d < pair_range.0 || d > pair_range.1 {
                        continue;
                    }
                    if let Some(k) = feature.key(&mp[i], &mo[i], &mp[j], &mo[j]) {
                        pair_table.entry(k).or_default().push((i as u32, j as u32));
                    }
                }
            }
        }
        Context {
            model,
            scene,
            params,
            centroid,
            scene_tree: KdTree::build(scene.positions()),
            feature,
            pair_range,
            pair_table,
        }
    }

    /// Reference proposal: random model particle onto random scene particle, random spin.
    fn single_point(&self, rng: &mut Rng) -> Pose {
        let (mp, mo) = (self.model.positions(), self.model.orientations());
        let (sp, so) = (self.scene.positions(), self.scene.orientations());
        let i = rng.below(mp.len());
        let j = rng.below(sp.len());
        // Axial normals: either sign of the scene normal, at random.
        let n = if rng.sign() < 0.0 { Direction::negate(&so[j]) } else { so[j] };
        Direction::align(&(mp[i], mo[i]), &(sp[j], n), rng)
    }

    /// Point-pair proposal; falls back to a single point when no pair matches.
    fn point_pair(&self, rng: &mut Rng, nbrs: &mut Vec<u32>) -> Pose {
        let (sp, so) = (self.scene.positions(), self.scene.orientations());
        for _attempt in 0..4 {
            let a = rng.below(sp.len());
            // A uniformly chosen scene point at a model-like distance from `a`.
            nbrs.clear();
            let (lo2, hi2) = (self.pair_range.0.powi(2), self.pair_range.1.powi(2));
            let order = self.scene_tree.order();
            self.scene_tree.for_each_leaf_near(&sp[a], hi2, |s, e| {
                for &i in &order[s..e] {
                    let d2 = (0..3).map(|k| (sp[i as usize][k] - sp[a][k]).powi(2)).sum::<f64>();
                    if d2 >= lo2 && d2 <= hi2 {
                        nbrs.push(i);
                    }
                }
            });
            if nbrs.is_empty() {
                continue;
            }
            let b = nbrs[rng.below(nbrs.len())] as usize;
            let Some(key) = self.feature.key(&sp[a], &so[a], &sp[b], &so[b]) else { continue };
            let Some(cands) = self.pair_table.get(&key) else { continue };
            let (i, j) = cands[rng.below(cands.len())];
            let (mp, mo) = (self.model.positions(), self.model.orientations());
            let (Some(fm), Some(fs)) = (pair_frame(&mp[i as usize], &mo[i as usize], &mp[j as usize]), pair_frame(&sp[a], &so[a], &sp[b]))
            else {
                continue;
            };
            // R = F_s F_mᵀ maps the model frame onto the scene frame.
            let mut r = [[0.0; 3]; 3];
            for (row, rrow) in r.iter_mut().enumerate() {
                for (col, v) in rrow.iter_mut().enumerate() {
                    *v = (0..3).map(|k| fs[row][k] * fm[col][k]).sum();
                }
            }
            let q = quat_from_rotation_matrix(&r);
            let t = rotation::sub3(&sp[a], &rotation::rotate(&q, &mp[i as usize]));
            return Pose { t, q };
        }
        self.single_point(rng)
    }

    /// Local proposal: Gaussian translation and vMF rotation about the model's current centre.
    fn local(&self, x: &Pose, sigma_t: f64, sigma_r: f64, rng: &mut Rng) -> Pose {
        let kappa = crate::manifold::Quaternion::kappa_from_angle(sigma_r);
        let dq = crate::manifold::Quaternion::sample_vmf(&[1.0, 0.0, 0.0, 0.0], kappa, rng);
        let q = rotation::normalize4(&rotation::qmul(&dq, &x.q));
        let c = x.apply(&self.centroid);
        let c2 = [c[0] + sigma_t * rng.normal(), c[1] + sigma_t * rng.normal(), c[2] + sigma_t * rng.normal()];
        Pose { t: rotation::sub3(&c2, &rotation::rotate(&q, &self.centroid)), q }
    }

    fn independent(&self, rng: &mut Rng, nbrs: &mut Vec<u32>) -> Pose {
        match self.params.proposals {
            Proposals::SinglePoint => self.single_point(rng),
            Proposals::PointPairs => self.point_pair(rng, nbrs),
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
        let mut nbrs = Vec::new();

        let mut x = self.independent(&mut rng, &mut nbrs);
        let mut head = partial_sum(self.model, self.scene, &x, &eval[..n1]);
        let mut s = (head + partial_sum(self.model, self.scene, &x, &eval[n1..])) / n as f64;
        let mut best = ChainResult { pose: x, score: s };
        let (t0, t1) = p.temperature;
        let ((pt0, pt1), (pr0, pr1)) = (p.local_position, p.local_orientation);
        for step in 0..p.steps {
            let f = step as f64 / p.steps as f64;
            let temp = if f < p.anneal_fraction && p.anneal_fraction > 0.0 { t0 * (t1 / t0).powf(f / p.anneal_fraction) } else { t1 };
            let y = if rng.uniform() < p.independent_fraction {
                self.independent(&mut rng, &mut nbrs)
            } else {
                self.local(&x, pt0 * (pt1 / pt0).powf(f), pr0 * (pr1 / pr0).powf(f), &mut rng)
            };
            // Stage 1 (screen): the first n₁ particles' mean, Metropolis on it.
            let (head_y, log_screen) = if n1 > 0 {
                let h = partial_sum(self.model, self.scene, &y, &eval[..n1]);
                let lr = (h.ln() - head.ln()) / temp;
                if h <= 0.0 || rng.uniform_open0().ln() > lr.min(0.0) {
                    continue;
                }
                (h, lr)
            } else {
                (0.0, 0.0)
            };
            // Stage 2: the full score, with the screen's ratio divided out (delayed acceptance).
            let sy = (head_y + partial_sum(self.model, self.scene, &y, &eval[n1..])) / n as f64;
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
            let y = self.local(&best.pose, pt1 * (0.2f64).powf(f), pr1 * (0.2f64).powf(f), &mut rng);
            let sy = score(self.model, self.scene, &y, eval);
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
pub fn estimate_pose(model: &R3S2Density, scene: &R3S2Density, params: &PoseSearch) -> crate::Result<PoseEstimate> {
    params.validate()?;
    let diam = diameter(model);
    if !(diam > 0.0) {
        return Err(crate::invalid!("the model's particles all lie at one point: its pose is undefined"));
    }
    let ctx = Context::new(model, scene, params, diam);
    let all: Vec<u32> = (0..model.len() as u32).collect();
    let mut chains: Vec<ChainResult> = parallel::install(|| {
        (0..params.chains)
            .into_par_iter()
            .map(|c| {
                let r = ctx.run_chain(c);
                ChainResult { pose: r.pose, score: score(model, scene, &r.pose, &all) }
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

    #[test]
    fn shepperd_round_trip() {
        let q = rotation::normalize4(&[0.1, -0.7, 0.3, 0.6]);
        let back = quat_from_rotation_matrix(&rotation::to_matrix(&q));
        assert!(rotation::rotation_distance(&q, &back) < 1e-9);
    }

    #[test]
    fn pair_frames_align_a_moved_pair() {
        let x = Pose { t: [0.1, 0.2, -0.3], q: rotation::normalize4(&[0.3, 0.5, -0.2, 0.8]) };
        let (p1, n1, p2) = ([0.0, 0.0, 0.0], rotation::normalize3(&[0.2, 0.3, 0.9]), [0.05, 0.01, 0.02]);
        let fm = pair_frame(&p1, &n1, &p2).unwrap();
        let fs = pair_frame(&x.apply(&p1), &rotation::rotate(&x.q, &n1), &x.apply(&p2)).unwrap();
        let mut r = [[0.0; 3]; 3];
        for row in 0..3 {
            for col in 0..3 {
                r[row][col] = (0..3).map(|k| fs[row][k] * fm[col][k]).sum();
            }
        }
        assert!(rotation::rotation_distance(&quat_from_rotation_matrix(&r), &x.q) < 1e-9);
    }

    /// A sphere-with-a-bump model found in a scene made of the moved model plus clutter.
    #[test]
    fn recovers_a_known_pose() {
        let mut rng = Rng::stream(1, 0);
        let mut rows = Vec::new();
        for _ in 0..600 {
            // An elongated, asymmetric blob: ellipsoid surface with axes 6, 3, 2 cm.
            let v = rotation::normalize3(&[rng.normal(), rng.normal(), rng.normal()]);
            let p = [0.06 * v[0], 0.03 * v[1], 0.02 * v[2] + if v[0] > 0.5 { 0.02 } else { 0.0 }];
            let n = rotation::normalize3(&[v[0] / 0.06, v[1] / 0.03, v[2] / 0.02]);
            rows.extend(p);
            rows.extend(n);
        }
        let k = Kernel::<Direction>::new(KernelKind::Gaussian, 0.004, 0.3, 4.0).unwrap();
        let model = R3S2Density::from_rows(&rows, None, k).unwrap();
        let truth = Pose { t: [0.3, -0.1, 0.05], q: rotation::normalize4(&[0.8, 0.2, -0.4, 0.3]) };
        let moved = model.transformed(&truth);
        let mut srows = moved.rows();
        for _ in 0..600 {
            srows.extend([0.3 + 0.3 * (rng.uniform() - 0.5), -0.1 + 0.3 * (rng.uniform() - 0.5), 0.0]);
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
