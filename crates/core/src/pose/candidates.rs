//! The last stage of a search: polish the candidates by point-to-plane ICP ([`crate::icp`]) and
//! order them — by segment-coverage verification `V` when the search verifies (the chains' bests
//! and the best pool hypotheses), else by the pose score (the best chain alone is polished).

use super::context::Context;
use super::ChainResult;
use crate::parallel;
use crate::rotation::{self, Pose, Vec3};
use crate::verify::{SceneSegments, VerifyScratch};
use rayon::prelude::*;

/// Model particles ICP pairs with the scene (evenly spread).
const ICP_POINTS: usize = 500;

/// Candidates whose particles all lie within this many position bandwidths of another's after
/// the wide ICP pass are polished once (a quarter voxel: far inside the narrow passes' basin).
const SAME_POSE_BANDWIDTHS: f64 = 0.25;

impl Context<'_> {
    /// `pose` with its pose score on the model particles `all`.
    pub(super) fn rescore(&self, pose: Pose, all: &[u32]) -> ChainResult {
        ChainResult {
            pose,
            score: super::score(self.model, self.scene, &pose, all, &self.scoring),
            verification: None,
        }
    }

    /// The final candidates, best first, from the chains' results `chains` (best first by pose
    /// score), with `all` every model particle's index.
    pub(super) fn polish_and_order(
        &self,
        chains: Vec<ChainResult>,
        all: &[u32],
    ) -> Vec<ChainResult> {
        let mp = self.model.positions();
        let icp_points: Vec<Vec3> = mp
            .iter()
            .step_by((mp.len() / ICP_POINTS).max(1))
            .copied()
            .collect();
        match &self.segments {
            Some(segs) => self.verify_candidates(segs, &chains, &icp_points, all),
            None => self.polish_best(chains, &icp_points, all),
        }
    }

    /// Point-to-plane ICP of `pose` on `points`, pairs within `radius` metres.
    fn icp(&self, points: &[Vec3], pose: Pose, radius: f64, iterations: usize) -> Pose {
        crate::icp::point_to_plane(
            points,
            self.scene.positions(),
            self.scene.orientations(),
            &self.scene_tree,
            pose,
            radius,
            iterations,
        )
    }

    /// Verification: the chains' bests and the best hypotheses (a chain's objective may lead it
    /// off the true pose onto clutter), each ICP-polished, ordered by `V` on every particle.
    ///
    /// Candidates that the wide ICP pass brings to the same pose (every model particle within
    /// [`SAME_POSE_BANDWIDTHS`] σ_t of where the other puts it) would end the narrow passes at
    /// the same pose too: chains mostly converge to the same mode, so the narrow passes and the
    /// final scores run once per distinct pose, and a repeat takes the result of the first of
    /// its kind (the output keeps one row per candidate).
    fn verify_candidates(
        &self,
        segs: &SceneSegments,
        chains: &[ChainResult],
        icp_points: &[Vec3],
        all: &[u32],
    ) -> Vec<ChainResult> {
        let iterations = self.params.icp_iterations;
        let mut candidates: Vec<Pose> = chains.iter().map(|r| r.pose).collect();
        candidates.extend(
            self.pool
                .iter()
                .take(self.params.verified_hypotheses)
                .copied(),
        );
        let st = self.scene.kernel().sigma_t;
        // Wide pass: pairs within 2.5 σ_t converge from afar (kept if V rises).
        let coarse: Vec<(Pose, f64)> = parallel::install(|| {
            candidates
                .par_iter()
                .map_init(VerifyScratch::default, |counts, &pose| {
                    let v = segs.score(self.model, &pose, all, counts);
                    if iterations == 0 {
                        return (pose, v);
                    }
                    let wide = self.icp(icp_points, pose, 2.5 * st, iterations);
                    let vw = segs.score(self.model, &wide, all, counts);
                    if vw >= v {
                        (wide, vw)
                    } else {
                        (pose, v)
                    }
                })
                .collect()
        });
        let radius = self.model_radius();
        // The first candidate of each distinct pose, and each candidate's kind (its index there).
        let mut distinct: Vec<usize> = Vec::with_capacity(coarse.len());
        let mut kind: Vec<usize> = Vec::with_capacity(coarse.len());
        for (k, (pose, _)) in coarse.iter().enumerate() {
            let tolerance = SAME_POSE_BANDWIDTHS * st;
            match distinct
                .iter()
                .position(|&i| self.same_pose(&coarse[i].0, pose, radius, tolerance))
            {
                Some(j) => kind.push(j),
                None => {
                    kind.push(distinct.len());
                    distinct.push(k);
                }
            }
        }
        let polished: Vec<ChainResult> = parallel::install(|| {
            distinct
                .par_iter()
                .map_init(VerifyScratch::default, |counts, &k| {
                    let (mut best, mut v) = coarse[k];
                    if iterations > 0 {
                        // ... but clutter and the occluder within the wide pairs pull the pose
                        // by millimetres: pairs within 1.5 then 1 σ_t remove that bias (median
                        // ADD on the benchmark 2.3 → 1.5 mm), kept unless V drops by more than
                        // 2 %.
                        let fine = self.icp(
                            icp_points,
                            self.icp(icp_points, best, 1.5 * st, iterations / 2),
                            st,
                            2 * iterations,
                        );
                        let vf = segs.score(self.model, &fine, all, counts);
                        if vf >= 0.98 * v {
                            (best, v) = (fine, vf);
                        }
                    }
                    ChainResult {
                        verification: Some(v),
                        ..self.rescore(best, all)
                    }
                })
                .collect()
        });
        let mut verified: Vec<(usize, ChainResult)> =
            kind.iter().map(|&j| polished[j]).enumerate().collect();
        verified.sort_by(|a, b| {
            let (va, vb) = (
                a.1.verification.unwrap_or(0.0),
                b.1.verification.unwrap_or(0.0),
            );
            vb.total_cmp(&va).then(a.0.cmp(&b.0))
        });
        verified.into_iter().map(|(_, r)| r).collect()
    }

    /// Largest distance of a model particle from the model's centroid (m).
    fn model_radius(&self) -> f64 {
        self.model
            .positions()
            .iter()
            .map(|p| rotation::norm3(&rotation::sub3(p, &self.centroid)))
            .fold(0.0, f64::max)
    }

    /// Whether `a` and `b` put every model particle within `tolerance` metres of each other:
    /// a particle at distance ≤ `radius` from the centroid `c` moves between them by at most
    /// `|a(c) − b(c)| + θ · radius`, `θ` the angle between their rotations.
    fn same_pose(&self, a: &Pose, b: &Pose, radius: f64, tolerance: f64) -> bool {
        let shift = rotation::norm3(&rotation::sub3(
            &a.apply(&self.centroid),
            &b.apply(&self.centroid),
        ));
        shift + rotation::rotation_distance(&a.q, &b.q) * radius <= tolerance
    }

    /// Without verification: ICP polish of the best pose, kept unless it lowers the score by more
    /// than 2 % (the saturated score hardly sees sub-bandwidth gains; geometry does).
    fn polish_best(
        &self,
        mut chains: Vec<ChainResult>,
        icp_points: &[Vec3],
        all: &[u32],
    ) -> Vec<ChainResult> {
        let iterations = self.params.icp_iterations;
        if iterations > 0 {
            let best = chains[0];
            let st = self.scene.kernel().sigma_t;
            let r = self.rescore(self.icp(icp_points, best.pose, 2.5 * st, iterations), all);
            if r.score >= 0.98 * best.score {
                chains[0] = r;
            }
        }
        chains
    }
}
