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
use rayon::prelude::*;
use std::f64::consts::{PI, TAU};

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
    /// Partner normals taken with the sign that makes `n₁ · n₂ ≥ 0`, on both sides (the model
    /// table then also keeps the other sign only where `|n₁ · n₂| < sin(angle_step)`, where noise
    /// may flip the choice): half the table, and half the spurious votes, for the same votes of
    /// the true correspondences. `false`: both signs of every partner (the table twice as large).
    ///
    /// With canonical signs `∠(n₁, n₂)` lies in [0, 90°]: its bin is that of the folded angle
    /// `acos |n₁ · n₂|`, and exactly 90° goes to the last bin below it. Otherwise a model pair
    /// at exactly 90° (acos 0 = 6.0 steps of 15°: bin 6) could never meet a scene pair, whose
    /// noisy canonical angle is just below 90° (bin 5), and the other-sign entries of the band
    /// (angle above 90°) could not either — an object of perpendicular edges or faces (a box)
    /// lost every perpendicular pair's vote.
    pub canonical_partner_sign: bool,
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
            canonical_partner_sign: true,
        }
    }

    /// Every setting's bits, for exact comparison and hashing (the pose search's table cache).
    pub fn bits(&self) -> [u64; 6] {
        [
            self.distance_step.to_bits(),
            self.angle_step.to_bits(),
            self.min_distance.to_bits(),
            self.max_distance.to_bits(),
            self.angle_bins as u64,
            self.canonical_partner_sign as u64,
        ]
    }

    /// The signs of a partner normal `n₂` the table holds for reference normal `n₁`.
    #[inline]
    fn partner_signs(&self, n1: &Vec3, n2: &Vec3) -> &'static [f64] {
        if !self.canonical_partner_sign {
            return &[1.0, -1.0];
        }
        let c = rotation::dot3(n1, n2) / (rotation::norm3(n1) * rotation::norm3(n2));
        match (c >= 0.0, c.abs() < self.angle_step.sin()) {
            (true, false) => &[1.0],
            (false, false) => &[-1.0],
            (true, true) => &[1.0, -1.0],
            (false, true) => &[-1.0, 1.0],
        }
    }

    /// A scene partner's normal with the sign the table's canonical entries use.
    #[inline]
    fn scene_partner_normal(&self, n1: &Vec3, n2: &Vec3) -> Vec3 {
        if self.canonical_partner_sign && rotation::dot3(n1, n2) < 0.0 {
            rotation::scale3(n2, -1.0)
        } else {
            *n2
        }
    }
}

/// A quantised feature `(distance, ∠(n₁, d), ∠(n₂, d), ∠(n₁, n₂))`, packed into one integer
/// (16 bits of distance bin, 8 bits per angle bin) so that the table is a sorted array.
type Key = u64;

#[inline]
fn pack(distance_bin: u16, a1: u8, a2: u8, a3: u8) -> Key {
    (distance_bin as u64) << 24 | (a1 as u64) << 16 | (a2 as u64) << 8 | a3 as u64
}

/// One model pair of a feature: its reference variant and the partner's angle `α_m` about x,
/// as a fraction of a turn in 32-bit fixed point ([`turn`]).
#[derive(Debug, Clone, Copy)]
struct Entry {
    variant: u32,
    alpha: u32,
}

/// An angle (rad) as a fraction of a turn in 32-bit fixed point: `2³² · (θ / 2π mod 1)`. The
/// difference of two is then the difference of the angles modulo 2π by a wrapping subtraction,
/// and its voting bin `⌊Δ · bins / 2³²⌋` needs neither a branch nor a division — the vote's
/// inner loop ran at the speed of the unpredictable wrap-around branch of the float version.
/// Resolution 1.5 nrad (the f32 angles stored before: 0.2 µrad).
#[inline]
fn turn(theta: f64) -> u32 {
    let f = theta / TAU;
    let f = f - f.floor();
    // f = 1 − ε rounds to 2³² for the tiniest ε: that is the angle 0, which the wrap gives.
    (f * 4_294_967_296.0) as u64 as u32
}

/// Bin of a turn fraction among `bins` equal bins of [0, 2π).
#[inline]
fn turn_bin(t: u32, bins: usize) -> usize {
    ((t as u64 * bins as u64) >> 32) as usize
}

/// The model's table of point-pair features, flat: the distinct keys sorted, and the entries of
/// key `keys[k]` at `entries[starts[k]..starts[k + 1]]` (by reference variant, then angle). A
/// vote walks tens of millions of entries per search, so they lie contiguous in memory, and a
/// key's lookup is a binary search (no hashing).
#[derive(Debug, Clone)]
pub struct PpfModel {
    params: PpfParams,
    /// Reference variants: (position, normal) — every reference point twice, with ±n.
    refs: Vec<(Vec3, Vec3)>,
    keys: Vec<Key>,
    starts: Vec<u32>,
    entries: Vec<Entry>,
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
        let a3 = if self.canonical_partner_sign {
            let c = rotation::dot3(n1, n2) / (rotation::norm3(n1) * rotation::norm3(n2));
            // The last bin that starts below 90° (the tiny margin keeps 90° = 6.0 steps in bin 5).
            let last = ((0.5 * PI / self.angle_step - 1e-9).ceil() as u8).saturating_sub(1);
            q(c.abs().min(1.0).acos()).min(last)
        } else {
            q(angle(n1, n2))
        };
        Some(pack(
            (len / self.distance_step) as u16,
            q(angle(n1, &d)),
            q(angle(n2, &d)),
            a3,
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
        // References in parallel, concatenated in order: the same table as one pass would make.
        let per_ref: Vec<Vec<(Key, Entry)>> = refs
            .par_iter()
            .enumerate()
            .map(|(k, &r)| {
                let mut out = Vec::new();
                for (s, sign) in [1.0, -1.0].into_iter().enumerate() {
                    let n1 = rotation::scale3(&normals[r], sign);
                    let v = (2 * k + s) as u32;
                    let t = canonical(&positions[r], &n1);
                    for &i in partners {
                        if i == r {
                            continue;
                        }
                        let a = alpha(&t.apply(&positions[i]));
                        for &s2 in params.partner_signs(&n1, &normals[i]) {
                            let n2 = rotation::scale3(&normals[i], s2);
                            if let Some(key) = params.key(&positions[r], &n1, &positions[i], &n2) {
                                out.push((
                                    key,
                                    Entry {
                                        variant: v,
                                        alpha: turn(a),
                                    },
                                ));
                            }
                        }
                    }
                }
                out
            })
            .collect();
        let variants: Vec<(Vec3, Vec3)> = refs
            .iter()
            .flat_map(|&r| {
                [1.0, -1.0].map(|sign| (positions[r], rotation::scale3(&normals[r], sign)))
            })
            .collect();
        let mut pairs: Vec<(Key, Entry)> = per_ref.into_iter().flatten().collect();
        // Within a key by variant, then angle: a total order, so the unstable sort (faster than
        // a stable one) still gives one table for one input; votes do not depend on the order.
        pairs.par_sort_unstable_by(|a, b| {
            (a.0, a.1.variant)
                .cmp(&(b.0, b.1.variant))
                .then(a.1.alpha.cmp(&b.1.alpha))
        });
        let mut keys = Vec::new();
        let mut starts = Vec::new();
        for (i, &(k, _)) in pairs.iter().enumerate() {
            if keys.last() != Some(&k) {
                keys.push(k);
                starts.push(i as u32);
            }
        }
        starts.push(pairs.len() as u32);
        PpfModel {
            params,
            refs: variants,
            keys,
            starts,
            entries: pairs.into_iter().map(|(_, e)| e).collect(),
        }
    }

    /// The model pairs of feature `k` (empty when the model has none).
    #[inline]
    fn entries_of(&self, k: Key) -> &[Entry] {
        match self.keys.binary_search(&k) {
            Ok(i) => &self.entries[self.starts[i] as usize..self.starts[i + 1] as usize],
            Err(_) => &[],
        }
    }

    /// Number of model pairs in the table.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    pub fn params(&self) -> &PpfParams {
        &self.params
    }

    /// Vote with scene reference `(p, n)` and its `partners` (positions, normals); returns the
    /// `top` most voted poses with their vote counts, best first (ties: the lower cell first, for
    /// determinism; empty when nothing matched). `votes` is scratch space (reused between calls;
    /// all zero between them).
    pub fn vote(
        &self,
        p: &Vec3,
        n: &Vec3,
        partners: &[(Vec3, Vec3)],
        top: usize,
        votes: &mut Vec<u16>,
    ) -> Vec<(Pose, u16)> {
        let bins = self.params.angle_bins;
        if votes.len() != self.refs.len() * bins {
            votes.clear();
            votes.resize(self.refs.len() * bins, 0);
        }
        // The partners' features and angles, grouped by feature: the entries of one feature
        // visit the same model references, whose rows of vote cells then stay in the cache for
        // every partner of the group (the counts do not depend on the order of the votes).
        let ts = canonical(p, n);
        let mut features: Vec<(Key, u32)> = partners
            .iter()
            .filter_map(|(pb, nb)| {
                let k = self
                    .params
                    .key(p, n, pb, &self.params.scene_partner_normal(n, nb))?;
                Some((k, turn(alpha(&ts.apply(pb)))))
            })
            .collect();
        features.sort_unstable_by_key(|&(k, _)| k);
        // A vote makes ~10⁵ increments: each is a bare read-modify-write of its cell (no list
        // of the cells touched — that cost a store per increment and a scattered pass to reset
        // them; the top cells are found by one linear, vectorised scan of the counts instead).
        for group in features.chunk_by(|a, b| a.0 == b.0) {
            for e in self.entries_of(group[0].0) {
                let (row, a_m) = (e.variant as usize * bins, e.alpha);
                for &(_, a_s) in group {
                    let cell = row + turn_bin(a_s.wrapping_sub(a_m), bins);
                    votes[cell] = votes[cell].saturating_add(1);
                }
            }
        }
        top_cells(votes, top)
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

/// Cells scanned at once by [`top_cells`]: their maximum is one vectorised reduction.
const SCAN_BLOCK: usize = 64;

/// The `top` non-zero cells of `votes` as `(count, cell)`, by count descending then cell
/// ascending, with every count reset to zero. Cells are met in ascending order, so a block
/// whose largest count does not exceed the last kept one (once `top` are kept) holds none of
/// them and is skipped after its reduction: almost every block, as a vote has a few peaks.
fn top_cells(votes: &mut [u16], top: usize) -> Vec<(u16, u32)> {
    let mut cells: Vec<(u16, u32)> = Vec::with_capacity(top + 1);
    if top == 0 {
        votes.fill(0);
        return cells;
    }
    for (b, block) in votes.chunks_mut(SCAN_BLOCK).enumerate() {
        let most = block.iter().copied().fold(0, u16::max);
        if most == 0 {
            continue;
        }
        let floor = if cells.len() == top {
            cells[top - 1].0
        } else {
            0
        };
        if most > floor {
            for (k, &count) in block.iter().enumerate() {
                // Strictly more than the last kept: an equal count comes at a higher cell.
                if count > 0 && (cells.len() < top || count > cells[top - 1].0) {
                    let at = cells
                        .iter()
                        .position(|y| count > y.0)
                        .unwrap_or(cells.len());
                    cells.insert(at, (count, (b * SCAN_BLOCK + k) as u32));
                    cells.truncate(top);
                }
            }
        }
        block.fill(0);
    }
    cells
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

    /// A table with one canonical partner sign holds about half the pairs of one with both, and
    /// the true correspondences vote alike: the moved model's own pairs give the motion, with
    /// the same number of votes whichever sign the scene's normals carry.
    #[test]
    fn canonical_partner_signs_halve_the_table_and_keep_the_votes() {
        let (pos, nor) = ellipsoid(300, 5);
        let all: Vec<usize> = (0..pos.len()).collect();
        let both = PpfParams {
            canonical_partner_sign: false,
            ..PpfParams::for_diameter(0.16)
        };
        let full = PpfModel::build(&pos, &nor, &all[..100], &all, both);
        let half = PpfModel::build(&pos, &nor, &all[..100], &all, PpfParams::for_diameter(0.16));
        let ratio = half.len() as f64 / full.len() as f64;
        assert!(
            (0.5..0.65).contains(&ratio),
            "{} of {}",
            half.len(),
            full.len()
        );
        let truth = Pose {
            t: [0.2, -0.1, 0.4],
            q: rotation::normalize4(&[0.6, -0.3, 0.5, 0.2]),
        };
        let mut flip = Rng::stream(6, 0);
        let scene: Vec<(Vec3, Vec3)> = pos
            .iter()
            .zip(&nor)
            .map(|(p, n)| {
                let n = rotation::rotate(&truth.q, n);
                (truth.apply(p), rotation::scale3(&n, flip.sign()))
            })
            .collect();
        let mut votes = Vec::new();
        let (a, na) = scene[7];
        for table in [&full, &half] {
            let (pose, count) = table.vote(&a, &na, &scene, 1, &mut votes)[0];
            assert!(count > 10);
            let dt = rotation::norm3(&rotation::sub3(&pose.t, &truth.t));
            let dr = rotation::rotation_distance(&pose.q, &truth.q);
            assert!(dt < 0.02 && dr < 0.25, "dt {dt} dr {dr}");
        }
        assert!(votes.iter().all(|&v| v == 0), "the vote resets its counts");
    }

    /// Edge points of a 12 × 8 × 5 cm box, every 4 mm, with their (axial) edge directions.
    fn box_edges() -> (Vec<Vec3>, Vec<Vec3>) {
        let half = [0.06, 0.04, 0.025];
        let (mut pos, mut dir) = (Vec::new(), Vec::new());
        for axis in 0..3 {
            let (u, v) = ((axis + 1) % 3, (axis + 2) % 3);
            let steps = (2.0 * half[axis] / 0.004) as usize;
            for (su, sv) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
                for k in 0..steps {
                    let mut p = [0.0; 3];
                    p[axis] = -half[axis] + (k as f64 + 0.5) * 0.004;
                    p[u] = su * half[u];
                    p[v] = sv * half[v];
                    let mut d = [0.0; 3];
                    d[axis] = 1.0;
                    pos.push(p);
                    dir.push(d);
                }
            }
        }
        (pos, dir)
    }

    /// Pairs of exactly perpendicular model edges vote with canonical partner signs as with
    /// both signs: a box's edge model, moved, directions tilted by ≈ 2° and of random sign,
    /// gives its motion with at least as many votes from a canonical table as from a full one
    /// (before the folded angle, the canonical table lost every perpendicular pair: about half).
    #[test]
    fn perpendicular_pairs_vote_with_canonical_signs() {
        let (pos, dir) = box_edges();
        let all: Vec<usize> = (0..pos.len()).collect();
        let params = PpfParams::for_diameter(0.152);
        let full = PpfModel::build(
            &pos,
            &dir,
            &all,
            &all,
            PpfParams {
                canonical_partner_sign: false,
                ..params
            },
        );
        let half = PpfModel::build(&pos, &dir, &all, &all, params);
        let truth = Pose {
            t: [0.1, 0.05, 0.5],
            q: rotation::normalize4(&[0.7, 0.2, -0.4, 0.3]),
        };
        let mut rng = Rng::stream(11, 0);
        let scene: Vec<(Vec3, Vec3)> = pos
            .iter()
            .zip(&dir)
            .map(|(p, d)| {
                let tilt = [
                    0.035 * rng.normal(),
                    0.035 * rng.normal(),
                    0.035 * rng.normal(),
                ];
                let d =
                    rotation::normalize3(&rotation::add3(&rotation::rotate(&truth.q, d), &tilt));
                (truth.apply(p), rotation::scale3(&d, rng.sign()))
            })
            .collect();
        let mut votes = Vec::new();
        let (mut n_full, mut n_half) = (0u32, 0u32);
        for r in (0..scene.len()).step_by(17) {
            let (a, na) = scene[r];
            for (table, total) in [(&full, &mut n_full), (&half, &mut n_half)] {
                let (pose, count) = table.vote(&a, &na, &scene, 1, &mut votes)[0];
                let dt = rotation::norm3(&rotation::sub3(&pose.t, &truth.t));
                let dr = rotation::rotation_distance(&pose.q, &truth.q);
                if dt < 0.01 && dr < 0.2 {
                    *total += count as u32;
                }
            }
        }
        assert!(n_full > 0);
        assert!(
            n_half as f64 >= 0.9 * n_full as f64,
            "canonical {n_half} votes, full {n_full}"
        );
    }

    /// Points and outward normals on an ellipsoid of semi-axes 8, 4 and 3 cm.
    fn ellipsoid(n: usize, seed: u64) -> (Vec<Vec3>, Vec<Vec3>) {
        let mut rng = Rng::stream(seed, 0);
        (0..n)
            .map(|_| {
                let v = rotation::normalize3(&[rng.normal(), rng.normal(), rng.normal()]);
                (
                    [0.08 * v[0], 0.04 * v[1], 0.03 * v[2]],
                    rotation::normalize3(&[v[0] / 0.08, v[1] / 0.04, v[2] / 0.03]),
                )
            })
            .unzip()
    }

    /// The vote's top cells equal a brute-force count of every (reference, angle) cell.
    #[test]
    fn the_top_cells_are_the_most_voted_ones() {
        let (pos, nor) = ellipsoid(200, 9);
        let all: Vec<usize> = (0..pos.len()).collect();
        let params = PpfParams::for_diameter(0.16);
        let model = PpfModel::build(&pos, &nor, &all[..60], &all, params);
        let scene: Vec<(Vec3, Vec3)> = pos.iter().copied().zip(nor.iter().copied()).collect();
        let (p, n) = scene[3];
        // Brute force: every scene partner against every table entry of its feature.
        let bins = params.angle_bins;
        let mut count = vec![0u32; model.refs.len() * bins];
        let ts = canonical(&p, &n);
        for (pb, nb) in &scene {
            let Some(k) = params.key(&p, &n, pb, &params.scene_partner_normal(&n, nb)) else {
                continue;
            };
            let a_s = alpha(&ts.apply(pb));
            for e in model.entries_of(k) {
                let a_m = e.alpha as f64 / 4_294_967_296.0 * 2.0 * PI;
                let theta = (a_s - a_m).rem_euclid(2.0 * PI);
                let bin = ((theta / (2.0 * PI) * bins as f64) as usize).min(bins - 1);
                count[e.variant as usize * bins + bin] += 1;
            }
        }
        let mut order: Vec<usize> = (0..count.len()).filter(|&c| count[c] > 0).collect();
        order.sort_by(|&x, &y| count[y].cmp(&count[x]).then(x.cmp(&y)));
        let mut votes = Vec::new();
        let top = model.vote(&p, &n, &scene, 5, &mut votes);
        let want: Vec<u16> = order[..5].iter().map(|&c| count[c] as u16).collect();
        assert_eq!(top.iter().map(|t| t.1).collect::<Vec<_>>(), want);
    }

    /// The fixed-point turn difference bins an angle difference as the float computation
    /// `⌊((a − b) mod 2π) / 2π · bins⌋` does, away from the bin edges (within 10 nrad).
    #[test]
    fn turn_differences_bin_like_angle_differences() {
        let mut rng = Rng::stream(12, 0);
        let bins = 30;
        for _ in 0..100_000 {
            let (a, b) = ((rng.uniform() - 0.5) * TAU, (rng.uniform() - 0.5) * TAU);
            let x = (a - b).rem_euclid(TAU) / TAU * bins as f64;
            if (x - x.round()).abs() < 1e-8 {
                continue;
            }
            let want = (x as usize).min(bins - 1);
            assert_eq!(
                turn_bin(turn(a).wrapping_sub(turn(b)), bins),
                want,
                "{a} {b}"
            );
        }
        assert_eq!(turn(0.0), 0);
        assert_eq!(turn(TAU), 0);
        assert_eq!(turn(-1e-300), 0, "just below a whole turn is the angle 0");
        assert_eq!(turn(PI), 1 << 31);
        assert_eq!(turn(-PI), 1 << 31);
    }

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
        let mut votes = Vec::new();
        let (a, na) = scene[7];
        let (pose, count) = model.vote(&a, &na, &scene, 1, &mut votes)[0];
        assert!(count > 10);
        let dt = rotation::norm3(&rotation::sub3(&pose.t, &truth.t));
        let dr = rotation::rotation_distance(&pose.q, &truth.q);
        assert!(dt < 0.02 && dr < 0.25, "dt {dt} dr {dr}");
    }
}
