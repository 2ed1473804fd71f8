//! The thread pool every parallel operation runs in. Results never depend on its size: work is
//! split into fixed chunks whose random streams and summation orders are fixed (see `rng`).

use rayon::{ThreadPool, ThreadPoolBuilder};
use std::sync::{Arc, RwLock};

static POOL: RwLock<Option<Arc<ThreadPool>>> = RwLock::new(None);

/// Use `n` worker threads from now on (`0`: one per core, rayon's default).
pub fn set_num_threads(n: usize) -> crate::Result<()> {
    let mut slot = POOL.write().unwrap_or_else(|e| e.into_inner());
    if n == 0 {
        *slot = None;
        return Ok(());
    }
    let pool = ThreadPoolBuilder::new()
        .num_threads(n)
        .thread_name(|i| format!("graspdens-{i}"))
        .build()
        .map_err(|e| crate::invalid!("cannot start {n} threads: {e}"))?;
    *slot = Some(Arc::new(pool));
    Ok(())
}

/// Number of worker threads parallel operations use.
pub fn num_threads() -> usize {
    match &*POOL.read().unwrap_or_else(|e| e.into_inner()) {
        Some(pool) => pool.current_num_threads(),
        None => rayon::current_num_threads(),
    }
}

/// Run `f` inside the configured pool (its rayon calls use that pool's threads).
pub fn install<R: Send>(f: impl FnOnce() -> R + Send) -> R {
    let pool = POOL.read().unwrap_or_else(|e| e.into_inner()).clone();
    match pool {
        Some(pool) => pool.install(f),
        None => f(),
    }
}
