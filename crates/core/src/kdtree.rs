//! A static 3-D kd-tree over particle positions for radius queries (Section 2.2.3: positions in
//! a tree, orientations unstructured).
//!
//! Built once by median splits along the widest axis of each box; every node keeps the tight
//! bounding box of its points so a query prunes a node when the ball misses the box. Points are
//! stored in tree order, so a leaf is a contiguous range and a query touches memory sequentially.

use crate::rotation::Vec3;

/// Points per leaf: small enough to prune, large enough to amortise the traversal (the leaf loop
/// is vectorised, so larger leaves than usual pay: 32 measured best for 10⁴–10⁵ particles).
pub const LEAF_SIZE: usize = 32;
/// Points per leaf for nearest-neighbour queries within a bandwidth or two (the verification and
/// ICP of the pose search): such a ball holds a handful of surface points.
pub const NEAR_LEAF_SIZE: usize = 8;
const NO_CHILD: u32 = u32::MAX;

#[derive(Debug, Clone)]
struct Node {
    lo: Vec3,
    hi: Vec3,
    start: u32,
    end: u32,
    left: u32,
    right: u32,
}

/// A kd-tree; `order[k]` is the original index of the `k`-th point in tree order.
#[derive(Debug, Clone)]
pub struct KdTree {
    nodes: Vec<Node>,
    order: Vec<u32>,
}

impl KdTree {
    /// Build over `points` (any order; at least one point), [`LEAF_SIZE`] points per leaf.
    pub fn build(points: &[Vec3]) -> KdTree {
        KdTree::with_leaf_size(points, LEAF_SIZE)
    }

    /// Build with at most `leaf_size` (≥ 1) points per leaf. Small leaves suit queries whose
    /// ball holds a few points (nearest neighbours within a bandwidth or two: a leaf of 32
    /// surface points spans ≈ 6 bandwidths, most of it outside such a ball).
    pub fn with_leaf_size(points: &[Vec3], leaf_size: usize) -> KdTree {
        assert!(!points.is_empty() && points.len() < u32::MAX as usize && leaf_size > 0);
        let mut order: Vec<u32> = (0..points.len() as u32).collect();
        let mut nodes = Vec::with_capacity(2 * points.len() / leaf_size + 1);
        build_node(points, &mut order, 0, &mut nodes, leaf_size);
        KdTree { nodes, order }
    }

    /// The point nearest to `p` among those within squared distance `r2`: `(k, d2)` with `k`
    /// its position in tree order and `d2` its squared distance, or `None`. `d2_of(k)` gives
    /// the squared distance of the `k`-th point in tree order to `p` (the caller holds the
    /// points, in whichever layout). Children are visited nearer first and pruned by the best
    /// distance so far, so a query visits few leaves; of equidistant points the first met wins.
    #[inline]
    pub fn nearest_within(
        &self,
        p: &Vec3,
        r2: f64,
        mut d2_of: impl FnMut(usize) -> f64,
    ) -> Option<(usize, f64)> {
        let mut best: Option<(usize, f64)> = None;
        let mut bound = r2;
        // Node ids only (a box's distance is recomputed when popped: cheaper than a stack of
        // pairs to initialise on every query).
        let mut stack = [0u32; 64];
        let mut top = 1;
        while top > 0 {
            top -= 1;
            let id = stack[top];
            let node = &self.nodes[id as usize];
            if box_distance2(node, p) > bound {
                continue;
            }
            if node.left == NO_CHILD {
                for k in node.start as usize..node.end as usize {
                    let d2 = d2_of(k);
                    if d2 <= bound && best.is_none_or(|(_, b)| d2 < b) {
                        best = Some((k, d2));
                        bound = d2;
                    }
                }
            } else {
                let (l, r) = (node.left, node.right);
                let dl = box_distance2(&self.nodes[l as usize], p);
                let dr = box_distance2(&self.nodes[r as usize], p);
                // Nearer child on top of the stack; a child beyond the bound is not pushed.
                let (near, far) = if dl < dr {
                    ((dl, l), (dr, r))
                } else {
                    ((dr, r), (dl, l))
                };
                if far.0 <= bound {
                    stack[top] = far.1;
                    top += 1;
                }
                if near.0 <= bound {
                    stack[top] = near.1;
                    top += 1;
                }
            }
        }
        best
    }

    /// Original indices of the points, in tree order.
    pub fn order(&self) -> &[u32] {
        &self.order
    }

    /// Call `visit(start, end)` for every leaf range (tree order) whose box intersects the ball
    /// of radius `sqrt(r2)` around `p`. The caller tests the points of the range itself.
    #[inline]
    pub fn for_each_leaf_near(&self, p: &Vec3, r2: f64, mut visit: impl FnMut(usize, usize)) {
        let mut stack = [0u32; 64];
        let mut top = 1;
        stack[0] = 0;
        while top > 0 {
            top -= 1;
            let node = &self.nodes[stack[top] as usize];
            if box_distance2(node, p) > r2 {
                continue;
            }
            if node.left == NO_CHILD {
                visit(node.start as usize, node.end as usize);
            } else {
                stack[top] = node.left;
                stack[top + 1] = node.right;
                top += 2;
            }
        }
    }
}

#[inline(always)]
fn box_distance2(node: &Node, p: &Vec3) -> f64 {
    let mut d2 = 0.0;
    for k in 0..3 {
        let e = (node.lo[k] - p[k]).max(0.0) + (p[k] - node.hi[k]).max(0.0);
        d2 += e * e;
    }
    d2
}

fn build_node(
    points: &[Vec3],
    order: &mut [u32],
    offset: usize,
    nodes: &mut Vec<Node>,
    leaf_size: usize,
) -> u32 {
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for &i in order.iter() {
        let p = &points[i as usize];
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
    }
    let id = nodes.len() as u32;
    nodes.push(Node {
        lo,
        hi,
        start: offset as u32,
        end: (offset + order.len()) as u32,
        left: NO_CHILD,
        right: NO_CHILD,
    });
    let extent = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let axis = (0..3)
        .max_by(|&a, &b| extent[a].total_cmp(&extent[b]))
        .unwrap();
    // Depth is bounded by log2(n) since splits are at the median; identical points stop early.
    if order.len() <= leaf_size || extent[axis] == 0.0 {
        return id;
    }
    let mid = order.len() / 2;
    order.select_nth_unstable_by(mid, |&a, &b| {
        points[a as usize][axis].total_cmp(&points[b as usize][axis])
    });
    let (left_part, right_part) = order.split_at_mut(mid);
    let left = build_node(points, left_part, offset, nodes, leaf_size);
    let right = build_node(points, right_part, offset + mid, nodes, leaf_size);
    nodes[id as usize].left = left;
    nodes[id as usize].right = right;
    id
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn radius_query_finds_exactly_the_brute_force_set() {
        let mut rng = Rng::stream(5, 0);
        let pts: Vec<Vec3> = (0..3000)
            .map(|_| [rng.uniform(), rng.uniform(), 0.1 * rng.uniform()])
            .collect();
        let tree = KdTree::build(&pts);
        let mut seen = vec![false; pts.len()];
        for &o in tree.order() {
            assert!(!seen[o as usize]);
            seen[o as usize] = true;
        }
        for _ in 0..50 {
            let q = [rng.uniform(), rng.uniform(), 0.1 * rng.uniform()];
            let r2 = 0.01;
            let mut found: Vec<u32> = Vec::new();
            tree.for_each_leaf_near(&q, r2, |s, e| {
                for k in s..e {
                    let i = tree.order()[k];
                    let p = &pts[i as usize];
                    let d2: f64 = (0..3).map(|j| (p[j] - q[j]).powi(2)).sum();
                    if d2 <= r2 {
                        found.push(i);
                    }
                }
            });
            found.sort();
            let brute: Vec<u32> = (0..pts.len() as u32)
                .filter(|&i| {
                    (0..3)
                        .map(|j| (pts[i as usize][j] - q[j]).powi(2))
                        .sum::<f64>()
                        <= r2
                })
                .collect();
            assert_eq!(found, brute);
        }
    }

    /// The nearest point within a radius is the brute-force one (distance and, up to ties,
    /// index), for small and large leaves; none when every point lies beyond the radius.
    #[test]
    fn nearest_within_is_the_brute_force_nearest() {
        let mut rng = Rng::stream(8, 0);
        let pts: Vec<Vec3> = (0..3000)
            .map(|_| [rng.uniform(), rng.uniform(), 0.05 * rng.uniform()])
            .collect();
        for leaf in [1, 4, 8, 32] {
            let tree = KdTree::with_leaf_size(&pts, leaf);
            let order = tree.order();
            for _ in 0..200 {
                let q = [rng.uniform(), rng.uniform(), 0.05 * rng.uniform()];
                let d2 = |p: &Vec3| (0..3).map(|j| (p[j] - q[j]).powi(2)).sum::<f64>();
                let r2 = 0.03 * 0.03 * rng.uniform();
                let got = tree.nearest_within(&q, r2, |k| d2(&pts[order[k] as usize]));
                let brute = (0..pts.len())
                    .map(|i| (d2(&pts[i]), i))
                    .filter(|&(d, _)| d <= r2)
                    .min_by(|a, b| a.0.total_cmp(&b.0));
                match (got, brute) {
                    (None, None) => {}
                    (Some((k, d)), Some((bd, bi))) => {
                        assert_eq!(d, bd, "leaf {leaf}");
                        assert_eq!(order[k] as usize, bi, "leaf {leaf}");
                    }
                    other => panic!("leaf {leaf}: {other:?}"),
                }
            }
        }
        let tree = KdTree::with_leaf_size(&pts, 8);
        assert_eq!(tree.nearest_within(&[5.0, 5.0, 5.0], 1.0, |_| 0.0), None);
    }

    #[test]
    fn duplicate_points_do_not_recurse_forever() {
        let pts = vec![[0.5, 0.5, 0.5]; 1000];
        let tree = KdTree::build(&pts);
        let mut count = 0;
        tree.for_each_leaf_near(&[0.5, 0.5, 0.5], 1e-6, |s, e| count += e - s);
        assert_eq!(count, 1000);
    }
}

impl KdTree {
    /// The `k` nearest of `points` (the slice the tree was built on) to `p`, as
    /// `(squared distance, original index)` sorted by distance, written into `out`.
    pub fn k_nearest(&self, points: &[Vec3], p: &Vec3, k: usize, out: &mut Vec<(f64, u32)>) {
        out.clear();
        if k == 0 {
            return;
        }
        // `out` is kept sorted; the worst kept distance bounds the search.
        let mut stack: Vec<(f64, u32)> = Vec::with_capacity(64);
        stack.push((0.0, 0));
        while let Some((d2_box, id)) = stack.pop() {
            if out.len() == k && d2_box > out[k - 1].0 {
                continue;
            }
            let node = &self.nodes[id as usize];
            if node.left == NO_CHILD {
                for &i in &self.order[node.start as usize..node.end as usize] {
                    let q = &points[i as usize];
                    let d2 = (q[0] - p[0]).powi(2) + (q[1] - p[1]).powi(2) + (q[2] - p[2]).powi(2);
                    if out.len() < k || d2 < out[out.len() - 1].0 {
                        let at = out.partition_point(|e| e.0 <= d2);
                        out.insert(at, (d2, i));
                        out.truncate(k);
                    }
                }
            } else {
                let (l, r) = (node.left, node.right);
                let dl = box_distance2(&self.nodes[l as usize], p);
                let dr = box_distance2(&self.nodes[r as usize], p);
                // Visit the nearer child first: push it last.
                if dl < dr {
                    stack.push((dr, r));
                    stack.push((dl, l));
                } else {
                    stack.push((dl, l));
                    stack.push((dr, r));
                }
            }
        }
    }
}

#[cfg(test)]
mod knn_tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn k_nearest_matches_brute_force() {
        let mut rng = Rng::stream(9, 0);
        let pts: Vec<Vec3> = (0..2000)
            .map(|_| [rng.uniform(), rng.uniform(), rng.uniform()])
            .collect();
        let tree = KdTree::build(&pts);
        let mut out = Vec::new();
        for _ in 0..30 {
            let q = [rng.uniform(), rng.uniform(), rng.uniform()];
            tree.k_nearest(&pts, &q, 10, &mut out);
            let mut brute: Vec<(f64, u32)> = pts
                .iter()
                .enumerate()
                .map(|(i, p)| {
                    (
                        (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2),
                        i as u32,
                    )
                })
                .collect();
            brute.sort_by(|a, b| a.0.total_cmp(&b.0));
            let want: Vec<u32> = brute[..10].iter().map(|e| e.1).collect();
            let got: Vec<u32> = out.iter().map(|e| e.1).collect();
            assert_eq!(got, want);
        }
    }
}
