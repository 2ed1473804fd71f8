//! Free-space evidence of a range view: where the sensor saw *past* a hypothesised surface.
//!
//! A scene captured from a viewpoint `c` says more than where surfaces are: along each ray, the
//! space in front of the first return is empty. A pose that puts model surface in that empty
//! space contradicts the data, however well its other points fit clutter. The scene points are
//! binned by direction (a perspective grid about the mean viewing direction) keeping the nearest
//! depth per cell; a moved model point `x` is a *violation* when its cell's nearest scene depth
//! exceeds its own by more than `tolerance` metres. Empty cells (no return) are neutral.

use crate::rotation::{self, Pose, Vec3};

/// Nearest-return depth grid of a scene seen from a viewpoint.
#[derive(Debug, Clone)]
pub struct FreeSpace {
    /// World → view frame (viewpoint at the origin, mean viewing direction +z).
    to_view: Pose,
    cell: f64,
    u0: f64,
    v0: f64,
    width: usize,
    height: usize,
    depth: Vec<f32>,
    tolerance: f64,
}

/// Largest grid side, to bound memory for very wide or very fine views.
const MAX_SIDE: usize = 4096;

impl FreeSpace {
    /// Grid of `points` seen from `viewpoint`, cells of `cell` radians (tangent units), depth
    /// tolerance `tolerance` metres. `None` when no point lies in front of the viewpoint.
    pub fn new(points: &[Vec3], viewpoint: &Vec3, cell: f64, tolerance: f64) -> Option<FreeSpace> {
        let mut mean = [0.0; 3];
        for p in points {
            mean = rotation::add3(&mean, &rotation::normalize3(&rotation::sub3(p, viewpoint)));
        }
        if rotation::norm3(&mean) == 0.0 {
            return None;
        }
        let axis = rotation::normalize3(&mean);
        let q = rotation::rotation_between(&axis, &[0.0, 0.0, 1.0]);
        let to_view = Pose {
            t: rotation::scale3(&rotation::rotate(&q, viewpoint), -1.0),
            q,
        };
        let proj: Vec<(f64, f64, f64)> = points
            .iter()
            .filter_map(|p| {
                let v = to_view.apply(p);
                (v[2] > 1e-6).then(|| (v[0] / v[2], v[1] / v[2], rotation::norm3(&v)))
            })
            .collect();
        if proj.is_empty() {
            return None;
        }
        let (mut u0, mut u1, mut v0, mut v1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for &(u, v, _) in &proj {
            u0 = u0.min(u);
            u1 = u1.max(u);
            v0 = v0.min(v);
            v1 = v1.max(v);
        }
        let cell = cell
            .max((u1 - u0) / MAX_SIDE as f64)
            .max((v1 - v0) / MAX_SIDE as f64)
            .max(1e-9);
        let width = ((u1 - u0) / cell) as usize + 1;
        let height = ((v1 - v0) / cell) as usize + 1;
        let mut depth = vec![f32::INFINITY; width * height];
        for &(u, v, d) in &proj {
            let k = ((v - v0) / cell) as usize * width + ((u - u0) / cell) as usize;
            depth[k] = depth[k].min(d as f32);
        }
        Some(FreeSpace {
            to_view,
            cell,
            u0,
            v0,
            width,
            height,
            depth,
            tolerance,
        })
    }

    /// What the view says of the world point `x`.
    #[inline]
    pub fn classify(&self, x: &Vec3) -> Seen {
        let v = self.to_view.apply(x);
        if v[2] <= 1e-6 {
            return Seen::Unknown;
        }
        let u = (v[0] / v[2] - self.u0) / self.cell;
        let w = (v[1] / v[2] - self.v0) / self.cell;
        if u < 0.0 || w < 0.0 || u >= self.width as f64 || w >= self.height as f64 {
            return Seen::Unknown;
        }
        let seen = self.depth[w as usize * self.width + u as usize] as f64;
        if !seen.is_finite() {
            return Seen::Unknown;
        }
        let d = rotation::norm3(&v);
        if d < seen - self.tolerance {
            Seen::Free
        } else if d > seen + self.tolerance {
            Seen::Occluded
        } else {
            Seen::Surface
        }
    }
}

/// What a range view says of a point.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Seen {
    /// No return in its direction, or outside the view.
    Unknown,
    /// In front of the first return: the sensor saw this space empty.
    Free,
    /// At the first return, within the tolerance.
    Surface,
    /// Behind the first return: hidden.
    Occluded,
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn points_in_front_of_a_wall_violate_and_behind_do_not() {
        // A wall at z = 1 seen from the origin.
        let wall: Vec<Vec3> = (0..100)
            .flat_map(|i| {
                (0..100).map(move |j| [i as f64 * 0.01 - 0.5, j as f64 * 0.01 - 0.5, 1.0])
            })
            .collect();
        let fs = FreeSpace::new(&wall, &[0.0; 3], 0.02, 0.01).unwrap();
        assert_eq!(fs.classify(&[0.0, 0.0, 0.5]), Seen::Free);
        assert_eq!(fs.classify(&[0.0, 0.0, 1.005]), Seen::Surface);
        assert_eq!(fs.classify(&[0.0, 0.0, 1.5]), Seen::Occluded);
        assert_eq!(fs.classify(&[3.0, 0.0, 0.5]), Seen::Unknown); // outside the view: no evidence
    }
}
