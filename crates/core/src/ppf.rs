//! Point-pair-feature voting (Drost et al. 2010) as a hypothesis generator for pose search.
//!
//! For two oriented points `(p₁, n₁)`, `(p₂, n₂)` with `d = p₂ − p₁`, the feature is
//! `F = (‖d‖, ∠(n₁, d), ∠(n₂, d), ∠(n₁, n₂))`, quantised. A model pair and a scene pair of equal
//! feature fix the pose up to nothing: move `p₁` to the origin with `n₁` along +x (transform `T`),
//! and the partner then lies at an angle `α = atan2(z, y)` about x; the pose is
//! `T_s⁻¹ R_x(α_s − α_m) T_m`. For one scene reference point, every partner votes for
//! (model reference, angle); the winner is the hypothesis.
//!
//! Normals of R³×S² densities are axial: the model table holds both signs of the reference and
//! of the partner normal, so a scene pair matches whatever signs its normals carry.

use crate::rng::Rng;
use crate::rotation::{self, Pose, Vec3};
use std::collections::HashMap;
use std::f64::consts::PI;

const X_AXIS: Vec3 = [1.0, 0.0, 0.0];

/// Quantisation and range of the features.
#[derive(Debug, Clone, Copy)]
pub struct PpfParams {
    /// Distance step (m) and angle step (rad) of the feature quantisation.
    pub distance_step: f64,
    pub angle_step: f64,
    /// Partner distances considered (m).
    pub min_distance: f64,
    pub max_distance: f64,
    /// Bins of the voting angle over [0, 2π).
    pub angle_bins: usize,
}

impl PpfParams {
    /// Defaults for an object of diameter `diameter` (m): distance step 5 % of it, angle step
    /// 15°, partners between 10 % and 35 % of the diameter (close partners lie on the same object more often), 30 voting bins (12°).
    pub fn for_diameter(diameter: f64) -> PpfParams {
        PpfParams {
            distance_step: 0.05 * diameter,
            angle_step: 15f64.to_radians(),
            min_distance: 0.1 * diameter,
            max_distance: 0.35 * diameter,
            angle_bins: 30,
        }
    }
}

type Key = (u16, u8, u8, u8);

/// The model's hash table of point-pair features.
#[derive(Debug, Clone)]
pub struct PpfModel {
    params: PpfParams,
    /// Reference variants: (position, normal) — every reference point twice, with ±n.
    refs: Vec<(Vec3, Vec3)>,
    table: HashMap<Key, Vec<(u32, f32)>>,
}

#[inline]
fn angle(a: &Vec3, b: &Vec3) -> f64 {
    let c = rotation::dot3(a, b) / (rotation::norm3(a) * rotation::norm3(b));
    c.clamp(-1.0, 1.0).acos()
}

/// The canonical transform of a reference point: `p ↦ R (p − p₁)` with `R n₁ = +x`.
#[inline]
fn canonical(p1: &Vec3, n1: &Vec3) -> Pose {
    let q = rotation::rotation_between(n1, &X_AXIS);
    Pose {
        t: rotation::scale3(&rotation::rotate(&q, p1), -1.0),
        q,
    }
}

/// Angle of a canonical-frame point about the x axis.
#[inline]
fn alpha(local: &Vec3) -> f64 {
    local[2].atan2(local[1])
}

impl PpfParams {
    #[inline]
    fn key(&self, p1: &Vec3, n1: &Vec3, p2: &Vec3, n2: &Vec3) -> Option<Key> {
        let d = rotation::sub3(p2, p1);
        let len = rotation::norm3(&d);
        if len < self.min_distance || len > self.max_distance {
            return None;
        }
        let q = |a: f64| (a / self.angle_step) as u8;
        Some((
            (len / self.distance_step) as u16,
            q(angle(n1, &d)),
            q(angle(n2, &d)),
            q(angle(n1, n2)),
        ))
    }
}

impl PpfModel {
    /// Table over `refs` reference points and `partners` partner points (indices into
    /// `positions`/`normals`).
    pub fn build(
        positions: &[Vec3],
        normals: &[Vec3],
        refs: &[usize],
        partners: &[usize],
        params: PpfParams,
    ) -> PpfModel {
        let mut table: HashMap<Key, Vec<(u32, f32)>> = HashMap::new();
        let mut variants = Vec::with_capacity(2 * refs.len());
        for &r in refs {
            for sign in [1.0, -1.0] {
                let n1 = rotation::scale3(&normals[r], sign);
                let v = variants.len() as u32;
                variants.push((positions[r], n1));
                let t = canonical(&positions[r], &n1);
                for &i in partners {
                    if i == r {
                        continue;
                    }
                    let a = alpha(&t.apply(&positions[i]));
                    for s2 in [1.0, -1.0] {
                        let n2 = rotation::scale3(&normals[i], s2);
                        if let Some(k) = params.key(&positions[r], &n1, &positions[i], &n2) {
                            table.entry(k).or_default().push((v, a as f32));
                        }
                    }
                }
            }
        }
        PpfModel {
            params,
            refs: variants,
            table,
        }
    }

    pub fn params(&self) -> &PpfParams {
        &self.params
    }

    /// Vote with scene reference `(p, n)` and its `partners` (positions, normals); returns the
    /// `top` most voted poses with their vote counts, best first (empty when nothing matched).
    /// `votes` is scratch space (all zero between calls), `touched` too.
    pub fn vote(
        &self,
        p: &Vec3,
        n: &Vec3,
        partners: &[(Vec3, Vec3)],
        top: usize,
        votes: &mut Vec<u16>,
        touched: &mut Vec<u32>,
    ) -> Vec<(Pose, u16)> {
        let bins = self.params.angle_bins;
        if votes.len() != self.refs.len() * bins {
            votes.clear();
            votes.resize(self.refs.len() * bins, 0);
        }
        touched.clear();
        let ts = canonical(p, n);
        for (pb, nb) in partners {
            let Some(k) = self.params.key(p, n, pb, nb) else {
                continue;
            };
            let Some(entries) = self.table.get(&k) else {
                continue;
            };
            let a_s = alpha(&ts.apply(pb));
            for &(v, a_m) in entries {
                let theta = (a_s - a_m as f64).rem_euclid(2.0 * PI);
                let cell =
                    v as usize * bins + ((theta / (2.0 * PI) * bins as f64) as usize).min(bins - 1);
                if votes[cell] == 0 {
                    touched.push(cell as u32);
                }
                votes[cell] = votes[cell].saturating_add(1);
            }
        }
        // The `top` cells by count (ties: lower cell first, for determinism), then reset.
        let mut cells: Vec<(u16, u32)> = touched.iter().map(|&c| (votes[c as usize], c)).collect();
        for &c in touched.iter() {
            votes[c as usize] = 0;
        }
        let top = top.min(cells.len());
        if top == 0 {
            return Vec::new();
        }
        cells.select_nth_unstable_by(top - 1, |x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)));
        cells.truncate(top);
        cells.sort_by(|x, y| y.0.cmp(&x.0).then(x.1.cmp(&y.1)));
        cells
            .into_iter()
            .map(|(count, cell)| {
                let (v, bin) = (cell as usize / bins, cell as usize % bins);
                let theta = (bin as f64 + 0.5) / bins as f64 * 2.0 * PI;
                let (pm, nm) = &self.refs[v];
                let rx = Pose {
                    t: [0.0; 3],
                    q: rotation::from_axis_angle(&X_AXIS, theta),
                };
                (ts.inverse().compose(&rx).compose(&canonical(pm, nm)), count)
            })
            .collect()
    }
}

/// Up to `max` partners of scene point `a` among `candidates` (indices), chosen at random.
pub fn pick_partners(candidates: &[u32], max: usize, rng: &mut Rng, out: &mut Vec<u32>) {
    out.clear();
    if candidates.len() <= max {
        out.extend_from_slice(candidates);
        return;
    }
    for _ in 0..max {
        out.push(candidates[rng.below(candidates.len())]);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn votes_recover_a_rigid_motion() {
        let mut rng = Rng::stream(4, 0);
        let mut pos = Vec::new();
        let mut nor = Vec::new();
        for _ in 0..300 {
            let v = rotation::normalize3(&[rng.normal(), rng.normal(), rng.normal()]);
            pos.push([0.08 * v[0], 0.04 * v[1], 0.03 * v[2]]);
            nor.push(rotation::normalize3(&[
                v[0] / 0.08,
                v[1] / 0.04,
                v[2] / 0.03,
            ]));
        }
        let all: Vec<usize> = (0..pos.len()).collect();
        let model = PpfModel::build(&pos, &nor, &all[..100], &all, PpfParams::for_diameter(0.16));
        let truth = Pose {
            t: [0.2, -0.1, 0.4],
            q: rotation::normalize4(&[0.6, -0.3, 0.5, 0.2]),
        };
        // Scene = moved model, normals with flipped signs (axial data).
        let scene: Vec<(Vec3, Vec3)> = pos
            .iter()
            .zip(&nor)
            .map(|(p, n)| {
                (
                    truth.apply(p),
                    rotation::scale3(&rotation::rotate(&truth.q, n), -1.0),
                )
            })
            .collect();
        let (mut votes, mut touched) = (Vec::new(), Vec::new());
        let (a, na) = scene[7];
        let (pose, count) = model.vote(&a, &na, &scene, 1, &mut votes, &mut touched)[0];
        assert!(count > 10);
        let dt = rotation::norm3(&rotation::sub3(&pose.t, &truth.t));
        let dr = rotation::rotation_distance(&pose.q, &truth.q);
        assert!(dt < 0.02 && dr < 0.25, "dt {dt} dr {dr}");
    }
}
