//! The annealed Markov chains and the greedy refinement of their results.

use super::context::{Context, Scratch};
use super::scoring::{mean, partial_sum, score};
use super::{ChainResult, Proposals};
use crate::manifold::{Orientation, Quaternion};
use crate::rng::Rng;
use crate::rotation::{self, Pose};

impl Context<'_> {
    /// Local proposal: Gaussian translation and vMF rotation about the model's current centre.
    fn local(&self, x: &Pose, sigma_t: f64, sigma_r: f64, rng: &mut Rng) -> Pose {
        let kappa = Quaternion::kappa_from_angle(sigma_r);
        let dq = Quaternion::sample_vmf(&[1.0, 0.0, 0.0, 0.0], kappa, rng);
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
    pub(super) fn run_chain(&self, chain: usize) -> Pose {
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
    pub(super) fn refine(&self, start: &Pose, chain: usize) -> Pose {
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
