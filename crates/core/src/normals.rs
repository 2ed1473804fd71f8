//! Surface normals of point clouds by local PCA, and voxel-grid down-sampling.
//!
//! The normal at a point is the eigenvector of the smallest eigenvalue of the covariance of its
//! `k` nearest neighbours (Hoppe et al. 1992). Normals are axial (sign-free), as the R³×S²
//! densities of the visual model treat them; [`orient_towards`] picks the sign facing a sensor
//! when one is known.

use crate::kdtree::KdTree;
use crate::parallel;
use crate::rotation::{self, Vec3};
use rayon::prelude::*;
use std::collections::HashMap;

/// Eigen-decomposition of a symmetric 3 × 3 matrix by cyclic Jacobi rotations: eigenvalues in
/// ascending order and the matching unit eigenvectors (columns `vecs[..][j]`).
pub fn symmetric_eigen3(m: [[f64; 3]; 3]) -> ([f64; 3], [[f64; 3]; 3]) {
    let mut a = m;
    let mut v = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    for _sweep in 0..50 {
        let off = a[0][1].powi(2) + a[0][2].powi(2) + a[1][2].powi(2);
        let scale = a[0][0].powi(2) + a[1][1].powi(2) + a[2][2].powi(2) + off;
        if off <= 1e-30 * scale.max(1e-300) {
            break;
        }
        for (p, q) in [(0, 1), (0, 2), (1, 2)] {
            if a[p][q].abs() < 1e-300 {
                continue;
            }
            // Rotation angle zeroing a[p][q]: tan 2θ = 2 a_pq / (a_qq − a_pp).
            let theta = 0.5 * (a[q][q] - a[p][p]) / a[p][q];
            let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
            let t = if theta == 0.0 { 1.0 } else { t };
            let c = 1.0 / (t * t + 1.0).sqrt();
            let s = t * c;
            for k in 0..3 {
                let (akp, akq) = (a[k][p], a[k][q]);
                a[k][p] = c * akp - s * akq;
                a[k][q] = s * akp + c * akq;
            }
            for k in 0..3 {
                let (apk, aqk) = (a[p][k], a[q][k]);
                a[p][k] = c * apk - s * aqk;
                a[q][k] = s * apk + c * aqk;
            }
            for row in v.iter_mut() {
                let (vp, vq) = (row[p], row[q]);
                row[p] = c * vp - s * vq;
                row[q] = s * vp + c * vq;
            }
        }
    }
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&i, &j| a[i][i].total_cmp(&a[j][j]));
    let vals = [a[idx[0]][idx[0]], a[idx[1]][idx[1]], a[idx[2]][idx[2]]];
    let mut vecs = [[0.0; 3]; 3];
    for (j, &c) in idx.iter().enumerate() {
        for r in 0..3 {
            vecs[r][j] = v[r][c];
        }
    }
    (vals, vecs)
}

/// Normals and curvature (`λ₀ / (λ₀ + λ₁ + λ₂)`, 0 on a plane) of every point from its `k`
/// nearest neighbours (itself included). Needs `k ≥ 3` and at least 3 points.
pub fn estimate_normals(points: &[Vec3], k: usize) -> crate::Result<(Vec<Vec3>, Vec<f64>)> {
    if points.len() < 3 {
        return Err(crate::invalid!(
            "normal estimation needs at least 3 points, got {}",
            points.len()
        ));
    }
    if k < 3 {
        return Err(crate::invalid!(
            "normal estimation needs k >= 3 neighbours, got {k}"
        ));
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(crate::invalid!("points[{i}] is not finite"));
    }
    let k = k.min(points.len());
    let tree = KdTree::build(points);
    let result: Vec<(Vec3, f64)> = parallel::install(|| {
        points
            .par_iter()
            .with_min_len(256)
            .map_init(Vec::new, |nbrs, p| {
                tree.k_nearest(points, p, k, nbrs);
                let mut mean = [0.0; 3];
                for &(_, i) in nbrs.iter() {
                    mean = rotation::add3(&mean, &points[i as usize]);
                }
                let mean = rotation::scale3(&mean, 1.0 / nbrs.len() as f64);
                let mut c = [[0.0; 3]; 3];
                for &(_, i) in nbrs.iter() {
                    let d = rotation::sub3(&points[i as usize], &mean);
                    for r in 0..3 {
                        for s in 0..3 {
                            c[r][s] += d[r] * d[s];
                        }
                    }
                }
                let (vals, vecs) = symmetric_eigen3(c);
                let total = vals[0].max(0.0) + vals[1].max(0.0) + vals[2].max(0.0);
                let n = [vecs[0][0], vecs[1][0], vecs[2][0]];
                let curvature = if total > 0.0 {
                    vals[0].max(0.0) / total
                } else {
                    0.0
                };
                (rotation::normalize3(&n), curvature)
            })
            .collect()
    });
    Ok(result.into_iter().unzip())
}

/// Flip each normal to face `viewpoint` (`n · (viewpoint − p) ≥ 0`).
pub fn orient_towards(points: &[Vec3], normals: &mut [Vec3], viewpoint: &Vec3) {
    for (p, n) in points.iter().zip(normals.iter_mut()) {
        if rotation::dot3(n, &rotation::sub3(viewpoint, p)) < 0.0 {
            *n = rotation::scale3(n, -1.0);
        }
    }
}

/// Voxel-grid labels: the index of the cubic cell of side `voxel` (metres) holding each point,
/// cells numbered in order of first appearance (deterministic), and the number of cells. Callers
/// average (or pick) the points of each cell to down-sample.
pub fn voxel_labels(points: &[Vec3], voxel: f64) -> crate::Result<(Vec<u32>, usize)> {
    if !(voxel.is_finite() && voxel > 0.0) {
        return Err(crate::invalid!(
            "voxel size must be a positive number of metres, got {voxel}"
        ));
    }
    if let Some(i) = points.iter().position(|p| p.iter().any(|c| !c.is_finite())) {
        return Err(crate::invalid!("points[{i}] is not finite"));
    }
    let mut cells: HashMap<(i64, i64, i64), u32> = HashMap::with_capacity(points.len() / 4);
    let labels = points
        .iter()
        .map(|p| {
            let key = (
                (p[0] / voxel).floor() as i64,
                (p[1] / voxel).floor() as i64,
                (p[2] / voxel).floor() as i64,
            );
            let next = cells.len() as u32;
            *cells.entry(key).or_insert(next)
        })
        .collect();
    Ok((labels, cells.len()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn jacobi_diagonalises() {
        let m = [[4.0, 1.0, 0.5], [1.0, 3.0, -0.2], [0.5, -0.2, 1.0]];
        let (vals, vecs) = symmetric_eigen3(m);
        for j in 0..3 {
            let v = [vecs[0][j], vecs[1][j], vecs[2][j]];
            for r in 0..3 {
                let mv: f64 = (0..3).map(|c| m[r][c] * v[c]).sum();
                assert!((mv - vals[j] * v[r]).abs() < 1e-10);
            }
        }
        assert!(vals[0] <= vals[1] && vals[1] <= vals[2]);
    }

    #[test]
    fn sphere_normals_are_radial() {
        let mut rng = Rng::stream(2, 0);
        let pts: Vec<Vec3> = (0..3000)
            .map(|_| {
                let v = [rng.normal(), rng.normal(), rng.normal()];
                rotation::scale3(&rotation::normalize3(&v), 0.05)
            })
            .collect();
        let (normals, _) = estimate_normals(&pts, 12).unwrap();
        for (p, n) in pts.iter().zip(&normals) {
            let cos = rotation::dot3(&rotation::normalize3(p), n).abs();
            assert!(cos > 0.99, "cos {cos}");
        }
    }
}
