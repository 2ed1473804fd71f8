//! Walker's alias table (Vose 1991): draws an index `i` with probability `wᵢ / Σw` in constant
//! time from one uniform number, where a binary search over cumulative weights costs
//! `log₂ n` unpredictable branches (14 at 10⁴ particles).
//!
//! `u ∈ [0, 1)` is split into a column `⌊un⌋` and a fraction `un − ⌊un⌋`; column `i` returns
//! `i` when the fraction is below `threshold[i]`, else `alias[i]`. Building is `O(n)` with a
//! deterministic order, so draws are reproducible for a seed.

/// An alias table over non-negative weights with a positive sum.
#[derive(Debug, Clone)]
pub struct AliasTable {
    threshold: Vec<f64>,
    alias: Vec<u32>,
}

impl AliasTable {
    /// Table for `weights` (validated: finite, ≥ 0, positive sum; fewer than 2³² entries).
    pub fn new(weights: &[f64]) -> AliasTable {
        let n = weights.len();
        let total: f64 = weights.iter().sum();
        let scale = n as f64 / total;
        let mut p: Vec<f64> = weights.iter().map(|w| w * scale).collect();
        let mut threshold = vec![1.0; n];
        let mut alias: Vec<u32> = (0..n as u32).collect();
        let (mut small, mut large): (Vec<u32>, Vec<u32>) =
            (0..n as u32).partition(|&i| p[i as usize] < 1.0);
        while let (Some(&s), Some(&l)) = (small.last(), large.last()) {
            small.pop();
            threshold[s as usize] = p[s as usize];
            alias[s as usize] = l;
            p[l as usize] = (p[l as usize] + p[s as usize]) - 1.0;
            if p[l as usize] < 1.0 {
                large.pop();
                small.push(l);
            }
        }
        // What is left has p ≈ 1 up to rounding (threshold stays 1) — except that a zero-weight
        // entry must never be returned: send it to a positive one.
        let positive = weights.iter().position(|&w| w > 0.0).unwrap_or(0) as u32;
        for &s in &small {
            if weights[s as usize] == 0.0 {
                threshold[s as usize] = 0.0;
                alias[s as usize] = positive;
            }
        }
        AliasTable { threshold, alias }
    }

    /// The index for a uniform `u ∈ [0, 1)`.
    #[inline(always)]
    pub fn pick(&self, u: f64) -> usize {
        let n = self.threshold.len();
        let x = u * n as f64;
        let i = (x as usize).min(n - 1);
        if x - (i as f64) < self.threshold[i] {
            i
        } else {
            self.alias[i] as usize
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn frequencies_match_the_weights_and_zero_weights_never_come() {
        let w = [0.0, 1.0, 3.0, 0.0, 0.5, 5.5, 0.0];
        let table = AliasTable::new(&w);
        let total: f64 = w.iter().sum();
        let mut rng = Rng::stream(4, 0);
        let n = 200_000;
        let mut counts = [0usize; 7];
        for _ in 0..n {
            counts[table.pick(rng.uniform())] += 1;
        }
        for (c, wi) in counts.iter().zip(&w) {
            let p = wi / total;
            if p == 0.0 {
                assert_eq!(*c, 0);
            } else {
                // 5 binomial standard deviations.
                let sd = (n as f64 * p * (1.0 - p)).sqrt();
                assert!(
                    (*c as f64 - n as f64 * p).abs() < 5.0 * sd,
                    "{c} vs {}",
                    n as f64 * p
                );
            }
        }
    }

    #[test]
    fn uniform_weights_pick_the_column() {
        let table = AliasTable::new(&[0.25; 4]);
        assert_eq!(table.pick(0.0), 0);
        assert_eq!(table.pick(0.3), 1);
        assert_eq!(table.pick(0.999_999), 3);
    }
}
