//! Per-query and per-draw timings of issue 10's setting, without Python in the loop: 10 000
//! particles uniform in a 0.2 m cube (random orientations), σ_t = 5 mm, σ_r = 0.3 rad, default
//! cutoff; 20 000 queries drawn from the density. Best of `--rounds` runs of process CPU time
//! for one thread (other programs on a shared machine inflate it little), wall time for two.
//!
//! ```text
//! cargo run --release -p graspdens-core --example density_timing -- [--rounds 5] [--json] \
//!     [--part sample|eval] [--space se3|r3s2]
//! ```
//!
//! `--part eval` runs only the one-thread evaluation loops (for `perf record`), `--part sample`
//! only the draws.

use graspdens_core::rng::Rng;
use graspdens_core::*;
use std::time::Instant;

fn rows<O: Orientation>(n: usize, seed: u64) -> Vec<f64> {
    let mut rng = Rng::stream(seed, 0);
    let mut out = Vec::with_capacity(n * (3 + O::DIM));
    let mut buf = [0.0; 4];
    for _ in 0..n {
        out.extend([0.0; 3].map(|_| 0.2 * rng.uniform() - 0.1));
        O::write(&O::sample_uniform(&mut rng), &mut buf);
        out.extend_from_slice(&buf[..O::DIM]);
    }
    out
}

fn process_cpu_seconds() -> f64 {
    let mut ts = Timespec { sec: 0, nsec: 0 };
    // SAFETY: clock_gettime writes one timespec; CLOCK_PROCESS_CPUTIME_ID = 2 on Linux.
    unsafe { clock_gettime(2, &mut ts) };
    ts.sec as f64 + 1e-9 * ts.nsec as f64
}

#[repr(C)]
struct Timespec {
    sec: i64,
    nsec: i64,
}
extern "C" {
    fn clock_gettime(clock: i32, ts: *mut Timespec) -> i32;
}

/// Best wall and thread-CPU seconds of `rounds` calls.
fn best(rounds: usize, mut f: impl FnMut()) -> (f64, f64) {
    let (mut wall, mut cpu) = (f64::INFINITY, f64::INFINITY);
    for _ in 0..rounds {
        let (t0, c0) = (Instant::now(), process_cpu_seconds());
        f();
        cpu = cpu.min(process_cpu_seconds() - c0);
        wall = wall.min(t0.elapsed().as_secs_f64());
    }
    (wall, cpu)
}

fn measure<O: Orientation>(name: &str, rounds: usize, part: &str, out: &mut Vec<(String, f64)>) {
    let n = 10_000;
    let k = Kernel::<O>::new(KernelKind::Gaussian, 0.005, 0.3, kernel::DEFAULT_CUTOFF).unwrap();
    let d = Density::<O>::from_rows(&rows::<O>(n, 0), None, k).unwrap();
    let m = 20_000;
    let q = d.sample(m, 1).unwrap();
    d.evaluate(&q[..3 + O::DIM], EvalMethod::Tree, true).unwrap(); // build the grid
    parallel::set_num_threads(1).unwrap();
    if part == "sample" {
        let (_, cpu) = best(rounds, || {
            std::hint::black_box(d.sample(200_000, 2).unwrap());
        });
        out.push((format!("{name}_sample_1t_cpu_us"), 1e6 * cpu / 200_000.0));
        return;
    }
    let (_, cpu) = best(rounds, || {
        std::hint::black_box(d.evaluate(&q, EvalMethod::Tree, true).unwrap());
    });
    out.push((format!("{name}_eval_1t_cpu_us"), 1e6 * cpu / m as f64));
    // The sum alone: value_at in a loop (no parsing, ordering or threads).
    let parsed = density::parse_rows::<O>(&q, "q").unwrap();
    let (_, cpu) = best(rounds, || {
        for (p, o) in &parsed {
            std::hint::black_box(d.value_at(p, o, EvalMethod::Tree));
        }
    });
    out.push((format!("{name}_value_at_cpu_us"), 1e6 * cpu / m as f64));
    if part == "eval" {
        return;
    }
    parallel::set_num_threads(2).unwrap();
    let (wall, _) = best(rounds, || {
        std::hint::black_box(d.evaluate(&q, EvalMethod::Tree, true).unwrap());
    });
    out.push((format!("{name}_eval_2t_wall_us"), 1e6 * wall / m as f64));
    parallel::set_num_threads(1).unwrap();
    let draws = 200_000;
    let (_, cpu) = best(rounds, || {
        std::hint::black_box(d.sample(draws, 2).unwrap());
    });
    out.push((format!("{name}_sample_1t_cpu_us"), 1e6 * cpu / draws as f64));
    let big = 2_000_000;
    let (_, cpu) = best(rounds, || {
        std::hint::black_box(d.resample(big, 3).unwrap());
    });
    out.push((format!("{name}_resample_1t_cpu_ns"), 1e9 * cpu / big as f64));
    // Memory speed, the baseline of systematic resampling: fresh vectors filled with the same
    // bytes a resampled particle takes (position, orientation, weight, cumulative weight).
    let bytes = 3 + O::DIM + 2;
    let (_, cpu) = best(rounds, || {
        let v: Vec<f64> = (0..big * bytes).map(|i| i as f64).collect();
        std::hint::black_box(v);
    });
    out.push((format!("{name}_memory_fill_cpu_ns"), 1e9 * cpu / big as f64));
    // Accuracy where the density is ≥ 1 % of the largest value seen.
    let exact = d.evaluate(&q[..2000 * (3 + O::DIM)], EvalMethod::Linear, false).unwrap();
    let tree = d.evaluate(&q[..2000 * (3 + O::DIM)], EvalMethod::Tree, false).unwrap();
    let max = exact.iter().cloned().fold(0.0, f64::max);
    let err = exact
        .iter()
        .zip(&tree)
        .filter(|(e, _)| **e >= 0.01 * max)
        .map(|(e, t)| ((e - t) / e).abs())
        .fold(0.0, f64::max);
    out.push((format!("{name}_max_rel_err"), err));
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let rounds = args
        .iter()
        .position(|a| a == "--rounds")
        .and_then(|i| args.get(i + 1))
        .map(|s| s.parse().expect("--rounds takes a count"))
        .unwrap_or(5);
    let part = args
        .iter()
        .position(|a| a == "--part")
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
        .unwrap_or("all");
    let mut out = Vec::new();
    let space = args
        .iter()
        .position(|a| a == "--space")
        .and_then(|i| args.get(i + 1))
        .map(String::as_str)
        .unwrap_or("both");
    if space != "r3s2" {
        measure::<Quaternion>("se3", rounds, part, &mut out);
    }
    if space != "se3" {
        measure::<Direction>("r3s2", rounds, part, &mut out);
    }
    if args.iter().any(|a| a == "--json") {
        let body: Vec<String> = out.iter().map(|(k, v)| format!("\"{k}\": {v:e}")).collect();
        println!("{{{}}}", body.join(", "));
    } else {
        for (k, v) in &out {
            println!("{k:28} {v:.4}");
        }
    }
}
