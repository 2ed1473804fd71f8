//! The point-pair tables of recent models, kept across searches.
//!
//! A table ([`PpfModel`]) depends only on the model's particles, the chosen reference and
//! partner particles and the quantisation — not on the scene — yet building it (≈ 1.2 million
//! features for a 2 900-particle model) was a fifth of a `fast` search. A robot locates the same
//! object in scene after scene, so the tables of the last [`CAPACITY`] models are kept,
//! process-wide, and a search whose model matches one *exactly* (every position and normal bit
//! for bit, the same subsets and parameters) reuses it. The result is the same table, so a
//! search gives the same answer whether the table was cached or not. A model rebuilt from the
//! same data (e.g. `visual.surface_model` on the same points) matches too.

use crate::ppf::{PpfModel, PpfParams};
use crate::rotation::Vec3;
use std::hash::{Hash, Hasher};
use std::sync::{Arc, Mutex};

/// Tables kept (most recently used first). A 2 900-particle model's table holds ≈ 0.6 million
/// pairs, ≈ 5 MB: four of them bound the cache at a few tens of megabytes.
const CAPACITY: usize = 4;

/// What a table is built from; two inputs are equal when every bit is.
#[derive(Clone)]
struct TableInput {
    positions: Vec<Vec3>,
    normals: Vec<Vec3>,
    refs: Vec<usize>,
    partners: Vec<usize>,
    params: PpfParams,
}

impl TableInput {
    fn same(
        &self,
        positions: &[Vec3],
        normals: &[Vec3],
        refs: &[usize],
        partners: &[usize],
        params: &PpfParams,
    ) -> bool {
        let bits = |a: &[Vec3], b: &[Vec3]| {
            a.len() == b.len()
                && a.iter()
                    .zip(b)
                    .all(|(x, y)| (0..3).all(|k| x[k].to_bits() == y[k].to_bits()))
        };
        bits(&self.positions, positions)
            && bits(&self.normals, normals)
            && self.refs == refs
            && self.partners == partners
            && self.params.bits() == params.bits()
    }
}

/// A 64-bit digest of a table's input: a cheap first test before the exact comparison.
fn digest(
    positions: &[Vec3],
    normals: &[Vec3],
    refs: &[usize],
    partners: &[usize],
    params: &PpfParams,
) -> u64 {
    let mut h = std::collections::hash_map::DefaultHasher::new();
    for p in positions.iter().chain(normals) {
        for c in p {
            c.to_bits().hash(&mut h);
        }
    }
    refs.hash(&mut h);
    partners.hash(&mut h);
    params.bits().hash(&mut h);
    h.finish()
}

type Slot = (u64, TableInput, Arc<PpfModel>);

/// Recently built tables, most recently used first.
pub(super) struct TableCache {
    slots: Mutex<Vec<Slot>>,
    capacity: usize,
}

/// The cache every search shares.
pub(super) static TABLES: TableCache = TableCache::new(CAPACITY);

impl TableCache {
    pub(super) const fn new(capacity: usize) -> TableCache {
        TableCache {
            slots: Mutex::new(Vec::new()),
            capacity,
        }
    }

    /// The table of `positions`/`normals` over reference particles `refs` and partners
    /// `partners` with quantisation `params`: the cached one when this exact input is among the
    /// cached, else built (outside the lock, so concurrent searches never wait on another's
    /// build) and remembered.
    pub(super) fn get(
        &self,
        positions: &[Vec3],
        normals: &[Vec3],
        refs: &[usize],
        partners: &[usize],
        params: PpfParams,
    ) -> Arc<PpfModel> {
        let key = digest(positions, normals, refs, partners, &params);
        {
            // Every change of the list is one call that cannot panic half-way: a lock poisoned by
            // a panic elsewhere is taken over.
            let mut tables = self.slots.lock().unwrap_or_else(|e| e.into_inner());
            if let Some(i) = tables.iter().position(|(k, input, _)| {
                *k == key && input.same(positions, normals, refs, partners, &params)
            }) {
                let slot = tables.remove(i);
                let table = slot.2.clone();
                tables.insert(0, slot);
                return table;
            }
        }
        let table = Arc::new(crate::parallel::install(|| {
            PpfModel::build(positions, normals, refs, partners, params)
        }));
        let input = TableInput {
            positions: positions.to_vec(),
            normals: normals.to_vec(),
            refs: refs.to_vec(),
            partners: partners.to_vec(),
            params,
        };
        let mut tables = self.slots.lock().unwrap_or_else(|e| e.into_inner());
        tables.insert(0, (key, input, table.clone()));
        tables.truncate(self.capacity);
        table
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cloud(n: usize, shift: f64) -> (Vec<Vec3>, Vec<Vec3>) {
        let pos = (0..n)
            .map(|i| {
                let t = i as f64 * 0.37;
                [0.05 * t.cos() + shift, 0.05 * t.sin(), 0.001 * i as f64]
            })
            .collect();
        let nor = (0..n)
            .map(|i| {
                let t = i as f64 * 0.37;
                [t.cos(), t.sin(), 0.0]
            })
            .collect();
        (pos, nor)
    }

    /// The same input gives the very same table; a one-bit change of a position, other subsets
    /// or other parameters give another one, equal to a fresh build.
    #[test]
    fn reuses_a_table_only_for_the_same_input() {
        let (pos, nor) = cloud(120, 0.0);
        let all: Vec<usize> = (0..pos.len()).collect();
        let params = PpfParams::for_diameter(0.1);
        let cache = TableCache::new(CAPACITY);
        let ppf_table =
            |p: &[Vec3], n: &[Vec3], r: &[usize], q: &[usize], x| cache.get(p, n, r, q, x);
        let a = ppf_table(&pos, &nor, &all, &all, params);
        let b = ppf_table(&pos, &nor, &all, &all, params);
        assert!(Arc::ptr_eq(&a, &b));
        let mut moved = pos.clone();
        moved[17][0] = f64::from_bits(moved[17][0].to_bits() + 1);
        let c = ppf_table(&moved, &nor, &all, &all, params);
        assert!(!Arc::ptr_eq(&a, &c));
        let d = ppf_table(&pos, &nor, &all[..60], &all, params);
        assert!(!Arc::ptr_eq(&a, &d));
        assert_eq!(
            d.len(),
            PpfModel::build(&pos, &nor, &all[..60], &all, params).len()
        );
        let coarse = PpfParams {
            angle_step: 0.5,
            ..params
        };
        let e = ppf_table(&pos, &nor, &all, &all, coarse);
        assert!(!Arc::ptr_eq(&a, &e));
        assert_eq!(
            e.len(),
            PpfModel::build(&pos, &nor, &all, &all, coarse).len()
        );
    }

    /// Beyond the capacity the least recently used table is dropped (and built anew when met
    /// again), the others are kept.
    #[test]
    fn keeps_the_most_recently_used_tables() {
        let all: Vec<usize> = (0..80).collect();
        let params = PpfParams::for_diameter(0.1);
        let cache = TableCache::new(3);
        let clouds: Vec<_> = (0..4).map(|k| cloud(80, 1.0 + k as f64)).collect();
        let first: Vec<_> = clouds
            .iter()
            .map(|(p, n)| cache.get(p, n, &all, &all, params))
            .collect();
        // The last three are kept; using the oldest of them makes it the most recent.
        for k in [1, 2, 3, 1] {
            let (p, n) = &clouds[k];
            assert!(
                Arc::ptr_eq(&first[k], &cache.get(p, n, &all, &all, params)),
                "table {k}"
            );
        }
        // The first was evicted by the three inserted after it; met again it evicts table 2,
        // now the least recently used.
        let (p, n) = &clouds[0];
        assert!(!Arc::ptr_eq(
            &first[0],
            &cache.get(p, n, &all, &all, params)
        ));
        for (k, kept) in [(1, true), (3, true), (2, false)] {
            let (p, n) = &clouds[k];
            assert_eq!(
                Arc::ptr_eq(&first[k], &cache.get(p, n, &all, &all, params)),
                kept,
                "table {k}"
            );
            if !kept {
                break;
            }
        }
    }
}
