//! What every stage of one search shares: the scoring, the scene's kd-tree, the model's
//! point-pair table, the hypothesis pool and the scene segments of the verification.

use super::scoring::{score, Scoring};
use super::{free_space, PoseSearch, Proposals};
use crate::density::R3S2Density;
use crate::kdtree::KdTree;
use crate::ppf::{PpfModel, PpfParams};
use crate::rotation::{self, Pose, Vec3};
use crate::verify::{SceneSegments, VerifyParams, VerifyScratch};

/// Per-chain scratch buffers of the point-pair proposals.
#[derive(Default)]
pub(super) struct Scratch {
    pub(super) near: Vec<u32>,
    pub(super) picked: Vec<u32>,
    pub(super) partners: Vec<(Vec3, Vec3)>,
    pub(super) votes: Vec<u16>,
}

/// Everything the chains share, built once per search.
pub(super) struct Context<'a> {
    pub(super) model: &'a R3S2Density,
    pub(super) scene: &'a R3S2Density,
    pub(super) params: &'a PoseSearch,
    /// How poses are scored against the scene.
    pub(super) scoring: Scoring,
    pub(super) centroid: Vec3,
    pub(super) scene_tree: KdTree,
    /// The model's point-pair table (shared with later searches of the same model).
    pub(super) ppf: Option<std::sync::Arc<PpfModel>>,
    /// Verified point-pair hypotheses, best first (empty: none made).
    pub(super) pool: Vec<Pose>,
    /// Smooth scene segments of the verification (`None`: the search does not verify).
    pub(super) segments: Option<SceneSegments>,
}

impl<'a> Context<'a> {
    pub(super) fn new(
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
            // Deterministic subsets keep the table small: evenly spread references, ≤ 200
            // partners.
            let refs: Vec<usize> = (0..mp.len())
                .step_by((mp.len() / params.model_references).max(1))
                .collect();
            let partners: Vec<usize> = (0..mp.len()).step_by((mp.len() / 200).max(1)).collect();
            super::table_cache::TABLES.get(
                mp,
                model.orientations(),
                &refs,
                &partners,
                PpfParams {
                    canonical_partner_sign: params.canonical_partner_sign,
                    ..PpfParams::for_diameter(diameter)
                },
            )
        });
        // Small leaves: the tree serves nearest-neighbour queries within 1–2.5 σ_t (ICP and
        // verification), besides the partners of the votes.
        let scene_tree = KdTree::with_leaf_size(scene.positions(), crate::kdtree::NEAR_LEAF_SIZE);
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
    pub(super) fn rank(&self, pose: &Pose, idx: &[u32], counts: &mut VerifyScratch) -> f64 {
        match &self.segments {
            Some(segs) => segs.score(self.model, pose, idx, counts),
            None => score(self.model, self.scene, pose, idx, &self.scoring),
        }
    }
}
