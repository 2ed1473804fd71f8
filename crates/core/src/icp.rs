//! Point-to-plane ICP (Chen & Medioni 1992), the final polish of a pose estimate.
//!
//! Each iteration pairs every moved model point `p = x(m)` with its nearest scene point `s`
//! (within `max_distance` metres) and minimises `Σ ((p − s)·n_s)²` over a small motion
//! `(ω, v)` applied in the scene frame, `p ↦ p + ω × p + v` (Gauss–Newton on the linearised
//! residuals: rows `[p × n, n]`). Scene normals are axial; the squared residual ignores their sign.

use crate::kdtree::KdTree;
use crate::rotation::{self, Pose, Vec3};

/// Solve the 6 × 6 system `a x = b` by Gaussian elimination with partial pivoting; `None` when
/// it is (numerically) singular, i.e. the matched points do not constrain every direction.
fn solve6(mut a: [[f64; 6]; 6], mut b: [f64; 6]) -> Option<[f64; 6]> {
    let scale = (0..6)
        .map(|i| a[i][i].abs())
        .fold(0.0, f64::max)
        .max(1e-300);
    for col in 0..6 {
        let piv = (col..6).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[piv][col].abs() < 1e-12 * scale {
            return None;
        }
        a.swap(col, piv);
        b.swap(col, piv);
        for row in col + 1..6 {
            let f = a[row][col] / a[col][col];
            for k in col..6 {
                a[row][k] -= f * a[col][k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; 6];
    for row in (0..6).rev() {
        let s: f64 = (row + 1..6).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Index of the point of `scene` (`tree` built on it) nearest to `p` among those within squared
/// distance `max2`, if any ([`KdTree::nearest_within`]: only leaves within the shrinking radius
/// of the best so far are visited).
#[inline]
fn nearest_within(tree: &KdTree, scene: &[Vec3], p: &Vec3, max2: f64) -> Option<usize> {
    let order = tree.order();
    tree.nearest_within(p, max2, |k| {
        let q = &scene[order[k] as usize];
        (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2)
    })
    .map(|(k, _)| order[k] as usize)
}

/// Polish `x0` aligning `model` points onto the scene (`tree` built on `scene`, with `normals`).
/// Stops after `iterations`, when fewer than 6 pairs are found, or when the step is below 1 µm
/// and 1 µrad.
pub fn point_to_plane(
    model: &[Vec3],
    scene: &[Vec3],
    normals: &[Vec3],
    tree: &KdTree,
    x0: Pose,
    max_distance: f64,
    iterations: usize,
) -> Pose {
    let mut x = x0;
    let max2 = max_distance * max_distance;
    for _ in 0..iterations {
        let mut a = [[0.0; 6]; 6];
        let mut b = [0.0; 6];
        let mut pairs = 0;
        // One rotation matrix per iteration: 9 multiplications a point instead of 18.
        let (r, t) = (
            crate::rotation::matrix(&x.q),
            nalgebra::Vector3::new(x.t[0], x.t[1], x.t[2]),
        );
        for m in model {
            let p = r * nalgebra::Vector3::new(m[0], m[1], m[2]) + t;
            let p = [p.x, p.y, p.z];
            let Some(j) = nearest_within(tree, scene, &p, max2) else {
                continue;
            };
            let (s, n) = (&scene[j], &normals[j]);
            let r = rotation::dot3(&rotation::sub3(&p, s), n);
            let c = rotation::cross(&p, n);
            let row = [c[0], c[1], c[2], n[0], n[1], n[2]];
            for i in 0..6 {
                for k in 0..6 {
                    a[i][k] += row[i] * row[k];
                }
                b[i] -= row[i] * r;
            }
            pairs += 1;
        }
        if pairs < 6 {
            break;
        }
        let Some(d) = solve6(a, b) else { break };
        let w = [d[0], d[1], d[2]];
        let angle = rotation::norm3(&w);
        let dq = if angle > 0.0 {
            rotation::from_axis_angle(&rotation::scale3(&w, 1.0 / angle), angle)
        } else {
            [1.0, 0.0, 0.0, 0.0]
        };
        let step = Pose {
            t: [d[3], d[4], d[5]],
            q: dq,
        };
        x = step.compose(&x);
        x.q = rotation::normalize4(&x.q);
        if angle < 1e-6 && rotation::norm3(&step.t) < 1e-6 {
            break;
        }
    }
    x
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn converges_on_a_slightly_moved_ellipsoid() {
        let mut rng = Rng::stream(8, 0);
        let mut pts = Vec::new();
        let mut nor = Vec::new();
        for _ in 0..4000 {
            let v = rotation::normalize3(&[rng.normal(), rng.normal(), rng.normal()]);
            pts.push([0.06 * v[0], 0.04 * v[1], 0.025 * v[2]]);
            nor.push(rotation::normalize3(&[
                v[0] / 0.06,
                v[1] / 0.04,
                v[2] / 0.025,
            ]));
        }
        let truth = Pose {
            t: [0.1, 0.0, 0.3],
            q: rotation::normalize4(&[0.9, 0.1, 0.3, -0.2]),
        };
        let scene: Vec<Vec3> = pts.iter().map(|p| truth.apply(p)).collect();
        let normals: Vec<Vec3> = nor.iter().map(|n| rotation::rotate(&truth.q, n)).collect();
        let tree = KdTree::build(&scene);
        let off = Pose {
            t: [0.003, -0.002, 0.002],
            q: rotation::from_axis_angle(&rotation::normalize3(&[1.0, 1.0, 0.0]), 0.04),
        };
        let start = off.compose(&truth);
        let got = point_to_plane(&pts[..800], &scene, &normals, &tree, start, 0.01, 30);
        assert!(rotation::norm3(&rotation::sub3(&got.t, &truth.t)) < 5e-4);
        assert!(rotation::rotation_distance(&got.q, &truth.q) < 5e-3);
    }

    /// The bounded search finds what an exhaustive one does: the nearest point when it lies
    /// within the radius, nothing otherwise.
    #[test]
    fn nearest_within_matches_brute_force() {
        let mut rng = Rng::stream(3, 0);
        let pts: Vec<Vec3> = (0..2000)
            .map(|_| [rng.uniform(), rng.uniform(), 0.1 * rng.uniform()])
            .collect();
        let tree = KdTree::build(&pts);
        for _ in 0..500 {
            let p = [rng.uniform(), rng.uniform(), 0.1 * rng.uniform()];
            let r2 = (0.03 * rng.uniform()).powi(2);
            let brute = (0..pts.len())
                .map(|i| (rotation::norm3(&rotation::sub3(&pts[i], &p)).powi(2), i))
                .min_by(|a, b| a.0.total_cmp(&b.0))
                .filter(|&(d2, _)| d2 <= r2)
                .map(|(_, i)| i);
            assert_eq!(nearest_within(&tree, &pts, &p, r2), brute);
        }
    }
}
