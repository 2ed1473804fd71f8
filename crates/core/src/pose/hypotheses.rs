//! Pose hypotheses by point-pair votes ([`crate::ppf`]), ranked into the pool the chains start
//! from and draw their independent proposals from.

use super::context::{Context, Scratch};
use super::{check_models, diameter, PoseSearch};
use crate::correlation::Alignment;
use crate::density::R3S2Density;
use crate::manifold::{Direction, Orientation};
use crate::parallel;
use crate::rng::Rng;
use crate::rotation::Pose;
use crate::verify::VerifyScratch;
use rayon::prelude::*;

/// Hypotheses kept from each reference point's vote: clutter partners add spurious votes, so the
/// right cell is often second or third.
pub(super) const VOTES_PER_ANCHOR: usize = 3;

/// Without verification, the model particles ranking the point-pair hypotheses by pose score
/// before the pool is chosen (fewer rank the true pose below clutter-fitting ones too often).
const POOL_SCREEN_POINTS: usize = 120;
/// Fewest scene particles in object-sized segments for anchors to be restricted to them.
const MIN_ELIGIBLE_ANCHORS: usize = 200;

impl Context<'_> {
    /// Reference proposal: random model particle onto random scene particle, random spin.
    pub(super) fn single_point(&self, rng: &mut Rng) -> Pose {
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
        crate::ppf::pick_partners(
            &scratch.near,
            self.params.partners,
            rng,
            &mut scratch.picked,
        );
        scratch.partners.clear();
        scratch.partners.extend(
            scratch
                .picked
                .iter()
                .map(|&i| (sp[i as usize], so[i as usize])),
        );
        let mut v = ppf.vote(&sp[a], &so[a], &scratch.partners, top, &mut scratch.votes);
        v.retain(|&(_, c)| c >= 3);
        v
    }

    /// Point-pair proposal: a hypothesis of the pool, or a fresh vote from a random scene point;
    /// a single-point proposal when neither exists.
    pub(super) fn point_pair(&self, rng: &mut Rng, scratch: &mut Scratch) -> Pose {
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
    /// the pool size on `model_points` particles, keep the `pool_size` best. Returns the wall
    /// seconds of the voting and of the ranking.
    pub(super) fn build_pool(&mut self) -> (f64, f64) {
        let p = self.params;
        if self.ppf.is_none() || p.anchors == 0 || p.pool_size == 0 {
            return (0.0, 0.0);
        }
        let t0 = std::time::Instant::now();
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
            // The coverage estimate of a segment needs a few particles on it.
            (p.rank_points, p.fine_rank_points)
        } else {
            (POOL_SCREEN_POINTS, p.model_points)
        };
        let screen: Vec<u32> = (0..m)
            .step_by(((m as usize) / n_screen.max(1)).max(1))
            .collect();
        let this = &*self;
        let votes: Vec<(usize, Pose)> = parallel::install(|| {
            anchors
                .par_iter()
                .with_min_len(16)
                .map_init(Scratch::default, |scratch, &a| {
                    let mut rng = Rng::stream(p.seed ^ 0xA11C_E5ED_5EED_0001, a as u64);
                    this.vote_at(a, VOTES_PER_ANCHOR, &mut rng, scratch)
                        .into_iter()
                        .map(|(pose, _)| (a, pose))
                        .collect::<Vec<_>>()
                })
                .flatten()
                .collect()
        });
        let voting = t0.elapsed().as_secs_f64();
        let mut hyps: Vec<(f64, usize, Pose)> = parallel::install(|| {
            votes
                .par_iter()
                .with_min_len(16)
                .map_init(VerifyScratch::default, |counts, &(a, pose)| {
                    (this.rank(&pose, &screen, counts), a, pose)
                })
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
        (voting, t0.elapsed().as_secs_f64() - voting)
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
