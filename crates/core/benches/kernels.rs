//! Criterion benchmarks of the kernels: evaluation (linear and kd-tree) and sampling of an SE(3)
//! density, the issue's setting: particles uniform in a 0.2 m cube, σ_t = 5 mm, σ_r = 0.3 rad,
//! queries drawn from the density. Single-threaded (one query or draw per iteration).
//!
//! Before/after in one go: criterion keeps named baselines under `$CRITERION_HOME`. Run this
//! bench in a checkout of the old commit with `--save-baseline before`, then here with
//! `--baseline before` (same `CRITERION_HOME`); criterion prints the change of every benchmark:
//!
//! ```text
//! git archive OLD | tar -x -C /tmp/old && cp -r .cargo /tmp/old/
//! (cd /tmp/old && CRITERION_HOME=/tmp/crit cargo bench -p graspdens-core --bench kernels -- \
//!     --warm-up-time 1 --measurement-time 3 --save-baseline before 'kdtree/10000$|sample')
//! CRITERION_HOME=/tmp/crit cargo bench -p graspdens-core --bench kernels -- \
//!     --warm-up-time 1 --measurement-time 3 --baseline before 'kdtree/10000$|sample'
//! ```

use criterion::{black_box, criterion_group, criterion_main, BenchmarkId, Criterion};
use graspdens_core::rng::Rng;
use graspdens_core::*;

fn density(n: usize) -> SE3Density {
    let mut rng = Rng::stream(0, 0);
    let mut rows = Vec::with_capacity(n * 7);
    for _ in 0..n {
        rows.extend([
            0.2 * rng.uniform() - 0.1,
            0.2 * rng.uniform() - 0.1,
            0.2 * rng.uniform() - 0.1,
        ]);
        rows.extend(Quaternion::sample_uniform(&mut rng));
    }
    SE3Density::from_rows(
        &rows,
        None,
        Kernel::new(KernelKind::Gaussian, 0.005, 0.3, kernel::DEFAULT_CUTOFF).unwrap(),
    )
    .unwrap()
}

fn queries(d: &SE3Density, m: usize) -> Vec<([f64; 3], [f64; 4])> {
    d.sample(m, 1)
        .unwrap()
        .chunks_exact(7)
        .map(|r| ([r[0], r[1], r[2]], [r[3], r[4], r[5], r[6]]))
        .collect()
}

fn evaluation(c: &mut Criterion) {
    let mut g = c.benchmark_group("evaluate_one_query");
    for n in [1_000, 10_000, 100_000] {
        let d = density(n);
        let q = queries(&d, 4096);
        d.value_at(&q[0].0, &q[0].1, EvalMethod::Tree); // build the tree
        let mut i = 0;
        g.bench_with_input(BenchmarkId::new("kdtree", n), &n, |b, _| {
            b.iter(|| {
                i = (i + 1) % q.len();
                black_box(d.value_at(&q[i].0, &q[i].1, EvalMethod::Tree))
            })
        });
        if n <= 10_000 {
            g.bench_with_input(BenchmarkId::new("linear", n), &n, |b, _| {
                b.iter(|| {
                    i = (i + 1) % q.len();
                    black_box(d.value_at(&q[i].0, &q[i].1, EvalMethod::Linear))
                })
            });
        }
    }
    g.finish();
}

fn sampling(c: &mut Criterion) {
    let d = density(10_000);
    let mut rng = Rng::stream(3, 0);
    c.bench_function("sample_one_draw/10000", |b| {
        b.iter(|| black_box(d.draw(&mut rng)))
    });
    // Systematic resampling, 10⁶ particles per iteration (compare with writing the same bytes).
    c.bench_function("resample/1000000", |b| {
        b.iter(|| black_box(d.resample(1_000_000, 3).unwrap()))
    });
}

criterion_group!(benches, evaluation, sampling);
criterion_main!(benches);
