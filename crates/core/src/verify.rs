//! Pose-hypothesis verification by *segment coverage*: how much of the scene a posed model
//! explains, counting a smooth scene surface only in the proportion the model covers it.
//!
//! The scene is cut once into smooth surface segments (region growing: particles closer than
//! `r_s` whose axial normals differ by less than `θ_s` share a segment). A moved model particle
//! `x ∘ y` is *explained* by segment `s` when its nearest scene particle lies within `r_e`, belongs
//! to `s`, and their axial normals differ by less than `θ_e`. With `e_s` the explained particles of
//! a set of `n` model particles that land on `s`, `u_s` the distinct scene particles of `s` they
//! land on, and `f = n / |model|` the fraction of the model they are, the verification score is
//!
//! ```text
//! V(x) = (1/n) Σ_s e_s · min(1, u_s / (f |s|))
//! ```
//!
//! `u_s / |s|` is the fraction of `s` the model covers (exactly, with every model particle, when
//! the model is at least as dense as the scene; a subset of model particles on the scene's voxel
//! grid lands on distinct scene particles, hence the division by `f`). A model that explains
//! whole segments (its own visible surface, cut by occluders into pieces) scores the fraction
//! of its particles it supports, like the robust pose score; a model laid
//! on part of a large clutter surface — what overlap scores prefer under heavy occlusion — is
//! discounted by the small fraction of that surface it covers. This is the *clutter* term of
//! hypothesis verification (Aldoma et al., ECCV 2012: penalise unexplained scene points on the
//! surfaces a hypothesis touches) in a form that a subset of model particles estimates without
//! bias in `f`, so a cheap screen can rank thousands of point-pair hypotheses.
//!
//! When model and scene both carry colours ([`crate::appearance`]), a particle is explained
//! only if its colour pair is also within `1.5 σ_c` of the scene particle's (the appearance
//! factor above `e^{−1.1}`), as the pose score counts colour.

mod reach;

use crate::appearance::{self, ColourPair};
use crate::density::R3S2Density;
use crate::kdtree::KdTree;
use crate::rotation::{self, Pose, Vec3};
use nalgebra::Vector3;
use reach::ReachGrid;

/// Radii and angles of the verification, in metres and radians.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VerifyParams {
    /// Segmentation: neighbour radius `r_s` and largest normal angle `θ_s`.
    pub segment_radius: f64,
    pub segment_angle: f64,
    /// Explanation: largest distance `r_e` to the nearest scene particle and normal angle `θ_e`.
    pub explain_radius: f64,
    pub explain_angle: f64,
}

impl VerifyParams {
    /// Defaults for scene bandwidths `σ_t` (m) and `σ_r` (rad): segments grow over 1.5 σ_t with
    /// normals within 10° (a voxel-grid surface is 1 σ_t between neighbours; at 20° the PCA
    /// normals of a noisy Kinect frame turn smoothly enough across a box's crease to merge a
    /// carton with the table it stands on — PCL's milk scene); particles are explained within
    /// 1.5 σ_t and 1.5 σ_r (the kernel's support at ≈ e^{−1.1}).
    pub fn for_bandwidths(sigma_t: f64, sigma_r: f64) -> VerifyParams {
        VerifyParams {
            segment_radius: 1.5 * sigma_t,
            segment_angle: 10f64.to_radians(),
            explain_radius: 1.5 * sigma_t,
            explain_angle: 1.5 * sigma_r,
        }
    }

    fn validate(&self) -> crate::Result<()> {
        for (name, v) in [
            ("segment_radius", self.segment_radius),
            ("segment_angle", self.segment_angle),
            ("explain_radius", self.explain_radius),
            ("explain_angle", self.explain_angle),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(crate::invalid!("{name} must be a positive number, got {v}"));
            }
        }
        Ok(())
    }
}

/// The scene's smooth segments and a nearest-particle index, built once per scene.
#[derive(Debug, Clone)]
pub struct SceneSegments {
    params: VerifyParams,
    tree: KdTree,
    /// Scene positions and normals in tree order (contiguous leaves), and their segment.
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    segment: Vec<u32>,
    /// Particles per segment.
    sizes: Vec<u32>,
    /// Where a scene particle may lie within the explanation radius (most moved particles of a
    /// wrong pose do not: they skip the kd-tree).
    reach: ReachGrid,
    explain_cos: f64,
    /// Scene colours in tree order and the largest squared colour distance explained
    /// (`(1.5 σ_c)²`), when the scene has colours.
    colours: Option<(Vec<ColourPair>, f64)>,
}

/// Union–find root with path halving.
fn root(parent: &mut [u32], mut i: u32) -> u32 {
    while parent[i as usize] != i {
        let g = parent[parent[i as usize] as usize];
        parent[i as usize] = g;
        i = g;
    }
    i
}

impl SceneSegments {
    /// Segment `scene` (region growing over the kd-tree, deterministic).
    pub fn build(scene: &R3S2Density, params: VerifyParams) -> crate::Result<SceneSegments> {
        SceneSegments::with_tree(
            scene,
            KdTree::with_leaf_size(scene.positions(), crate::kdtree::NEAR_LEAF_SIZE),
            params,
        )
    }

    /// The same with a kd-tree already built on the scene's positions (a search has one).
    pub fn with_tree(
        scene: &R3S2Density,
        tree: KdTree,
        params: VerifyParams,
    ) -> crate::Result<SceneSegments> {
        params.validate()?;
        if tree.order().len() != scene.len() {
            return Err(crate::invalid!(
                "the kd-tree holds {} points, the scene {} particles",
                tree.order().len(),
                scene.len()
            ));
        }
        let order = tree.order();
        let positions: Vec<Vec3> = order
            .iter()
            .map(|&i| scene.positions()[i as usize])
            .collect();
        let normals: Vec<Vec3> = order
            .iter()
            .map(|&i| scene.orientations()[i as usize])
            .collect();
        let n = positions.len();
        let (r2, cos_s) = (
            params.segment_radius * params.segment_radius,
            params.segment_angle.cos(),
        );
        let mut parent: Vec<u32> = (0..n as u32).collect();
        for i in 0..n {
            let (p, a) = (positions[i], normals[i]);
            tree.for_each_leaf_near(&p, r2, |start, end| {
                for j in start.max(i + 1)..end {
                    let q = &positions[j];
                    let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                    if d2 <= r2 && rotation::dot3(&a, &normals[j]).abs() >= cos_s {
                        let (ri, rj) = (root(&mut parent, i as u32), root(&mut parent, j as u32));
                        if ri != rj {
                            // The smaller index becomes the root: labels independent of visit order.
                            parent[ri.max(rj) as usize] = ri.min(rj);
                        }
                    }
                }
            });
        }
        let mut label = vec![u32::MAX; n];
        let mut sizes = Vec::new();
        let mut segment = vec![0u32; n];
        for i in 0..n {
            let r = root(&mut parent, i as u32) as usize;
            if label[r] == u32::MAX {
                label[r] = sizes.len() as u32;
                sizes.push(0);
            }
            segment[i] = label[r];
            sizes[label[r] as usize] += 1;
        }
        let colours = scene.appearance().map(|a| {
            let c: Vec<ColourPair> = order.iter().map(|&i| *a.colour(i as usize)).collect();
            (c, (1.5 * a.sigma_c()).powi(2))
        });
        Ok(SceneSegments {
            reach: ReachGrid::new(&positions, params.explain_radius),
            colours,
            params,
            tree,
            positions,
            normals,
            segment,
            sizes,
            explain_cos: params.explain_angle.cos(),
        })
    }

    pub fn params(&self) -> &VerifyParams {
        &self.params
    }

    /// Number of segments.
    pub fn len(&self) -> usize {
        self.sizes.len()
    }

    pub fn is_empty(&self) -> bool {
        self.sizes.is_empty()
    }

    /// Segment of each scene particle, in the scene's own particle order.
    pub fn labels(&self) -> Vec<u32> {
        let mut out = vec![0; self.segment.len()];
        for (k, &i) in self.tree.order().iter().enumerate() {
            out[i as usize] = self.segment[k];
        }
        out
    }

    /// Size of each scene particle's segment, in the scene's own particle order.
    pub fn particle_segment_sizes(&self) -> Vec<u32> {
        let mut out = vec![0; self.segment.len()];
        for (k, &i) in self.tree.order().iter().enumerate() {
            out[i as usize] = self.sizes[self.segment[k] as usize];
        }
        out
    }

    /// The segment explaining a scene-frame particle `(p, n)` of colour `c`, if any: its nearest
    /// scene particle within `r_e`, when their normals agree within `θ_e` (and their colours
    /// within `1.5 σ_c`, when both have one).
    /// `n` computes the particle's normal, needed only when a scene particle is near.
    #[inline]
    fn explaining_segment(
        &self,
        p: &Vec3,
        n: impl FnOnce() -> Vec3,
        c: Option<&ColourPair>,
    ) -> Option<(u32, usize)> {
        if !self.reach.may_reach(p) {
            return None;
        }
        let r = self.params.explain_radius;
        let pos = &self.positions;
        let (j, _) = self.tree.nearest_within(p, r * r, |k| {
            let q = &pos[k];
            (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)
        })?;
        let colour_ok = || match (c, &self.colours) {
            (Some(c), Some((sc, max_d2))) => appearance::distance2(c, &sc[j]) <= *max_d2,
            _ => true,
        };
        (rotation::dot3(&n(), &self.normals[j]).abs() >= self.explain_cos && colour_ok())
            .then(|| (self.segment[j], j))
    }

    /// `V(x)` over the model particles `idx` (see the module docs); `scratch` is reusable
    /// working memory (one per thread).
    pub fn score(
        &self,
        model: &R3S2Density,
        x: &Pose,
        idx: &[u32],
        scratch: &mut VerifyScratch,
    ) -> f64 {
        if idx.is_empty() {
            return 0.0;
        }
        let n_scene = self.positions.len();
        let VerifyScratch {
            explained: counts,
            distinct,
            stamp,
            generation,
        } = scratch;
        counts.clear();
        counts.resize(self.sizes.len(), 0);
        distinct.clear();
        distinct.resize(self.sizes.len(), 0);
        if stamp.len() != n_scene || *generation == u32::MAX {
            stamp.clear();
            stamp.resize(n_scene, 0);
            *generation = 0;
        }
        *generation += 1;
        let g = *generation;
        let (mp, mo) = (model.positions(), model.orientations());
        let colours = model.appearance().filter(|_| self.colours.is_some());
        let mut touched: Vec<u32> = Vec::new();
        // One rotation matrix per pose: 9 multiplications a vector instead of the quaternion's 18.
        let r = rotation::matrix(&x.q);
        let t = Vector3::new(x.t[0], x.t[1], x.t[2]);
        let turn = |v: &Vec3| r * Vector3::new(v[0], v[1], v[2]);
        for &i in idx {
            let p = turn(&mp[i as usize]) + t;
            let n = || {
                let n = turn(&mo[i as usize]);
                [n.x, n.y, n.z]
            };
            let c = colours.map(|a| a.colour(i as usize));
            if let Some((s, j)) = self.explaining_segment(&[p.x, p.y, p.z], n, c) {
                let s = s as usize;
                if counts[s] == 0 {
                    touched.push(s as u32);
                }
                counts[s] += 1;
                if stamp[j] != g {
                    stamp[j] = g;
                    distinct[s] += 1;
                }
            }
        }
        let f = idx.len() as f64 / model.len() as f64;
        let mut sum = 0.0;
        for &s in &touched {
            let s = s as usize;
            let coverage = distinct[s] as f64 / (f * self.sizes[s] as f64);
            sum += counts[s] as f64 * coverage.min(1.0);
        }
        sum / idx.len() as f64
    }
}

/// Working memory of [`SceneSegments::score`]: counts per segment and a stamp per scene
/// particle (so distinct particles are counted without clearing a table per call).
#[derive(Debug, Default, Clone)]
pub struct VerifyScratch {
    explained: Vec<u32>,
    distinct: Vec<u32>,
    stamp: Vec<u32>,
    generation: u32,
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernel::{Kernel, KernelKind};

    /// A square grid patch of `k × k` particles, spacing `h`, at height `z`, normal +z.
    fn patch(x0: f64, k: usize, h: f64, z: f64, rows: &mut Vec<f64>) {
        for a in 0..k {
            for b in 0..k {
                rows.extend([x0 + a as f64 * h, b as f64 * h, z, 0.0, 0.0, 1.0]);
            }
        }
    }

    fn density(rows: &[f64], h: f64) -> R3S2Density {
        let k = Kernel::new(KernelKind::Gaussian, h, 0.3, 4.0).unwrap();
        R3S2Density::from_rows(rows, None, k).unwrap()
    }

    #[test]
    fn separate_surfaces_are_separate_segments() {
        let h = 0.005;
        let mut rows = Vec::new();
        patch(0.0, 10, h, 0.0, &mut rows);
        patch(0.2, 10, h, 0.0, &mut rows); // far away
                                           // A patch touching the first one at a right angle: a crease.
        for a in 0..10 {
            for b in 0..10 {
                rows.extend([-h, b as f64 * h, (a + 1) as f64 * h, 1.0, 0.0, 0.0]);
            }
        }
        let scene = density(&rows, h);
        let segs = SceneSegments::build(&scene, VerifyParams::for_bandwidths(h, 0.3)).unwrap();
        assert_eq!(segs.len(), 3);
        let labels = segs.labels();
        assert!(labels[..100].iter().all(|&l| l == labels[0]));
        assert!(labels[100..200].iter().all(|&l| l == labels[100]));
        assert_ne!(labels[0], labels[100]);
        assert_ne!(labels[0], labels[200]);
    }

    #[test]
    fn covering_a_whole_segment_beats_covering_part_of_a_large_one() {
        let h = 0.005;
        // Scene: a small 6 × 6 patch (the object) and a large 30 × 30 one (clutter).
        let mut rows = Vec::new();
        patch(0.0, 6, h, 0.0, &mut rows);
        patch(0.1, 30, h, 0.0, &mut rows);
        let scene = density(&rows, h);
        let segs = SceneSegments::build(&scene, VerifyParams::for_bandwidths(h, 0.3)).unwrap();
        // Model: a 6 × 6 patch at the origin.
        let mut mrows = Vec::new();
        patch(0.0, 6, h, 0.0, &mut mrows);
        let model = density(&mrows, h);
        let all: Vec<u32> = (0..model.len() as u32).collect();
        let mut scratch = VerifyScratch::default();
        let on_object = segs.score(&model, &Pose::IDENTITY, &all, &mut scratch);
        let on_clutter = Pose {
            t: [0.15, 0.05, 0.0],
            q: [1.0, 0.0, 0.0, 0.0],
        };
        let on_clutter = segs.score(&model, &on_clutter, &all, &mut scratch);
        // Whole segment: every particle explained, coverage 1. Clutter: coverage 36/900.
        assert!((on_object - 1.0).abs() < 1e-12, "{on_object}");
        assert!((on_clutter - 36.0 / 900.0).abs() < 1e-12, "{on_clutter}");
        // Half the model particles estimate the same coverage.
        let half: Vec<u32> = (0..model.len() as u32).step_by(2).collect();
        let est = segs.score(&model, &Pose::IDENTITY, &half, &mut scratch);
        assert!((est - 1.0).abs() < 1e-12, "{est}");
    }

    #[test]
    fn colours_must_agree_when_both_sides_have_them() {
        let h = 0.005;
        let mut rows = Vec::new();
        patch(0.0, 6, h, 0.0, &mut rows);
        let colour = |c: [f64; 3], n: usize| {
            crate::Appearance::new(vec![[c[0], c[1], c[2], c[0], c[1], c[2]]; n], 0.1).unwrap()
        };
        let red = density(&rows, h)
            .with_appearance(Some(colour([1.0, 0.0, 0.0], 36)))
            .unwrap();
        let blue = density(&rows, h)
            .with_appearance(Some(colour([0.0, 0.0, 1.0], 36)))
            .unwrap();
        let all: Vec<u32> = (0..36).collect();
        let mut scratch = VerifyScratch::default();
        let params = VerifyParams::for_bandwidths(h, 0.3);
        let on_red = SceneSegments::build(&red, params).unwrap();
        let on_blue = SceneSegments::build(&blue, params).unwrap();
        assert_eq!(on_red.score(&red, &Pose::IDENTITY, &all, &mut scratch), 1.0);
        assert_eq!(
            on_blue.score(&red, &Pose::IDENTITY, &all, &mut scratch),
            0.0
        );
        // A colour-blind model is explained by geometry alone.
        let plain = density(&rows, h);
        assert_eq!(
            on_blue.score(&plain, &Pose::IDENTITY, &all, &mut scratch),
            1.0
        );
    }
}
