//! A uniform grid of box cells over particle positions, for the fixed-radius queries of
//! truncated kernel sums (every query asks for the same radius `cσ_t`).
//!
//! Points are stored cell by cell, cells in `(x, y, z)` lexicographic order, so the cells of one
//! `(x, y)` column that a ball crosses are one contiguous range of points: a query visits at most
//! `(2r/h + 2)²` columns, trims each column's z-range to the ball's chord there, and hands out
//! ranges — no tree to walk, no unpredictable pruning branch per node.
//!
//! Cells are anisotropic. Along x and y they are 4/3 of a radius wide for sparse sets and finer
//! for dense ones ([`cells_per_radius`]): that side sets how many ranges a query hands out. Along z
//! they are [`Z_SUBDIVISION`] times thinner: that side only sets how tightly a column's range is
//! trimmed to the chord, and costs no extra range (a column's z-cells are contiguous), so thin
//! z-cells are free apart from their start indices. With cubic cells of one radius a query
//! scans ≈ 16 points per unit `r³ρ`; with z-cells of r/16, ≈ 11 (10⁴ particles in a cube,
//! queries near them; see docs/densities.md).
//!
//! The number of cells is capped (a few per point): for point sets spread far wider than the
//! radius (a scene of kilometres with millimetre kernels) the cells grow and a query scans more
//! points, but it never allocates more than a few words per point and stays exact.

use crate::rotation::Vec3;

/// Cells per query radius along x and y, chosen from the expected number of particles in a
/// query's ball, `ν = n·r³/V` (`V` the points' box volume). Finer columns scan fewer points but
/// hand out more, shorter ranges, each with a fixed cost (the chord, a few loads, a
/// mispredicted loop exit: worth ≈ 20 scanned points since the single-precision pre-test made
/// points cheap), so sparse sets get columns wider than the radius (4/3 r: at 10⁴ particles in
/// a 0.2 m cube, σ_t = 5 mm, c = 5, `ν ≈ 20`, 8 % faster than r and 2× faster than r/2) and
/// only dense ones finer columns (10⁵ particles: `ν ≈ 195`; the dense thresholds were measured
/// before the pre-test).
fn cells_per_radius(n: usize, radius: f64, lo: &Vec3, hi: &Vec3) -> f64 {
    let volume: f64 = (0..3).map(|k| (hi[k] - lo[k]).max(radius)).product();
    let nu = n as f64 * radius.powi(3) / volume;
    if nu < 20.0 {
        0.75
    } else if nu < 100.0 {
        2.0
    } else {
        3.0
    }
}

/// z-cells per x/y cell side (fewer when the cell cap is reached).
pub const Z_SUBDIVISION: usize = 16;

/// At most this many cells per point (and at least [`MIN_CELL_CAP`] in all).
const CELLS_PER_POINT: usize = 8;
const MIN_CELL_CAP: usize = 1 << 12;

/// Marks a padding slot in [`CellGrid::slots`].
pub const EMPTY: u32 = u32::MAX;

/// Points grouped by grid cell; `slots[k]` is the original index of the point stored in slot
/// `k`, or [`EMPTY`] for the padding that aligns every column to a multiple of the lane count.
#[derive(Debug, Clone)]
pub struct CellGrid {
    lo: Vec3,
    hi: Vec3,
    /// Cell sides along x, y, z, metres, and their inverses.
    h: Vec3,
    inv_h: Vec3,
    /// Rounding allowance of the cell bounds (a few ulps of the largest coordinate), metres.
    tol: f64,
    dims: [usize; 3],
    /// `starts[c]..starts[c + 1]` are the slots of cell `c = (ix·ny + iy)·nz + iz` (the last
    /// z-cell of a column also holds the column's padding).
    starts: Vec<u32>,
    slots: Vec<u32>,
    /// Every column starts at a multiple of this many slots.
    lanes: usize,
}

impl CellGrid {
    /// Grid over `points` (at least one, all finite) for queries of radius `radius > 0`, each
    /// `(x, y)` column padded to a multiple of `lanes` slots (a power of two) so that a vector
    /// loop may round any range of a column outwards to whole vectors without leaving the
    /// column. The padding costs at most `lanes − 1` slots per non-empty column; where that
    /// would overflow the 32-bit slot numbers, columns are not padded ([`CellGrid::lanes`] is 1).
    pub fn build(points: &[Vec3], radius: f64, lanes: usize) -> CellGrid {
        assert!(!points.is_empty() && points.len() < u32::MAX as usize && radius > 0.0);
        assert!(lanes.is_power_of_two());
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let cap = (CELLS_PER_POINT * points.len()).max(MIN_CELL_CAP) as f64;
        let cells_along =
            |h: &Vec3| -> [f64; 3] { [0, 1, 2].map(|k| ((hi[k] - lo[k]) / h[k]).floor() + 1.0) };
        let fits = |h: &Vec3| {
            let n = cells_along(h);
            n[0] * n[1] * n[2] <= cap // products in f64: no overflow
        };
        let side = radius / cells_per_radius(points.len(), radius, &lo, &hi);
        // Thinnest z-cells that fit the cap; if even cubic cells do not, grow them all.
        let mut h = [side, side, side];
        for sub in (0..=Z_SUBDIVISION.trailing_zeros()).rev().map(|b| (1usize << b) as f64) {
            h[2] = side / sub;
            if fits(&h) {
                break;
            }
        }
        while !fits(&h) {
            h = h.map(|x| x * 1.25);
        }
        let dims = cells_along(&h).map(|n| n as usize);
        let inv_h = h.map(|x| 1.0 / x);
        let cell_of = |p: &Vec3| -> usize {
            let i = [0, 1, 2].map(|k| (((p[k] - lo[k]) * inv_h[k]) as usize).min(dims[k] - 1));
            (i[0] * dims[1] + i[1]) * dims[2] + i[2]
        };
        // Counting sort by cell; stable, so points of a cell keep their input order.
        let ncells = dims[0] * dims[1] * dims[2];
        let cells: Vec<u32> = points.iter().map(|p| cell_of(p) as u32).collect();
        let mut count = vec![0u32; ncells];
        for &c in &cells {
            count[c as usize] += 1;
        }
        let column_slots = |lanes: usize| -> u64 {
            count
                .chunks_exact(dims[2])
                .map(|col| col.iter().map(|&c| c as u64).sum::<u64>())
                .map(|n| n.div_ceil(lanes as u64) * lanes as u64)
                .sum()
        };
        let lanes = if column_slots(lanes) < EMPTY as u64 {
            lanes
        } else {
            1
        };
        let mut starts = vec![0u32; ncells + 1];
        let mut next = 0usize;
        for (col, counts) in count.chunks_exact(dims[2]).enumerate() {
            for (iz, &c) in counts.iter().enumerate() {
                starts[col * dims[2] + iz] = next as u32;
                next += c as usize;
            }
            next = next.div_ceil(lanes) * lanes;
        }
        starts[ncells] = next as u32;
        let mut fill = starts.clone();
        let mut slots = vec![EMPTY; next];
        for (i, &c) in cells.iter().enumerate() {
            slots[fill[c as usize] as usize] = i as u32;
            fill[c as usize] += 1;
        }
        let largest = lo.iter().chain(&hi).fold(h[0], |m, x| m.max(x.abs()));
        let tol = 1e-12 * largest;
        CellGrid {
            lo,
            h,
            inv_h,
            tol,
            hi,
            dims,
            starts,
            slots,
            lanes,
        }
    }

    /// Original index of the point in each slot, or [`EMPTY`] for padding.
    pub fn slots(&self) -> &[u32] {
        &self.slots
    }

    /// Columns start at multiples of this many slots (1: no padding).
    pub fn lanes(&self) -> usize {
        self.lanes
    }

    /// The points' bounding box `(lo, hi)`, metres.
    pub fn bounds(&self) -> (Vec3, Vec3) {
        (self.lo, self.hi)
    }

    /// Call `visit(start, end)` with storage ranges that together hold every point within
    /// `radius` of `p` (and some beyond: the caller tests each point). Ranges are disjoint and
    /// come in a fixed order for a given `p`.
    #[inline(always)]
    pub fn for_each_range_near(&self, p: &Vec3, radius: f64, mut visit: impl FnMut(usize, usize)) {
        for (s, e) in self.ranges_near(p, radius) {
            visit(s, e);
        }
    }

    /// The ranges of [`CellGrid::for_each_range_near`] as an iterator (which inlines into the
    /// caller's loop, so a caller compiled for wider vectors keeps them in its leaf loop).
    #[inline(always)]
    pub fn ranges_near<'a>(&'a self, p: &'a Vec3, radius: f64) -> RangesNear<'a> {
        let spans = self
            .cell_span(0, p[0] - radius, p[0] + radius)
            .zip(self.cell_span(1, p[1] - radius, p[1] + radius));
        let ((x0, x1), (y0, y1)) = spans.unwrap_or(((1, 0), (0, 0)));
        RangesNear {
            grid: self,
            p,
            r2: radius * radius,
            ix: x0,
            x1,
            iy: y0,
            y0,
            y1,
            dx2: self.gap(0, x0.min(self.dims[0] - 1), p[0]).powi(2),
        }
    }

    /// Cells `[i0, i1]` along `axis` meeting `[a, b]`, or `None` when the interval misses the grid.
    #[inline(always)]
    fn cell_span(&self, axis: usize, a: f64, b: f64) -> Option<(usize, usize)> {
        // Cell coordinates; `as usize` truncates (= floor for non-negative values) and
        // saturates, without the libm call `floor` costs on baseline x86-64.
        let n = self.dims[axis];
        let t0 = (a - self.lo[axis]) * self.inv_h[axis];
        let t1 = (b - self.lo[axis]) * self.inv_h[axis];
        if t1 < 0.0 || t0 >= n as f64 {
            return None;
        }
        // Through `i64` (one `cvttsd2si`; both values are ≥ 0 here, and a saturated i64::MAX
        // is clamped like a saturated usize): a direct `f64 as usize` is a two-conversion
        // sequence with a branch on x86-64, twice per column of every query.
        let i0 = if t0 > 0.0 {
            (t0 as i64 as usize).min(n - 1)
        } else {
            0
        };
        Some((i0, (t1 as i64 as usize).min(n - 1)))
    }

    /// Distance along `axis` from coordinate `x` to cell `i`'s slab (0 inside it). The last cell
    /// reaches to infinity on its upper side and the first on its lower side, as points are
    /// clamped into them; the gap is shortened by the rounding allowance, so a point assigned
    /// to the cell by [`CellGrid::build`]'s arithmetic is never farther than it says.
    #[inline(always)]
    fn gap(&self, axis: usize, i: usize, x: f64) -> f64 {
        let a = self.lo[axis] + i as f64 * self.h[axis];
        let b = a + self.h[axis];
        let below = if i == 0 {
            0.0
        } else {
            (a - x - self.tol).max(0.0)
        };
        let above = if i + 1 == self.dims[axis] {
            0.0
        } else {
            (x - b - self.tol).max(0.0)
        };
        below + above
    }
}

/// Iterator over the storage ranges of the `(x, y)` columns a ball crosses, each trimmed to the
/// ball's chord; see [`CellGrid::ranges_near`].
pub struct RangesNear<'a> {
    grid: &'a CellGrid,
    p: &'a Vec3,
    r2: f64,
    ix: usize,
    x1: usize,
    iy: usize,
    y0: usize,
    y1: usize,
    /// Squared x-gap of column `ix`.
    dx2: f64,
}

impl Iterator for RangesNear<'_> {
    type Item = (usize, usize);

    #[inline(always)]
    fn next(&mut self) -> Option<(usize, usize)> {
        let g = self.grid;
        while self.ix <= self.x1 {
            while self.iy <= self.y1 {
                let iy = self.iy;
                self.iy += 1;
                let dxy2 = self.dx2 + g.gap(1, iy, self.p[1]).powi(2);
                if dxy2 > self.r2 {
                    continue;
                }
                // The ball's chord over this column's nearest point.
                let half = (self.r2 - dxy2).sqrt();
                let Some((z0, z1)) = g.cell_span(2, self.p[2] - half, self.p[2] + half) else {
                    continue;
                };
                let base = (self.ix * g.dims[1] + iy) * g.dims[2];
                let (s, e) = (g.starts[base + z0], g.starts[base + z1 + 1]);
                if s < e {
                    return Some((s as usize, e as usize));
                }
            }
            self.ix += 1;
            self.iy = self.y0;
            if self.ix <= self.x1 {
                self.dx2 = g.gap(0, self.ix, self.p[0]).powi(2);
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn brute(pts: &[Vec3], q: &Vec3, r: f64) -> Vec<u32> {
        (0..pts.len() as u32)
            .filter(|&i| {
                (0..3)
                    .map(|k| (pts[i as usize][k] - q[k]).powi(2))
                    .sum::<f64>()
                    <= r * r
            })
            .collect()
    }

    fn query(grid: &CellGrid, pts: &[Vec3], q: &Vec3, r: f64) -> Vec<u32> {
        let mut found = Vec::new();
        let mut last_end = 0;
        grid.for_each_range_near(q, r, |s, e| {
            assert!(s >= last_end || last_end == 0 || s < e, "ranges overlap");
            last_end = e;
            for &i in grid.slots()[s..e].iter().filter(|&&i| i != EMPTY) {
                let p = &pts[i as usize];
                if (0..3).map(|k| (p[k] - q[k]).powi(2)).sum::<f64>() <= r * r {
                    found.push(i);
                }
            }
        });
        found.sort();
        found
    }

    #[test]
    fn radius_query_finds_exactly_the_brute_force_set() {
        let mut rng = Rng::stream(5, 0);
        let pts: Vec<Vec3> = (0..3000)
            .map(|_| [rng.uniform(), rng.uniform(), 0.1 * rng.uniform()])
            .collect();
        let r = 0.1;
        for lanes in [1, 8] {
            let grid = CellGrid::build(&pts, r, lanes);
            assert_eq!(grid.lanes(), lanes);
            let mut seen = vec![false; pts.len()];
            for &o in grid.slots().iter().filter(|&&i| i != EMPTY) {
                assert!(!seen[o as usize]);
                seen[o as usize] = true;
            }
            assert!(seen.iter().all(|&s| s));
            // Every column (and so every range rounded outwards to whole lanes) is aligned.
            for col in grid.starts.chunks_exact(grid.dims[2]) {
                assert_eq!(col[0] as usize % lanes, 0);
            }
            // Queries inside, near and far outside the points' box.
            for _ in 0..100 {
                let q = [
                    1.6 * rng.uniform() - 0.3,
                    1.6 * rng.uniform() - 0.3,
                    0.6 * rng.uniform() - 0.25,
                ];
                assert_eq!(query(&grid, &pts, &q, r), brute(&pts, &q, r));
            }
            assert!(query(&grid, &pts, &[10.0, 0.5, 0.05], r).is_empty());
        }
    }

    #[test]
    fn widely_spread_points_cap_the_cells_and_stay_exact() {
        // 1 km apart with a 1 mm radius: 10¹⁸ cells of the wanted size; the cap coarsens them.
        let mut pts: Vec<Vec3> = vec![[0.0, 0.0, 0.0], [1000.0, 1000.0, 1000.0]];
        let mut rng = Rng::stream(6, 0);
        pts.extend((0..500).map(|_| [1e-3 * rng.uniform(), 1e-3 * rng.uniform(), 0.0]));
        let r = 1e-3;
        let grid = CellGrid::build(&pts, r, 8);
        assert!(grid.starts.len() <= MIN_CELL_CAP.max(CELLS_PER_POINT * pts.len()) + 1);
        for q in [
            [0.0, 0.0, 0.0],
            [5e-4, 5e-4, 0.0],
            [1000.0, 1000.0, 1000.0],
            [500.0, 0.0, 0.0],
        ] {
            assert_eq!(query(&grid, &pts, &q, r), brute(&pts, &q, r));
        }
    }

    #[test]
    fn identical_points_form_one_cell() {
        let pts = vec![[0.5, 0.5, 0.5]; 1000];
        let grid = CellGrid::build(&pts, 1e-3, 1);
        let mut count = 0;
        grid.for_each_range_near(&[0.5, 0.5, 0.5], 1e-3, |s, e| count += e - s);
        assert_eq!(count, 1000);
    }
}
