//! A bit grid of the space within reach of a point set: a conservative test of "is any point
//! within `r` of here?" in one memory read.
//!
//! Each cell (side `h ≥ r`) is marked when it meets the cube of half-side `r` around some point.
//! A query point `p` with a point `q` within `r` lies in that cube (`|p − q|∞ ≤ |p − q| ≤ r`),
//! hence in a marked cell: an unmarked cell proves there is none, and the exact search is
//! needed only in marked ones. Hypothesis verification moves thousands of model particles of
//! wrong poses into empty space; this rejects them before the kd-tree.

use crate::rotation::Vec3;

/// Most cells of a grid (8 MiB of bits): a larger extent coarsens the cells instead.
const MAX_CELLS: f64 = (1u64 << 26) as f64;

#[derive(Debug, Clone)]
pub(super) struct ReachGrid {
    origin: Vec3,
    inv_h: f64,
    dims: [usize; 3],
    bits: Vec<u64>,
}

impl ReachGrid {
    /// The grid of `points` (finite, at least one) for reach `r > 0` metres.
    pub(super) fn new(points: &[Vec3], r: f64) -> ReachGrid {
        // A hair wider than r: rounding in the cell arithmetic can never unmark a point in reach.
        let r = r * (1.0 + 1e-9) + 1e-300;
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k] - r);
                hi[k] = hi[k].max(p[k] + r);
            }
        }
        let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
        let volume = (extent[0] / r + 1.0) * (extent[1] / r + 1.0) * (extent[2] / r + 1.0);
        // Cells of side r, or coarser so that at most MAX_CELLS cover the extent.
        let h = r * (volume / MAX_CELLS).cbrt().max(1.0);
        let dims = extent.map(|e| (e / h).floor() as usize + 1);
        let mut grid = ReachGrid {
            origin: lo,
            inv_h: 1.0 / h,
            dims,
            bits: vec![0; (dims[0] * dims[1] * dims[2]).div_ceil(64)],
        };
        for p in points {
            let a = grid.cell_coords(&[p[0] - r, p[1] - r, p[2] - r]);
            let b = grid.cell_coords(&[p[0] + r, p[1] + r, p[2] + r]);
            for z in a[2]..=b[2] {
                for y in a[1]..=b[1] {
                    for x in a[0]..=b[0] {
                        let c = grid.index(x, y, z);
                        grid.bits[c / 64] |= 1 << (c % 64);
                    }
                }
            }
        }
        grid
    }

    /// Cell coordinates of `p`, clamped to the grid.
    #[inline]
    fn cell_coords(&self, p: &Vec3) -> [usize; 3] {
        std::array::from_fn(|k| {
            // Float-to-int casts saturate: below the origin gives 0.
            (((p[k] - self.origin[k]) * self.inv_h) as usize).min(self.dims[k] - 1)
        })
    }

    #[inline]
    fn index(&self, x: usize, y: usize, z: usize) -> usize {
        (z * self.dims[1] + y) * self.dims[0] + x
    }

    /// `false` only if no point lies within `r` of `p`.
    #[inline]
    pub(super) fn may_reach(&self, p: &Vec3) -> bool {
        let mut c = [0usize; 3];
        for k in 0..3 {
            let u = (p[k] - self.origin[k]) * self.inv_h;
            // Outside the grid (or NaN): beyond reach of every point.
            if !(u >= 0.0 && u < self.dims[k] as f64) {
                return false;
            }
            c[k] = u as usize;
        }
        let i = self.index(c[0], c[1], c[2]);
        self.bits[i / 64] >> (i % 64) & 1 == 1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Every query within r of a point is marked (never a false "out of reach"), and most of
    /// those farther than r + 2·√3·h are not.
    #[test]
    fn never_rejects_a_point_in_reach() {
        let mut rng = Rng::stream(21, 0);
        let pts: Vec<Vec3> = (0..500)
            .map(|_| [rng.uniform(), rng.uniform(), 0.2 * rng.uniform()])
            .collect();
        let r = 0.01;
        let grid = ReachGrid::new(&pts, r);
        let (mut far, mut far_marked) = (0, 0);
        for _ in 0..20_000 {
            let q = [
                1.2 * rng.uniform() - 0.1,
                1.2 * rng.uniform() - 0.1,
                0.4 * rng.uniform() - 0.1,
            ];
            let d = pts
                .iter()
                .map(|p| (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>().sqrt())
                .fold(f64::INFINITY, f64::min);
            if d <= r {
                assert!(grid.may_reach(&q), "{q:?} at {d}");
            } else if d > r + 2.0 * 3f64.sqrt() * r {
                far += 1;
                far_marked += grid.may_reach(&q) as usize;
            }
        }
        assert!(far > 1000 && far_marked == 0, "{far_marked} of {far}");
        // Points exactly at the reach, along an axis, are marked too.
        let p = pts[7];
        assert!(grid.may_reach(&[p[0] + r, p[1], p[2]]));
        assert!(grid.may_reach(&[p[0], p[1] - r, p[2]]));
        assert!(!grid.may_reach(&[f64::NAN, 0.0, 0.0]));
    }

    /// A huge extent coarsens the cells (bounded memory) and stays conservative.
    #[test]
    fn coarsens_cells_for_a_huge_extent() {
        let pts = vec![[0.0, 0.0, 0.0], [1000.0, 1000.0, 1000.0]];
        let grid = ReachGrid::new(&pts, 0.001);
        assert!(grid.bits.len() * 64 <= (1.05 * MAX_CELLS) as usize);
        assert!(grid.may_reach(&[0.0005, 0.0, 0.0]));
        assert!(grid.may_reach(&[1000.0, 1000.0, 999.9995]));
        assert!(!grid.may_reach(&[500.0, 500.0, 500.0]));
    }
}
