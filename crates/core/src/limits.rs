//! Upper bounds on user-chosen counts and on the bandwidths whose arithmetic holds, checked
//! before anything is allocated or computed, so that a huge request is a precise error instead of
//! an allocator abort, an overflowing `n × cols`, or a sampler that never returns.
//!
//! **Counts.** An operation producing `n` rows of `b` bytes each (its output plus every
//! intermediate buffer of that length) is refused when `n > MAX_ROWS` or `n·b > MAX_BYTES`,
//! `n·b` computed with `checked_mul`. `MAX_ROWS = 2³¹` keeps row indices in `u32`/`i32` (NumPy,
//! kd-tree orders); `MAX_BYTES = 8 GiB` is far above any sample of the thesis (10⁴–10⁶ rows)
//! and below the memory of the machines the project targets, so the refusal comes before the
//! operating system kills the process.
//!
//! **Bandwidths** (see [`crate::kernel::Kernel::new`]):
//! * position `σ_t ∈ [1e-9, 1e9]` metres — inside it `1/(2σ_t²)`, `σ_t²` and the normaliser
//!   `(2πσ_t²)^{−3/2}` are finite normal floats (outside ~[1e-154, 1e154] they overflow and a
//!   kernel evaluates to NaN or 0 at its own centre); the margin keeps products with squared
//!   distances of real scenes finite as well.
//! * orientation `σ_r ∈ [1e-4, π]` radians — `κ = 1/(1 − cos(σ_r/2))` (S³) or `1/(1 − cos σ_r)`
//!   (S²) loses relative precision `≈ ε/(1 − cos)`, i.e. `8ε/σ_r²`: 9e-8 at 1e-4 rad, while
//!   below ~2e-8 rad the cosine rounds to 1 and κ is infinite (the kernel is then NaN at its
//!   centre). At `κ ≤ 8e8` the exponent `κ(1 − |μ·θ|)` at a kernel's own centre (where the dot
//!   product of unit vectors rounds within a few ε of 1) stays below 4e-7.
//! * appearance `σ_c ∈ [1e-9, 1e9]` RGB units — as for positions.

/// Most rows any single operation produces.
pub const MAX_ROWS: usize = 1 << 31;
/// Most bytes the rows of a single operation may occupy (8 GiB).
pub const MAX_BYTES: usize = 1 << 33;

/// Smallest and largest position bandwidth σ_t (metres).
pub const POSITION_BANDWIDTH_RANGE: (f64, f64) = (1e-9, 1e9);
/// Smallest and largest orientation bandwidth σ_r (radians).
pub const ORIENTATION_BANDWIDTH_RANGE: (f64, f64) = (1e-4, std::f64::consts::PI);
/// Smallest and largest appearance bandwidth σ_c (RGB units).
pub const APPEARANCE_BANDWIDTH_RANGE: (f64, f64) = (1e-9, 1e9);

/// Refuse `n` rows of `bytes_per_row` bytes when they exceed [`MAX_ROWS`] or [`MAX_BYTES`];
/// `what` names the count in the message (e.g. `"n_samples"`).
pub fn check_rows(n: usize, bytes_per_row: usize, what: &str) -> crate::Result<()> {
    let most = MAX_BYTES / bytes_per_row.max(1);
    let fits = n <= MAX_ROWS
        && n
            .checked_mul(bytes_per_row)
            .is_some_and(|bytes| bytes <= MAX_BYTES);
    if fits {
        return Ok(());
    }
    Err(crate::invalid!(
        "{what} = {n} is too large: this operation keeps {bytes_per_row} bytes per row, and at most \
         {MAX_ROWS} rows and {MAX_BYTES} bytes (8 GiB) are allowed, i.e. {what} <= {}",
        most.min(MAX_ROWS)
    ))
}

/// Refuse a bandwidth outside `[lo, hi]` (or not finite), naming it, its unit and the range.
pub fn check_bandwidth(x: f64, (lo, hi): (f64, f64), name: &str, unit: &str) -> crate::Result<()> {
    if x.is_finite() && (lo..=hi).contains(&x) {
        return Ok(());
    }
    Err(crate::invalid!(
        "{name} must lie in [{lo:?}, {hi:?}] {unit} (where its arithmetic is exact to float \
         precision), got {x:?}"
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn counts_whose_bytes_overflow_are_refused_not_wrapped() {
        // 2635249153387078803 × 7 × 8 wraps a u64 to a small number.
        let n = 2_635_249_153_387_078_803usize;
        assert!(n.wrapping_mul(56) < MAX_BYTES);
        let e = check_rows(n, 56, "n").unwrap_err();
        assert!(e.0.contains("n = 2635249153387078803"), "{}", e.0);
        assert!(check_rows(usize::MAX, 1, "n").is_err());
        assert!(check_rows(MAX_BYTES / 56, 56, "n").is_ok());
        assert!(check_rows(MAX_BYTES / 56 + 1, 56, "n").is_err());
        assert!(check_rows(MAX_ROWS + 1, 1, "n").is_err());
    }

    #[test]
    fn bandwidth_range_is_inclusive_and_refuses_non_finite() {
        let r = ORIENTATION_BANDWIDTH_RANGE;
        assert!(check_bandwidth(1e-4, r, "s", "rad").is_ok());
        assert!(check_bandwidth(std::f64::consts::PI, r, "s", "rad").is_ok());
        for bad in [0.0, 9.9e-5, 3.2, f64::NAN, f64::INFINITY, -1.0] {
            assert!(check_bandwidth(bad, r, "s", "rad").is_err(), "{bad}");
        }
    }
}
